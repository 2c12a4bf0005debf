"""`drive sweep` without Dask: the grid, one point's run and stability, the command line.

The Dask executors (a local cluster, a scheduler and workers on loopback) are checked against
the serial path in test_sweep_dask.py.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from cli.main import app
from sim_backend.experiments import (
    DASK_MISSING,
    METRIC_KEYS,
    PAPER_SCENARIOS,
    Grid,
    GridError,
    MetricKind,
    Sweep,
    parse_axis,
    resolve_scenario,
    run_point,
    run_serial,
)

runner = CliRunner()
SMALL = ["-p", "L=0.5:2.0:2", "-p", "R=0.8:1.5:2", "--duration", "0.12"]
"""A 2 x 2 grid of short ripple runs: the window starts at 0.1 s, so 20 ms of data."""


def same_metrics(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Exact equality, NaN equal to NaN (a point that faulted has NaN metrics)."""
    if a.keys() != b.keys():
        return False
    return all(
        x == y
        or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
        for x, y in zip(a.values(), b.values(), strict=True)
    )


# ---------------------------------------------------------------------------------------------
# The grid


@pytest.mark.parametrize(
    ("spec", "name", "values"),
    [
        ("L=0.5:2.0:7", "L", (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)),
        # rounded to 12 digits: 1.15, not linspace's 1.1500000000000001
        ("R=0.8:1.5:5", "R", (0.8, 0.975, 1.15, 1.325, 1.5)),
        ("psi_f=0.9", "psi_f", (0.9,)),
        ("J=2:1:3", "J", (2.0, 1.5, 1.0)),
        (" B = 1:1:1", "B", (1.0,)),
    ],
)
def test_parse_axis(spec: str, name: str, values: tuple[float, ...]) -> None:
    axis = parse_axis(spec)
    assert axis.name == name
    assert axis.values == values


@pytest.mark.parametrize(
    ("spec", "fragment"),
    [
        ("L0.5:2:3", "expected NAME=START:STOP:N"),
        ("=0.5:2:3", "expected NAME=START:STOP:N"),
        ("Lq=0.5:2:3", "unknown parameter 'Lq'; choose from R, L, psi_f, J, B"),
        ("L=0.5:2", "expected NAME=START:STOP:N"),
        ("L=0.5:2:3:4", "expected NAME=START:STOP:N"),
        ("L=a:2:3", "START 'a' is not a number"),
        ("L=0.5:-2:3", "STOP must be a positive ratio"),
        ("L=0:2:3", "START must be a positive ratio"),
        ("L=0.5:inf:3", "STOP must be a positive ratio"),
        ("L=0.5:2:2.5", "N '2.5' is not a whole number"),
        ("L=0.5:2:0", "N must lie between 1 and 1000"),
        ("L=0.5:2:1", "N = 1 needs START = STOP"),
        ("R=nan", "value must be a positive ratio"),
    ],
)
def test_parse_axis_refuses_with_one_line(spec: str, fragment: str) -> None:
    with pytest.raises(GridError) as err:
        parse_axis(spec)
    assert fragment in str(err.value)
    assert "\n" not in str(err.value)


def test_grid_points_in_order_first_axis_outermost() -> None:
    grid = Grid.parse(["L=1:2:2", "R=0.5:1.5:3"])
    assert len(grid) == 6
    assert grid.names == ("L", "R")
    assert grid.points() == [
        {"L": 1.0, "R": 0.5},
        {"L": 1.0, "R": 1.0},
        {"L": 1.0, "R": 1.5},
        {"L": 2.0, "R": 0.5},
        {"L": 2.0, "R": 1.0},
        {"L": 2.0, "R": 1.5},
    ]


def test_grid_refuses_duplicates_and_emptiness() -> None:
    with pytest.raises(GridError, match="L is given more than once"):
        Grid.parse(["L=1:2:2", "L=3"])
    with pytest.raises(GridError, match="at least one parameter"):
        Grid.parse([])


def test_sweep_tasks_controller_outermost() -> None:
    sw = Sweep(resolve_scenario("inductance_2x"), Grid.parse(["L=1:2:2"]), ("baseline", "improved"))
    assert [(t.controller, t.params) for t in sw.tasks()] == [
        ("baseline", {"L": 1.0}),
        ("baseline", {"L": 2.0}),
        ("improved", {"L": 1.0}),
        ("improved", {"L": 2.0}),
    ]
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        Sweep(sw.scenario, sw.grid, ("pid",))


def test_resolve_scenario_checks_duration() -> None:
    assert resolve_scenario("inductance_2x", 0.12).duration == 0.12
    with pytest.raises(ValueError, match=r"give at least 0\.12 s"):
        resolve_scenario("inductance_2x", 0.11)
    # a step scenario needs time to settle after its last event (load off at 0.3 s)
    with pytest.raises(ValueError, match=r"give at least 0\.4 s"):
        resolve_scenario("load_step", 0.35)
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        resolve_scenario("nope")


# ---------------------------------------------------------------------------------------------
# One point


