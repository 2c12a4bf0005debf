"""The placement benchmark's parts: the simulator's true-speed log, its figures, the load step
of a drive-placement run, and the refusals of ``drive bench loop``'s placement options."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from can_protocol.errors import CannotRun
from cli.main import app
from cli.placements import wait_ready
from sim_backend.experiments.placement_bench import TrueSpeedLog, scenario_toml, true_figures


def log_of(rows: list[tuple[float, float, float, bool]]) -> TrueSpeedLog:
    log = TrueSpeedLog()
    for t, w, tau, on in rows:
        log.t_s.append(t)
        log.w_m_rpm.append(w)
        log.tau_load_nm.append(tau)
        log.powered.append(on)
    return log


def test_true_figures_judge_the_powered_hold_and_the_loaded_part() -> None:
    # Unpowered samples (the dynamometer holding the shaft) are left out: 1000 r/min there
    # would be a 233 % error. Powered: |0| + |-2| + |-30| + |+4| = 36 over 4: 9 r/min, 3 %;
    # the load is on from 2.0 s (half of 5 N m or more) to 3.0 s, the dip 300 - 270.
    log = log_of(
        [
            (0.0, 1000.0, 0.0, False),
            (1.0, 300.0, 0.0, True),
            (2.0, 298.0, 5.0, True),
            (2.5, 270.0, 5.0, True),
            (3.0, 304.0, 0.0, True),
        ]
    )
    figures = true_figures(log, 300.0, 5.0)
    assert figures.speed_error_true_percent == pytest.approx(3.0)
    assert figures.dip_true_rpm == pytest.approx(30.0)
    assert (figures.load_on_s, figures.load_off_s) == (2.0, 3.0)
    unloaded = true_figures(log_of([(1.0, 303.0, 0.0, True)]), 300.0, 5.0)
    assert unloaded.speed_error_true_percent == pytest.approx(1.0)
    assert math.isnan(unloaded.dip_true_rpm)
    assert math.isnan(true_figures(TrueSpeedLog(), 300.0, 5.0).speed_error_true_percent)


def test_the_true_speed_log_samples_every_n_periods_and_round_trips_through_csv(
    tmp_path: Path,
) -> None:
    class Ecu:
        k, t, tau_load, power_stage_on = 0, 0.0, 0.0, False

    ecu, log = Ecu(), TrueSpeedLog(every=4)
    for k in range(10):
        ecu.k, ecu.t, ecu.power_stage_on = k, k * 2.5e-4, k >= 4
        log.sample(ecu, 10.0 * math.pi / 30.0)  # 10 r/min
    assert log.t_s == [0.0, 1e-3, 2e-3]
    assert log.powered == [False, True, True]
    path = tmp_path / "true.csv"
    log.write_csv(path)
    back = TrueSpeedLog.read_csv(path)
    assert back.t_s == log.t_s and back.powered == log.powered
    assert back.w_m_rpm == pytest.approx([10.0] * 3)


def test_a_drive_placement_load_step_comes_at_its_scenario_time(tmp_path: Path) -> None:
    """The dynamometer counts Feedback frames, which the drive placement sends every host
    period: counted as board periods (4 kHz board, 1 kHz host), the load at 0.1 s came at 0.4 s,
    after the run."""
    scenario = tmp_path / "hold.toml"
    scenario.write_text(scenario_toml(0.4, 300.0, 5.0))
    res = CliRunner().invoke(
        app,
        [
            "run", "--rate", "4000", "--placement", "drive", "--host-rate", "1000",
            "--scenario", str(scenario), "--json", "--quiet",
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    metrics = json.loads(res.stdout)["metrics"]
    # Table 1's motor at a 1 kHz speed loop: a dip of about 150 r/min (5 r/min unloaded).
    assert metrics["dip_true_rpm"] > 50.0


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["--placement-s", "0.5"], "--placement-s"),
        (["--placement-load", "17"], "--placement-load"),
    ],
)
def test_bad_placement_options_give_one_line_and_exit_2(args: list[str], line: str) -> None:
    res = CliRunner().invoke(app, ["bench", "loop", "--json", *args])
    assert res.exit_code == 2
    assert line in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_a_simulator_that_ends_before_it_runs_is_one_line(tmp_path: Path) -> None:
    err = tmp_path / "sim.err"
    with err.open("w") as f:
        sim = subprocess.Popen(
            [sys.executable, "-c", "import sys; sys.stderr.write('bus: x\\nerror: no bus\\n')"],
            stderr=f,
        )
    sim.wait()
    with pytest.raises(CannotRun, match=r"did not start: error: no bus$"):
        wait_ready(sim, err)
