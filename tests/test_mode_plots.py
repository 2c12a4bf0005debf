"""The trace and the plots of each mode: the position and torque columns of trace.csv, the
panels a trace's mode picks (without rendering), and the figures of `drive run --out` and
`drive plot` of a position and a torque run (rendered, inspected as matplotlib objects)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from typer.testing import CliRunner

from cli.main import app
from cli.panels import (
    COLUMNS,
    PANELS,
    POSITION_PANELS,
    TORQUE_PANELS,
    Panel,
    panels_for,
    panels_of,
)
from cli.plot_csv import read_series
from cli.plots import LIMIT_ZOOM, axes_figure
from cli.run import write_trace_csv
from drive.control import (
    ControlOutput,
    PositionLoop,
    PositionTuning,
    Setpoint,
    TorqueFeedthrough,
)
from drive.host import POSITION_COLUMNS, SIGNALS, TORQUE_COLUMNS, Trace, TraceRecorder

runner = CliRunner()
PNG = b"\x89PNG\r\n\x1a\n"
TURN = 2.0 * math.pi
MOVE = ["--mode", "position", "--move-turns", "1", "--v-max-rpm", "1000", "--a-max-rpm-s"]


def _run(out: Path, *args: str) -> Path:
    res = runner.invoke(app, ["run", *args, "-q", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def position_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _run(tmp_path_factory.mktemp("position") / "run", *MOVE, "20000")


@pytest.fixture(scope="module")
def torque_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("torque") / "run"
    return _run(out, "--mode", "torque", "--torque-nm", "5", "--duration", "0.04")


def _header(path: Path) -> list[str]:
    with path.open(newline="") as f:
        return next(csv.reader(f))


def _column(path: Path, name: str) -> np.ndarray:
    with path.open(newline="") as f:
        return np.array([float(row[name]) for row in csv.DictReader(f)])


def _titles(panels: list[Panel]) -> list[str]:
    return [p.title for p in panels]


def _figure(path: Path) -> Figure:
    fig, _ = axes_figure(read_series(path, set(COLUMNS)), path.name)
    return fig


def _axes(fig: Figure) -> dict[str, dict[str, tuple[str, np.ndarray]]]:
    """Per panel title, per legend label: the line style and the values drawn."""
    return {
        ax.get_title(loc="left"): {
            str(ln.get_label()): (str(ln.get_linestyle()), np.asarray(ln.get_ydata()))
            for ln in ax.lines
        }
        for ax in fig.axes
    }


# ---------------------------------------------------------------------------------------------
# The panels of a mode, no drawing


def test_a_trace_picks_its_panels_from_its_reference_column() -> None:
    today = [*SIGNALS, "t"]
    velocity = panels_for(set(today))
    assert velocity == [p for p in PANELS if any(s in today for s in p.signals)]
    assert _titles(panels_for({*today, *POSITION_COLUMNS})) == _titles(list(POSITION_PANELS))
    assert _titles(panels_for({*today, *TORQUE_COLUMNS})) == _titles(list(TORQUE_PANELS))
    # A run that was in both modes (a script switching them): both sets, each panel once.
    both = _titles(panels_for({*today, *POSITION_COLUMNS, *TORQUE_COLUMNS}))
    assert both == _titles([*POSITION_PANELS, TORQUE_PANELS[0]])


def test_a_panel_without_data_is_left_out() -> None:
    # A position run on a real bench: no true position, speed from the host's estimate; only
    # the position reference and the count otherwise.
    found = {"position_ref_turn", "position_turn", "following_error_turn"}
    assert _titles(panels_for(found)) == _titles(list(POSITION_PANELS[:2]))
    assert _titles(panels_for({"torque_ref_nm"})) == _titles([TORQUE_PANELS[0]])


def test_signal_choice_puts_each_signal_on_one_panel() -> None:
    chosen = panels_of(("speed_rpm", "true_speed_rpm", "following_error_turn", "mystery"))
    assert [p.signals for p in chosen] == [
        ("speed_rpm", "true_speed_rpm"),
        ("following_error_turn",),
        ("mystery",),
    ]
    assert chosen[1].limit == "following_error_max_turn"  # read with it, to be drawn


# ---------------------------------------------------------------------------------------------
# The trace's columns


def test_the_recorder_keeps_each_mode_in_its_periods_only(tmp_path: Path) -> None:
    rec = TraceRecorder()
    loop = PositionLoop(TorqueFeedthrough(1.0, 10.0), 1 << 12, PositionTuning(50.0, 0.5, 100.0))
    out = ControlOutput(*[0.0] * len(ControlOutput._fields))
    rec.append(0.0, out, setpoint=Setpoint.speed(10.0))
    rec.append(1.0, out, setpoint=Setpoint.position(3.0), position=loop)
    rec.append(2.0, out, setpoint=Setpoint.torque(2.5))
    tr = rec.build()
    nan = math.nan
    assert tr.theta_m_ref is not None and tr.tau_ref is not None
    np.testing.assert_array_equal(tr.theta_m_ref, [nan, 3.0, nan])
    np.testing.assert_array_equal(tr.following_error_max, [nan, 0.5, nan])
    np.testing.assert_array_equal(tr.tau_ref, [nan, nan, 2.5])
    # Without a setpoint (an in-process run of today's), the columns of today only.
    plain = TraceRecorder()
    plain.append(0.0, out)
    assert list(plain.build().columns()) == ["t", *SIGNALS]
    # In trace.csv, a period of another mode is an empty cell, which drive plot skips.
    path = tmp_path / "trace.csv"
    write_trace_csv(tr, path)
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["position_ref_turn"] for r in rows] == ["", f"{3.0 / TURN:.12g}", ""]
    assert [r["torque_ref_nm"] for r in rows] == ["", "", "2.5"]
    series = read_series(path, {"position_ref_turn", "torque_ref_nm"})[None]
    assert series["position_ref_turn"].t == [1.0] and series["torque_ref_nm"].t == [2.0]


def test_the_following_error_is_of_the_true_angle_where_known() -> None:
    t = np.arange(3.0)
    ref, count, true = np.array([0.0, 1.0, 2.0]), np.array([0.0, 0.9, 1.8]), np.full(3, 0.5)
    signals = {name: np.zeros(3) for name in SIGNALS}
    bench = Trace(t, np.zeros(3), signals, theta_m_ref=ref, theta_m_hat=count)
    assert bench.following_error() is not None
    np.testing.assert_allclose(bench.following_error(), ref - count)  # type: ignore[arg-type]
    sim = Trace(
        t,
        np.zeros(3),
        signals,
        true_theta_m=true,
        theta_m_ref=ref,
        theta_m_hat=count,
        following_error_max=np.ones(3),
    )
    np.testing.assert_allclose(sim.columns()["following_error_turn"], (ref - true) / TURN)
    assert list(bench.columns())[-3:] == [
        "position_ref_turn",
        "position_turn",
        "following_error_turn",
    ]


def test_a_velocity_trace_has_and_plots_todays_columns(tmp_path: Path) -> None:
    out = _run(tmp_path / "run", "--speed", "300", "--duration", "0.02")
    assert _header(out / "trace.csv") == ["t", *SIGNALS]
    assert list(_axes(_figure(out / "trace.csv"))) == [
        "speed",
        "rotor-frame currents",
        "rotor-frame voltages",
        "current disturbance observer",
        "ADRC total disturbance",
        "ADRC observer bandwidth",
    ]


def test_position_trace_has_the_position_columns_after_todays(position_run: Path) -> None:
    path = position_run / "trace.csv"
    assert _header(path) == ["t", *SIGNALS, *POSITION_COLUMNS]
    ref, true = _column(path, "position_ref_turn"), _column(path, "true_position_turn")
    assert abs(ref[-1] - 1.0) < 1e-9 and abs(true[-1] - 1.0) < 0.005
    error = _column(path, "following_error_turn")
    np.testing.assert_allclose(error, ref - true, rtol=1e-5, atol=1e-9)  # 6 digits
    # The host's count is the true angle to a few counts of its encoder.
    assert np.max(np.abs(_column(path, "position_turn") - true)) < 1e-3
    assert set(_column(path, "following_error_max_turn")) == {0.25}


def test_torque_trace_has_the_torque_columns_after_todays(torque_run: Path) -> None:
    path = torque_run / "trace.csv"
    assert _header(path) == ["t", *SIGNALS, *TORQUE_COLUMNS]
    ref, true = _column(path, "torque_ref_nm"), _column(path, "true_torque_nm")
    assert ref[0] == 0.0 and ref[-1] == 5.0
    assert abs(true[-1] - 5.0) < 0.2


# ---------------------------------------------------------------------------------------------
# The figures


def test_a_position_plot_draws_the_reference_against_the_true_position(
    position_run: Path,
) -> None:
    panels = _axes(_figure(position_run / "trace.csv"))
    assert list(panels) == _titles(list(POSITION_PANELS))
    position = panels["position, reference and true (turn)"]
    assert position["position reference"][0] == "--"
    assert position["position (true, plant)"][0] == "-"
    error = panels["following error, reference - position (turn)"]
    assert error["following error"][0] == "-"
    # The 0.25 turn limit is far beyond an error of about a thousandth of a turn: named, not
    # drawn (the error would be a flat line at its foot).
    assert np.max(np.abs(error["following error"][1])) < 0.25 / LIMIT_ZOOM
    ((label, (style, values)),) = [(k, v) for k, v in error.items() if k.startswith("limit")]
    assert label == "limit ±0.25 turn (off the axis)" and style == ":" and values.size == 0
    speed = panels["speed (r/min)"]
    assert {"speed reference", "speed (true, plant)", "speed (measured)"} == set(speed)


def test_a_limit_near_the_error_is_drawn_on_the_axis(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = [*MOVE, "20000", "--following-error-max-turns", "0.0002"]
    res = runner.invoke(app, ["run", *args, "-q", "--out", str(out)])
    assert res.exit_code == 3, res.output  # FOLLOWING_ERROR latched
    fig = _figure(out / "trace.csv")
    title = "following error, reference - position (turn)"
    error = _axes(fig)[title]
    assert np.allclose(error["limit ±0.0002 turn"][1], 0.0002)
    (ax,) = [ax for ax in fig.axes if ax.get_title(loc="left") == title]
    lo, hi = ax.get_ylim()
    assert lo < -0.0002 and hi > 0.0002  # both sides of the band on the axis


def test_a_torque_plot_draws_the_reference_against_the_true_torque(torque_run: Path) -> None:
    panels = _axes(_figure(torque_run / "trace.csv"))
    assert list(panels) == _titles(list(TORQUE_PANELS))
    torque = panels["torque, reference and true (N m)"]
    assert torque["torque reference"][0] == "--"
    assert torque["torque (true, plant)"][0] == "-"
    assert {"i_d", "i_q", "i_q reference"} == set(panels["rotor-frame currents (A)"])


@pytest.mark.parametrize("mode", ["position", "torque"])
def test_each_mode_renders_a_png(
    mode: str, position_run: Path, torque_run: Path, tmp_path: Path
) -> None:
    run = position_run if mode == "position" else torque_run
    png = tmp_path / f"{mode}.png"
    res = runner.invoke(app, ["plot", str(run / "trace.csv"), "-o", str(png)])
    assert res.exit_code == 0, res.output
    for image in (png, run / "run.png"):
        data = image.read_bytes()
        assert data.startswith(PNG) and len(data) > 20_000