@pytest.mark.parametrize(
    ("scenario", "duration"),
    [("inductance_2x", 0.12), ("load_step", 0.4), ("speed_step", 0.15)],
)
def test_point_reports_the_scenarios_metrics_and_nominal_is_stable(
    scenario: str, duration: float
) -> None:
    r = run_point(scenario, {"R": 1.0}, "baseline", duration)
    kind = PAPER_SCENARIOS[scenario].kind
    # METRIC_KEYS (used for faulted points) must track what Scenario.evaluate returns
    assert list(r.metrics) == [*METRIC_KEYS[kind], "completed", "stable"]
    assert r.metrics["completed"] is True
    assert r.metrics["stable"] is True
    assert r.faults == ()
    assert r.params == {"R": 1.0}
    assert r.scenario == scenario


def test_unswept_ratios_keep_the_scenarios_own() -> None:
    r = run_point("inductance_2x", {"R": 1.5}, "baseline", 0.12)
    assert r.plant == {"R": 1.5, "L": 2.0, "psi_f": 1.0, "J": 1.0, "B": 1.0}


@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_load_step_with_a_tenth_of_the_inertia_is_not_stable(controller: str) -> None:
    # The speed loops are tuned for J; with a tenth of it the loaded speed collapses and the run
    # ends far outside the band, without a fault.
    r = run_point("load_step", {"J": 0.1}, controller, 0.4)
    assert r.metrics["completed"] is True
    assert r.metrics["stable"] is False
    assert r.metrics["dip_rpm"] > 100


def test_point_that_trips_a_fault_is_not_completed_and_has_nan_metrics() -> None:
    # With a tenth of the model's inductance the deadbeat gain is ten times too high.
    r = run_point("inductance_2x", {"L": 0.1}, "baseline", 0.12)
    assert "OVERCURRENT" in r.faults
    assert r.metrics["completed"] is False
    assert r.metrics["stable"] is False
    assert all(math.isnan(float(r.metrics[k])) for k in METRIC_KEYS[MetricKind.RIPPLE])


def test_point_is_reproducible_and_depends_on_the_seed() -> None:
    a = run_point("inductance_2x", {"L": 0.5}, "improved", 0.12, seed=3)
    b = run_point("inductance_2x", {"L": 0.5}, "improved", 0.12, seed=3)
    c = run_point("inductance_2x", {"L": 0.5}, "improved", 0.12, seed=4)
    assert a == b
    assert a.metrics["iq_pp_a"] != c.metrics["iq_pp_a"]


def test_point_refuses_bad_parameters() -> None:
    with pytest.raises(ValueError, match="unknown parameter 'X'"):
        run_point("inductance_2x", {"X": 1.0}, "baseline", 0.12)
    with pytest.raises(ValueError, match="plant ratio L: must be positive"):
        run_point("inductance_2x", {"L": -1.0}, "baseline", 0.12)
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        run_point("inductance_2x", {"L": 1.0}, "pid", 0.12)


def test_serial_executor_keeps_grid_order_and_reports_progress() -> None:
    sw = Sweep(resolve_scenario("inductance_2x", 0.12), Grid.parse(["L=0.5:2:2"]), ("baseline",))
    calls: list[tuple[int, int]] = []
    results = run_serial(sw.tasks(), lambda done, total: calls.append((done, total)))
    assert calls == [(1, 2), (2, 2)]
    assert [r.params for r in results] == [{"L": 0.5}, {"L": 2.0}]
    # a smaller model-to-plant inductance error (plant 2x) gives less ripple than plant 0.5x
    assert results[1].metrics["iq_pp_a"] < results[0].metrics["iq_pp_a"]


# ---------------------------------------------------------------------------------------------
# The command line, serial (--local)


def sweep_json(*args: str) -> dict[str, Any]:
    result = runner.invoke(app, ["sweep", "--json", *args])
    assert result.exit_code == 0, result.output
    data: dict[str, Any] = json.loads(result.stdout)
    return data


def test_cli_local_json_is_the_grid_run_point_by_point() -> None:
    data = sweep_json("--scenario", "inductance_2x", *SMALL, "--local")
    assert data["controllers"] == ["baseline", "improved"]
    assert data["grid"] == {"L": [0.5, 2.0], "R": [0.8, 1.5]}
    assert data["executor"]["kind"] == "serial"
    points = data["points"]
    assert [(p["controller"], p["params"]) for p in points] == [
        (c, {"L": lv, "R": rv})
        for c in ("baseline", "improved")
        for lv in (0.5, 2.0)
        for rv in (0.8, 1.5)
    ]
    # the same code path as a direct call: equal to the last bit
    direct = run_point("inductance_2x", {"L": 2.0, "R": 0.8}, "improved", 0.12)
    assert points[6]["metrics"] == direct.metrics
    assert data["summary"]["baseline"] == {
        "points": 4,
        "completed": 4,
        "stable": sum(p["metrics"]["stable"] for p in points[:4]),
    }


