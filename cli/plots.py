"""Figures in the manner of the paper's: baseline and improved side by side, same axes."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.artist import Artist
from matplotlib.figure import Figure

from cli.common import atomic_path
from drive.host import Trace
from sim_backend.experiments import Cell, Scenario

if TYPE_CHECKING:
    from cli.plot_csv import Panel


def save_figure(fig: Any, path: Path, dpi: int = 110) -> None:
    """Save a figure (format from the suffix) atomically and close it."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)


@dataclass(frozen=True)
class Setting:
    """What a figure's title says about the run: the motor, the control rate and the bus.

    Attributes
    ----------
    motor : str
        The motor's name (its file's, or Table 1's).
    u_dc : float
        DC-link voltage, V.
    rate_hz : float
        Control rate, Hz.
    bus : str
        Where host and ECU met (the embedded virtual bus, a python-can interface, in process).
    """

    motor: str
    u_dc: float
    rate_hz: float
    bus: str

    def caption(self) -> str:
        """One line: ``Table 1 motor, u_dc 540 V, 10 kHz, virtual bus (lockstep)``."""
        return f"{self.motor}, u_dc {self.u_dc:g} V, {self.rate_hz / 1e3:g} kHz, {self.bus}"


@dataclass(frozen=True)
class PaperFigure:
    """One of the paper's figures: a row of panels per group of signals, one column per
    controller.

    Attributes
    ----------
    stem : str
        File name without the suffix.
    rows : tuple of tuple of str
        The signals of each row (the first names the axis).
    title : str
        The figure's title.
    t_from : float
        Start of the time axis, s.
    zoom_step : bool
        A last row around the new reference of a speed step (the step fills a few percent
        of the first row's axis), with the overshoot printed on it.
    ripple : bool
        The ripple of i_q (the scenario's metrics) printed on each panel, and the reference
        drawn as its mean over the window (the speed loop's noise in it would hide the
        current's).
    """

    stem: str
    rows: tuple[tuple[str, ...], ...]
    title: str
    t_from: float = 0.0
    zoom_step: bool = False
    ripple: bool = False


FIGURES: dict[str, PaperFigure] = {
    "speed_step": PaperFigure(
        "fig9_speed_step", (("speed_rpm", "speed_ref_rpm"),), "Fig. 9: speed step", zoom_step=True
    ),
    "load_step": PaperFigure(
        "fig10_load_step",
        (("speed_rpm", "speed_ref_rpm"), ("tau_load",)),
        "Fig. 10: 5 N m load at 300 r/min",
    ),
    # i_d and i_q on rows of their own: i_d's ripple is invisible on i_q's scale.
    "load_step_200": PaperFigure(
        "fig11_load_step_200", (("i_q", "i_q_ref"), ("i_d",)), "Fig. 11: load at 200 r/min"
    ),
    # Fig. 7 shows the steady state: the window the ripple metrics use.
    "inductance_2x": PaperFigure(
        "fig7_inductance_2x",
        (("i_q", "i_q_ref"),),
        "Fig. 7: plant L = 2x model",
        t_from=0.1,
        ripple=True,
    ),
    "inductance_0p5x": PaperFigure(
        "fig7b_inductance_0p5x",
        (("i_q", "i_q_ref"),),
        "Fig. 7b: plant L = 0.5x model",
        t_from=0.1,
        ripple=True,
    ),
}
AXES: dict[str, str] = {
    "speed_rpm": "speed (r/min)",
    "tau_load": "load torque (N m)",
    "i_q": "i_q (A)",
    "i_d": "i_d (A)",
}
"""The axis label of a row, by its first signal."""

ZOOM_MIN_RPM = 1.0
"""Least half-height of a speed step's zoom, r/min (a step with no overshoot at all)."""

ZOOM_S = 0.15
"""Time a speed step's zoom shows after the step, s (the slowest preset settles within it)."""


def _series(trace: Trace, name: str) -> Any:
    return trace.tau_load if name == "tau_load" else trace[name]


def _draw(
    ax: Any, t: Any, values: Any, name: str, k: int, note: str = "", over: bool = False
) -> None:
    """One signal: a reference dashed and grey under the measured traces, or ``over`` them (a
    mean through noise, hidden under it otherwise); ``note`` after a reference's label."""
    from cli.plot_csv import LABELS, is_reference

    reference = is_reference(name)
    ax.plot(
        t,
        values,
        color="0.35" if reference else f"C{k}",
        ls="--" if reference else "-",
        lw=1.2 if reference else 0.9,
        zorder=(3 if over else 1) if reference else 2,
        label=LABELS.get(name, name) + (note if reference else ""),
    )


def _note(ax: Any, text: str) -> None:
    """A figure of merit in the panel's upper left corner, on a white box over the traces."""
    ax.text(
        0.02,
        0.95,
        text,
        transform=ax.transAxes,
        ha="left",
        va="top",
        fontsize=8,
        bbox={"boxstyle": "round", "fc": "white", "ec": "0.7", "alpha": 0.9},
        zorder=5,
    )


