"""The figures of `make run`: run.png's panels and title, the paper figures' zoom and metrics.

The figures are inspected as matplotlib objects (axes, labels, lines, texts), never as pixels.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from typer.testing import CliRunner

from cli.main import app
from cli.plots import FIGURES, Setting, comparison_figure, plot_paper_figures, run_figure
from drive.control import PRESETS, RPM_PER_RAD_S, ControllerConfig, MotorParams
from drive.host import Trace
from sim_backend.experiments import (
    PAPER_SCENARIOS,
    BenchConfig,
    ExperimentResult,
    Scenario,
    run_experiments,
    run_lockstep,
)

SETTING = Setting("Table 1 motor", 540.0, 10_000.0, "embedded virtual bus (lockstep)")


def _lines(ax: Axes) -> dict[str, np.ndarray]:
    return {str(ln.get_label()): np.asarray(ln.get_ydata()) for ln in ax.lines}


def _row(ax: Axes) -> int:
    spec = ax.get_subplotspec()
    assert spec is not None
    return int(spec.rowspan.start)


def _texts(fig: Figure) -> str:
    return "\n".join(t.get_text() for ax in fig.axes for t in ax.texts)


@pytest.fixture(scope="module")
def load_step_run() -> tuple[Scenario, Trace]:
    sc = PAPER_SCENARIOS["load_step"]
    bench = BenchConfig(T_s=1e-4)
    return sc, run_lockstep(sc, PRESETS["improved"], MotorParams(), bench).trace


def test_run_figure_has_a_load_panel_with_the_true_load_and_the_estimate(
    load_step_run: tuple[Scenario, Trace],
) -> None:
    sc, trace = load_step_run
    motor = MotorParams()
    estimate = motor.load_torque(trace["f_hat"], trace["speed_rpm"] / RPM_PER_RAD_S)
    fig, _ = run_figure(trace, "load_step / improved", SETTING, estimate)
    panels = {ax.get_title(loc="left"): ax for ax in fig.axes}
    assert "load torque" in panels
    lines = _lines(panels["load torque"])
    true = lines["load torque (dynamometer)"]
    # The plant's load: the scenario's 5 N m step, as the plant felt it (the dynamometer's
    # command reaches it over the bus).
    on = (trace.t > 0.15) & (trace.t < 0.25)
    assert np.allclose(true[on], sc.tau_load.value(0.2))
    assert np.allclose(true[trace.t < 0.09], 0.0)
    hat = lines["load torque (observer estimate)"]
    assert abs(float(np.mean(hat[on])) - 5.0) < 0.5
    title = fig.get_suptitle()
    assert "Table 1 motor" in title and "10 kHz" in title and "virtual bus" in title


def test_drive_run_titles_its_figure_with_motor_rate_and_bus(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import cli.run

    drawn: list[tuple[str, Setting, np.ndarray | None]] = []
    real = cli.run.plot_run

    def spy(
        trace: Trace, title: str, path: Path, setting: Setting, estimate: np.ndarray | None
    ) -> None:
        drawn.append((title, setting, estimate))
        real(trace, title, path, setting, estimate)

    monkeypatch.setattr(cli.run, "plot_run", spy)
    out = tmp_path / "run"
    args = ["run", "--scenario", "load_step", "--rate", "4000", "--duration", "0.15"]
    res = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "run.png").stat().st_size > 0
    ((_, setting, estimate),) = drawn
    assert setting.caption() == "Table 1 motor, u_dc 540 V, 4 kHz, embedded virtual bus (lockstep)"
    assert estimate is not None


@pytest.fixture(scope="module")
def paper() -> tuple[dict[str, Scenario], ExperimentResult]:
    names = ("speed_step", "inductance_2x")
    scenarios = {n: PAPER_SCENARIOS[n] for n in names}
    presets = {n: PRESETS[n] for n in ("baseline", "improved")}

    def runner(
        sc: Scenario, cfg: ControllerConfig, motor: MotorParams, bench: BenchConfig
    ) -> Trace:
        return run_lockstep(sc, cfg, motor, bench).trace

    result = run_experiments(
        scenarios.values(), presets, MotorParams(), BenchConfig(T_s=1e-4), runner=runner
    )
    return scenarios, result


def test_fig9_has_a_zoom_around_the_step_with_the_true_overshoot(
    paper: tuple[dict[str, Scenario], ExperimentResult],
) -> None:
    scenarios, result = paper
    metrics = result.metrics["speed_step"]
    fig = comparison_figure(
        result.traces["speed_step"],
        FIGURES["speed_step"],
        metrics,
        scenarios["speed_step"],
        SETTING,
    )
    rows = {ax.get_ylabel() for ax in fig.axes}
    assert "speed, zoom (r/min)" in rows
    zoom = [ax for ax in fig.axes if _row(ax) == 1]
    assert len(zoom) == 2
    target = scenarios["speed_step"].speed_ref_rpm.value(1.0)
    for ax in zoom:
        lo, hi = ax.get_ylim()
        # The new reference fills the view: the step's 200 r/min are not on this axis.
        assert lo < target < hi and hi - lo < 0.2 * 200
        assert "speed (true, plant)" in _lines(ax)
    for name, mt in metrics.items():
        shown = f"overshoot, true speed {float(mt['overshoot_true_rpm']):.2f} r/min"
        assert shown in _texts(fig), name


def test_fig7_has_the_reference_line_and_the_ripple(
    paper: tuple[dict[str, Scenario], ExperimentResult],
) -> None:
    _, result = paper
    metrics = result.metrics["inductance_2x"]
    traces = result.traces["inductance_2x"]
    fig = comparison_figure(traces, FIGURES["inductance_2x"], metrics, None, SETTING)
    texts = _texts(fig)
    for ax, (name, mt) in zip(fig.axes, metrics.items(), strict=True):
        ref = _lines(ax)["i_q reference (mean)"]
        # drawn over the noisy i_q, which hid it in 7 of 8 panels
        drawn = {line.get_label(): line.get_zorder() for line in ax.get_lines()}
        assert drawn["i_q reference (mean)"] > max(
            z for k, z in drawn.items() if "reference" not in k
        )
        m = traces[name].t >= FIGURES["inductance_2x"].t_from
        assert np.allclose(ref, np.mean(traces[name]["i_q_ref"][m]))
        rms = 1e3 * float(mt["iq_rms_ripple_a"])
        assert f"i_q ripple {rms:.1f} mA rms" in texts
    assert not math.isnan(float(re.findall(r"([\d.]+) mA rms", texts)[0]))


def test_plot_paper_figures_writes_the_files(
    paper: tuple[dict[str, Scenario], ExperimentResult], tmp_path: Path
) -> None:
    scenarios, result = paper
    written = plot_paper_figures(
        result.traces,
        tmp_path,
        result.metrics,
        scenarios,
        SETTING,
    )
    assert {p.name for p in written} == {"fig9_speed_step.png", "fig7_inductance_2x.png"}
    assert all(p.stat().st_size > 0 for p in written)