def test_cli_out_csv_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "t" / "sweep.csv"
    data = sweep_json(
        "--scenario", "load_step", "-p", "J=0.1:1:2", "--duration", "0.4",
        "--controller", "improved", "--local", "--out", str(out), "--plot", str(tmp_path),
    )  # fmt: skip
    with out.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["controller"] for r in rows] == ["improved", "improved"]
    assert [float(r["J"]) for r in rows] == [0.1, 1.0]
    # floats in full precision: the CSV is the sweep's record
    assert [float(r["dip_rpm"]) for r in rows] == [p["metrics"]["dip_rpm"] for p in data["points"]]
    assert [r["stable"] for r in rows] == ["False", "True"]
    for stem in ("sweep_load_step_dip_rpm", "sweep_load_step_stable"):
        png = tmp_path / f"{stem}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_plots_ripple_maps_per_controller(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["sweep", "--scenario", "inductance_2x", *SMALL, "--local", "--plot", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "sweep_inductance_2x_iq_pp_a.png",
        "sweep_inductance_2x_iq_rms_ripple_a.png",
        "sweep_inductance_2x_stable.png",
    ]
    assert "baseline: 4 of 4 points stable" in result.stdout


def test_cli_controller_both_and_improved_paper() -> None:
    data = sweep_json(
        "--scenario", "inductance_2x", "-p", "L=2", "--duration", "0.12", "--local",
        "--controller", "both", "--controller", "improved_paper", "--controller", "baseline",
    )  # fmt: skip
    assert data["controllers"] == ["baseline", "improved", "improved_paper"]
    assert [p["controller"] for p in data["points"]] == data["controllers"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-p", "L=0.5:2"], "expected NAME=START:STOP:N"),
        (["-p", "L=1", "--local", "--scheduler", "tcp://127.0.0.1:1"], "either --local or"),
        (["-p", "L=1", "--local", "--workers", "2"], "--workers sizes the local Dask cluster"),
        (["-p", "L=1", "--workers", "0"], "--workers: must be positive"),
        (["-p", "L=1", "--workers", "100000"], "--workers: must lie in 1..256"),
        (["-p", "L=1e300", "--local"], "value must lie in 0.01..100"),
        (["-p", "L=1", "-p", "R=1:2:1000", "-p", "J=1:2:1000", "--local"], "at most 100000"),
        (["-p", "L=1", "--duration", "inf", "--local"], "--duration: not finite"),
        (["-p", "L=1", "--seed", "-3", "--local"], "--seed: must be non-negative"),
        (["-p", "L=1", "--controller", "pid"], "unknown controller 'pid'"),
        (["-p", "L=1", "--out", "x.txt", "--local"], "give a .csv or a .parquet file"),
        (["-p", "L=1", "--duration", "0.05", "--local"], "give at least 0.12 s"),
        (["-p", "L=1", "--duration", "-1", "--local"], "--duration: must be positive"),
    ],
)
def test_cli_refuses_with_one_line_and_exit_2(args: list[str], message: str) -> None:
    result = runner.invoke(app, ["sweep", "--scenario", "inductance_2x", *args])
    assert result.exit_code == 2
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert result.stdout == ""


def test_cli_unknown_scenario() -> None:
    result = runner.invoke(app, ["sweep", "--scenario", "nope", "-p", "L=1", "--local"])
    assert result.exit_code == 2
    assert "unknown scenario 'nope'" in result.stderr


def test_cli_without_dask_says_how_to_get_it(monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec

    def no_distributed(name: str, *a: Any, **k: Any) -> Any:
        return None if name == "distributed" else real(name, *a, **k)

    monkeypatch.setattr(importlib.util, "find_spec", no_distributed)
    result = runner.invoke(app, ["sweep", "--scenario", "inductance_2x", "-p", "L=1"])
    assert result.exit_code == 2
    assert result.stderr.strip() == f"error: {DASK_MISSING}"
    # --local needs no Dask
    local = runner.invoke(app, ["sweep", "--scenario", "inductance_2x", *SMALL, "--local"])
    assert local.exit_code == 0, local.output


@pytest.mark.skipif(importlib.util.find_spec("pyarrow") is not None, reason="pyarrow installed")
def test_cli_parquet_without_pyarrow_says_how_to_get_it(tmp_path: Path) -> None:
    out = tmp_path / "t.parquet"
    result = runner.invoke(
        app, ["sweep", "--scenario", "inductance_2x", *SMALL, "--local", "--out", str(out)]
    )
    assert result.exit_code == 2
    assert "needs pyarrow: pip install 'pmsm-drive[parquet]'" in result.stderr
    assert not out.exists()


@pytest.mark.skipif(importlib.util.find_spec("pyarrow") is None, reason="pyarrow not installed")
def test_cli_parquet_table(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    out = tmp_path / "t.parquet"
    data = sweep_json("--scenario", "inductance_2x", *SMALL, "--local", "--out", str(out))
    table = pq.read_table(out).to_pylist()
    assert [r["iq_pp_a"] for r in table] == [p["metrics"]["iq_pp_a"] for p in data["points"]]