def comparison_figure(
    traces: dict[str, Trace],
    spec: PaperFigure,
    metrics: dict[str, dict[str, float | bool]] | None = None,
    scenario: Scenario | None = None,
    setting: Setting | None = None,
) -> Figure:
    """One column per controller, one row per group of signals, shared axes; references
    dashed under the measured traces.

    ``metrics`` (by controller, the scenario's ``evaluate``) are printed where the figure
    asks for them: the i_q ripple (Fig. 7) and the overshoot of a speed step (Fig. 9, in a
    last row zoomed around the new reference, the ``scenario``'s step; the true shaft speed
    drawn there too when the trace has it).
    """
    from cli.plot_csv import is_reference

    names = list(traces)
    metrics = metrics or {}
    # The load torque is known only where it was recorded (a simulated plant).
    rows = tuple(
        r for r in spec.rows if any(np.isfinite(_series(tr, r[0])).any() for tr in traces.values())
    )
    zoom = spec.zoom_step and scenario is not None
    n_rows = len(rows) + zoom
    fig, axes = plt.subplots(
        n_rows,
        len(names),
        figsize=(4.6 * len(names), 2.6 * n_rows + 1.0),
        sharey="row",
        squeeze=False,
    )
    for col, name in enumerate(names):
        tr = traces[name]
        m = tr.t >= spec.t_from
        for row, signals in enumerate(rows):
            ax = axes[row][col]
            for k, s in enumerate(signals):
                values = _series(tr, s)[m]
                if spec.ripple and is_reference(s):
                    values = np.full_like(values, float(np.mean(values)))
                _draw(ax, tr.t[m], values, s, k, " (mean)" if spec.ripple else "", spec.ripple)
            if col == 0:
                ax.set_ylabel(AXES.get(signals[0], signals[0]), fontsize=9)
            ax.set_xlim(float(tr.t[m][0]), float(tr.t[m][-1]))
            if row == 0:
                ax.set_title(name, fontsize=10)
            if spec.ripple and name in metrics:
                mt = metrics[name]
                _note(
                    ax,
                    f"i_q ripple {1e3 * float(mt['iq_rms_ripple_a']):.1f} mA rms,"
                    f" {float(mt['iq_pp_a']):.3f} A pp",
                )
        if zoom:
            assert scenario is not None
            _zoom_step(axes[-1][col], tr, scenario, metrics.get(name, {}), col == 0)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=9)
        ax.set_xlabel("time (s)", fontsize=9)
    # Legends in the first column only, in its lower right corner: below a settled trace,
    # clear of the figures of merit in the upper left.
    for row in range(n_rows):
        ax = axes[row][0]
        if len(ax.lines) > 1:
            ax.legend(loc="lower right", fontsize=8)
    title = spec.title if setting is None else f"{spec.title}\n{setting.caption()}"
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig


def _zoom_step(ax: Any, tr: Trace, sc: Scenario, mt: dict[str, float | bool], first: bool) -> None:
    """The speed step around its new reference, and its overshoot (of the true shaft speed
    where the trace has it, else of the host's estimate)."""
    (t_step,) = sc.events
    target = sc.speed_ref_rpm.value(t_step)
    m = (tr.t >= t_step - 0.1 * ZOOM_S) & (tr.t <= t_step + ZOOM_S)
    _draw(ax, tr.t[m], tr["speed_ref_rpm"][m], "speed_ref_rpm", 0)
    _draw(ax, tr.t[m], tr["speed_rpm"][m], "speed_rpm", 0)
    lines = [f"overshoot, estimate {float(mt.get('overshoot_rpm', math.nan)):.2f} r/min"]
    overshoot = float(mt.get("overshoot_rpm", 0.0))
    if tr.true_speed_rpm is not None:
        _draw(ax, tr.t[m], tr.true_speed_rpm[m], "true_speed_rpm", 1)
        true = float(mt.get("overshoot_true_rpm", math.nan))
        lines.insert(0, f"overshoot, true speed {true:.2f} r/min")
        overshoot = max(overshoot, true)
    half = max(ZOOM_MIN_RPM, 3.0 * overshoot if math.isfinite(overshoot) else 0.0)
    lo, hi = ax.get_ylim()
    # Rows share their y axis: widen, never narrow, what another column set.
    if not first:
        half = max(half, 0.5 * (hi - lo))
    ax.set_ylim(target - half, target + half)
    ax.set_xlim(float(tr.t[m][0]), float(tr.t[m][-1]))
    if first:
        ax.set_ylabel("speed, zoom (r/min)", fontsize=9)
    _note(ax, "\n".join(lines))


def plot_paper_figures(
    traces: dict[str, dict[str, Trace]],
    out_dir: Path,
    metrics: dict[str, dict[str, dict[str, float | bool]]] | None = None,
    scenarios: dict[str, Scenario] | None = None,
    setting: Setting | None = None,
) -> list[Path]:
    """The figures of every scenario that has one; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = metrics or {}
    scenarios = scenarios or {}
    written = []
    for name, spec in FIGURES.items():
        if name in traces:
            path = out_dir / f"{spec.stem}.png"
            fig = comparison_figure(
                traces[name], spec, metrics.get(name), scenarios.get(name), setting
            )
            save_figure(fig, path)
            written.append(path)
    return written


def run_figure(
    trace: Trace,
    title: str,
    setting: Setting | None = None,
    load_estimate: np.ndarray | None = None,
) -> tuple[Figure, list[Panel]]:
    """Speed, load torque, currents, voltages and observer outputs of one run over time (the
    panels of ``drive plot``), and the panels drawn.

    The load torque panel shows the load on the shaft where the trace has it (a simulated
    plant) and ``load_estimate``, the host's (``MotorParams.load_torque`` of its f_hat).
    """
    from cli.plot_csv import Series, axes_figure

    t = trace.t.tolist()
    series = {name: Series(t, column.tolist()) for name, column in trace.signals.items()}
    if np.isfinite(trace.tau_load).any():
        series["torque_load"] = Series(t, trace.tau_load.tolist())
    if load_estimate is not None:
        series["tau_load_hat"] = Series(t, np.asarray(load_estimate, dtype=float).tolist())
    caption = title if setting is None else f"{title}\n{setting.caption()}"
    return axes_figure({None: series}, caption)


def plot_run(
    trace: Trace,
    title: str,
    path: Path,
    setting: Setting | None = None,
    load_estimate: np.ndarray | None = None,
) -> None:
    """``run_figure`` into an image."""
    fig, _ = run_figure(trace, title, setting, load_estimate)
    save_figure(fig, path)


def plot_latency_histogram(
    latencies_us: list[float], rate_hz: float, path: Path, floor_us: list[float] | None = None
) -> None:
    """Histogram of Feedback-to-VoltageCommand latency, log count axis, deadline marked.

    ``floor_us``: the transport's own round trips (ping and echo, nothing computed), drawn
    over it on the same bins.
    """
    fig, ax = plt.subplots(figsize=(7, 3.5))
    values = latencies_us + (floor_us or [])
    # Log-spaced bins on a log axis: the body (tens of us) and the tail (ms) both show.
    bins = np.geomspace(10.0, max(max(values, default=1e3), 1e3) * 1.01, 80).tolist()
    ax.hist(np.clip(latencies_us, 10.0, None), bins=bins, log=True, label="whole stack")
    if floor_us:
        ax.hist(
            np.clip(floor_us, 10.0, None),
            bins=bins,
            log=True,
            histtype="step",
            color="g",
            label="transport alone (ping/echo)",
        )
    ax.axvline(1e6 / rate_hz, color="r", lw=1, label=f"deadline ({1e6 / rate_hz:g} us)")
    ax.axvline(200.0, color="k", ls="--", lw=1, label="p99 target (200 us)")
    ax.set_xscale("log")
    ax.set_xlabel("round trip at the ECU (us)")
    ax.set_ylabel("periods")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def plot_matrix(cells: list[Cell], path: Path) -> None:
    """The matrix benchmark: one panel per motor, dip of the true speed per rate and preset;
    refused cells marked r at the foot, unstable or faulted cells marked with a cross."""
    motors = list(dict.fromkeys(c.motor for c in cells))
    presets = list(dict.fromkeys(c.preset for c in cells))
    rates = list(dict.fromkeys(c.rate_hz for c in cells))
    fig, axes = plt.subplots(1, len(motors), figsize=(4.2 * len(motors), 3.6), squeeze=False)
    width = 0.8 / len(presets)
    for ax, motor in zip(axes[0], motors, strict=True):
        by = {(c.rate_hz, c.preset): c for c in cells if c.motor == motor}
        for j, preset in enumerate(presets):
            for i, rate in enumerate(rates):
                c = by.get((rate, preset))
                x = i + (j - (len(presets) - 1) / 2) * width
                if c is None or c.refused is not None:
                    # At the foot of the axes: a log scale has no 0 to put it at.
                    ax.text(
                        x,
                        0.02,
                        "r",
                        ha="center",
                        va="bottom",
                        fontsize=7,
                        color="0.4",
                        transform=ax.get_xaxis_transform(),
                    )
                    continue
                ax.bar(x, c.dip_true_rpm, width, color=f"C{j}", label=preset if i == 0 else None)
                if not c.stable:
                    ax.plot(x, c.dip_true_rpm, "kx", markersize=8)
        ax.set_xticks(range(len(rates)), [f"{r / 1000:g} kHz" for r in rates])
        ax.set_title(motor, fontsize=9)
        ax.set_ylabel("load dip, true speed (r/min)")
        ax.set_yscale("log")
        dips = [c.dip_true_rpm for c in by.values() if c.refused is None and c.dip_true_rpm > 0]
        if dips:
            # Bars start at 0, which a log scale cannot show: start the axis below the least.
            ax.set_ylim(bottom=0.5 * min(dips))
        ax.grid(True, axis="y", alpha=0.3)
    handles: dict[str, Artist] = {}
    for ax in axes[0]:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    fig.legend(list(handles.values()), list(handles), loc="upper right", fontsize=7)
    fig.suptitle("matrix: r = refused by the rules, x = not stable or faulted", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
