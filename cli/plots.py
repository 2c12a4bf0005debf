"""Every figure of the CLI (matplotlib's Agg backend), written atomically by ``save_figure``.

Signals over time (``drive plot``, a run's ``run.png``), the paper's comparisons of controllers
side by side on the same axes (``drive bench control --plot``), the matrix and the latency
histogram of ``drive bench``, and the heat maps of ``drive sweep --plot``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.artist import Artist
from matplotlib.colors import BoundaryNorm, Colormap, ListedColormap, LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from cli.common import atomic_path
from cli.panels import LABELS, PANELS, Axes, Panel, Series, is_reference, panels_for
from drive.host import Trace
from sim_backend.experiments import Cell, Grid, MetricKind, PointResult, Scenario, Sweep


def save_figure(fig: Any, path: Path, dpi: int = 110) -> None:
    """Save a figure (format from the suffix) atomically and close it."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)


# ---------------------------------------------------------------------------------------------
# Signals over time


def plot_axes(
    axes_series: Axes,
    title: str,
    path: Path,
    panels: list[Panel] | None = None,
    time_label: str = "time (s)",
) -> list[Panel]:
    """Draw the panels of ``axes_figure`` into an image; return them."""
    fig, panels = axes_figure(axes_series, title, panels, time_label)
    save_figure(fig, path)
    return panels


def axes_figure(
    axes_series: Axes,
    title: str,
    panels: list[Panel] | None = None,
    time_label: str = "time (s)",
) -> tuple[Figure, list[Panel]]:
    """The figure of the panels (by default those of the file's mode, ``panels_for``, with
    data on some axis), one column per node, each titled with its node when the file names
    nodes; and the panels.

    References are dashed and drawn under the measured traces, a panel's limit as a red band
    of +- its value; each axis is labelled with its quantity and unit; one time axis for
    every column, spanning the samples drawn; the columns of a row share their value axis, so
    that axes compare at a glance.
    """
    if panels is None:
        panels = panels_for({name for a in axes_series.values() for name in a})
    nodes = sorted(axes_series, key=lambda n: -1 if n is None else n)
    width = 10.0 if len(nodes) == 1 else 6.0 * len(nodes)
    fig, grid = plt.subplots(
        len(panels),
        len(nodes),
        figsize=(width, 2.4 * len(panels) + 0.8),
        sharex=True,
        sharey="row",
        squeeze=False,
    )
    every = [s for a in axes_series.values() for s in a.values()]
    t_lo = min(s.t[0] for s in every)
    t_hi = max(s.t[-1] for s in every)
    for column, node in enumerate(nodes):
        _draw_column(grid[:, column], panels, axes_series[node], node)
        grid[-1, column].set_xlabel(time_label, fontsize=9)
        if t_hi > t_lo:
            grid[-1, column].set_xlim(t_lo, t_hi)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig, panels


def _draw_column(
    column: Any, panels: list[Panel], series: dict[str, Series], node: int | None
) -> None:
    """One node's panels, top to bottom."""
    for ax, panel in zip(column, panels, strict=True):
        for k, name in enumerate(panel.signals):
            if name in series:
                _draw_signal(ax, series[name], name, k)
        if panel.limit in series:
            _draw_limit(ax, series[panel.limit], panel.unit)
        _label_panel(ax, panel, node)


def _draw_signal(ax: Any, s: Series, name: str, k: int) -> None:
    """The ``k``-th signal of a panel; a reference dashed and grey, under the others."""
    reference = is_reference(name)
    ax.plot(
        s.t,
        s.values,
        color="0.35" if reference else f"C{k}",
        ls="--" if reference else "-",
        lw=1.2 if reference else 0.9,
        zorder=1 if reference else 2,
        drawstyle="steps-post",  # a sample holds until the next (sparse frames)
        label=LABELS.get(name, name),
    )


def _label_panel(ax: Any, panel: Panel, node: int | None) -> None:
    """A panel's axis label, title (with its node, if any), grid and legend."""
    quantity = panel.quantity or panel.title
    ax.set_ylabel(f"{quantity} ({panel.unit})" if panel.unit else quantity, fontsize=9)
    where = "" if node is None else f"node {node}: "
    ax.set_title(where + panel.title, fontsize=10, loc="left")
    ax.grid(True, alpha=0.3)
    ax.tick_params(labelsize=9)
    if ax.lines:
        # A mode's panels: a trace that ends in the upper right corner (a move up).
        ax.legend(loc="upper right" if panel in PANELS else "best", fontsize=8)


LIMIT_ZOOM = 5.0
"""A limit further out than this many times the largest value drawn is not put on the axis
(the trace would be a flat line at its foot): its legend entry gives it."""


def _draw_limit(ax: Any, limit: Series, unit: str) -> None:
    """A limit drawn at +- its values over time, on the axis where it is near enough to the
    traces drawn (``LIMIT_ZOOM``), else only named in the legend."""
    drawn = [np.abs(np.asarray(ln.get_ydata(), dtype=float)) for ln in ax.lines]
    peak = max((float(np.nanmax(y)) for y in drawn if np.isfinite(y).any()), default=0.0)
    reach = float(np.nanmax(np.abs(limit.values)))
    off = peak > 0.0 and reach > LIMIT_ZOOM * peak
    label = f"limit ±{reach:.4g} {unit}" + (" (off the axis)" if off else "")
    style = {"color": "C3", "ls": ":", "lw": 1.2, "drawstyle": "steps-post"}
    if off:
        ax.plot([], [], label=label, **style)
        return
    ax.plot(limit.t, limit.values, label=label, **style)
    ax.plot(limit.t, [-v for v in limit.values], **style)


# ---------------------------------------------------------------------------------------------
# The paper's figures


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


def _ripple_figure(stem: str, title: str) -> PaperFigure:
    """A figure of Fig. 7's kind: i_q in the steady state (the window the ripple metrics
    use), its ripple printed."""
    return PaperFigure(stem, (("i_q", "i_q_ref"),), title, t_from=0.1, ripple=True)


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
    "inductance_2x": _ripple_figure("fig7_inductance_2x", "Fig. 7: plant L = 2x model"),
    "inductance_0p5x": _ripple_figure("fig7b_inductance_0p5x", "Fig. 7b: plant L = 0.5x model"),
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
    names = list(traces)
    metrics = metrics or {}
    rows = _recorded(traces, spec.rows)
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
            _signals(ax, tr, m, signals, spec)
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
    _finish(fig, axes, spec.title if setting is None else f"{spec.title}\n{setting.caption()}")
    return fig


def _recorded(
    traces: dict[str, Trace], rows: tuple[tuple[str, ...], ...]
) -> tuple[tuple[str, ...], ...]:
    """The rows whose first signal some trace has: the load torque is known only where it
    was recorded (a simulated plant)."""
    return tuple(
        r for r in rows if any(np.isfinite(_series(tr, r[0])).any() for tr in traces.values())
    )


def _signals(
    ax: Any, tr: Trace, m: np.ndarray, signals: tuple[str, ...], spec: PaperFigure
) -> None:
    """One row's signals of one controller, over the samples ``m``."""
    for k, s in enumerate(signals):
        values = _series(tr, s)[m]
        if spec.ripple and is_reference(s):
            values = np.full_like(values, float(np.mean(values)))
        _draw(ax, tr.t[m], values, s, k, " (mean)" if spec.ripple else "", spec.ripple)


def _finish(fig: Figure, axes: np.ndarray, title: str) -> None:
    """Grid, ticks and time label on every panel, the legends, the title."""
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=9)
        ax.set_xlabel("time (s)", fontsize=9)
    # Legends in the first column only, in its lower right corner: below a settled trace,
    # clear of the figures of merit in the upper left.
    for ax in axes[:, 0]:
        if len(ax.lines) > 1:
            ax.legend(loc="lower right", fontsize=8)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()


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
    """The panels of ``drive plot`` of the run's ``trace.csv`` (its mode's), and the panels
    drawn: speed, load torque, currents, voltages and observer outputs of a velocity run;
    position, following error, speed and currents of a position run; torque and currents of
    a torque run.

    The load torque panel shows the load on the shaft where the trace has it (a simulated
    plant) and ``load_estimate``, the host's (``MotorParams.load_torque`` of its f_hat).
    """
    t = trace.t.tolist()
    series = {
        name: Series(t, column.tolist()) for name, column in trace.columns().items() if name != "t"
    }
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


# ---------------------------------------------------------------------------------------------
# The benchmarks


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
    for ax, motor in zip(axes[0], motors, strict=True):
        by = {(c.rate_hz, c.preset): c for c in cells if c.motor == motor}
        _matrix_panel(ax, motor, by, presets, rates)
    handles: dict[str, Artist] = {}
    for ax in axes[0]:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    fig.legend(list(handles.values()), list(handles), loc="upper right", fontsize=7)
    fig.suptitle("matrix: r = refused by the rules, x = not stable or faulted", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)


def _matrix_panel(
    ax: Any,
    motor: str,
    by: dict[tuple[float, str], Cell],
    presets: list[str],
    rates: list[float],
) -> None:
    """One motor's cells (``by`` rate and preset): a group of bars per rate, on a log axis."""
    width = 0.8 / len(presets)
    for j, preset in enumerate(presets):
        for i, rate in enumerate(rates):
            x = i + (j - (len(presets) - 1) / 2) * width
            _matrix_bar(ax, x, width, by.get((rate, preset)), j, preset if i == 0 else None)
    ax.set_xticks(range(len(rates)), [f"{r / 1000:g} kHz" for r in rates])
    ax.set_title(motor, fontsize=9)
    ax.set_ylabel("load dip, true speed (r/min)")
    ax.set_yscale("log")
    dips = [c.dip_true_rpm for c in by.values() if c.refused is None and c.dip_true_rpm > 0]
    if dips:
        # Bars start at 0, which a log scale cannot show: start the axis below the least.
        ax.set_ylim(bottom=0.5 * min(dips))
    ax.grid(True, axis="y", alpha=0.3)


def _matrix_bar(ax: Any, x: float, width: float, c: Cell | None, j: int, label: str | None) -> None:
    """One cell at ``x``: its dip in the ``j``-th preset's colour, crossed if it was not
    stable; an r at the foot if it was refused (or not run)."""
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
        return
    ax.bar(x, c.dip_true_rpm, width, color=f"C{j}", label=label)
    if not c.stable:
        ax.plot(x, c.dip_true_rpm, "kx", markersize=8)


# ---------------------------------------------------------------------------------------------
# The sweep's heat maps


MAP_METRICS: dict[MetricKind, tuple[str, ...]] = {
    MetricKind.RIPPLE: ("iq_pp_a", "iq_rms_ripple_a"),
    MetricKind.LOAD_STEP: ("dip_rpm",),
    MetricKind.SPEED_STEP: ("overshoot_rpm", "settling_s"),
    MetricKind.POSITION_MOVE: ("following_error_max_turn", "settling_s"),
    MetricKind.SPEED_RAMP: ("following_error_max_true_rpm", "settling_true_s"),
}
"""The heat maps drawn per scenario kind, besides the stability map."""

MAP_LABELS = {
    "iq_pp_a": "peak-to-peak i_q (A)",
    "iq_rms_ripple_a": "rms i_q ripple (A)",
    "dip_rpm": "speed dip under load (r/min)",
    "overshoot_rpm": "overshoot (r/min)",
    "settling_s": "settling time (s)",
    "following_error_max_turn": "largest following error (turn)",
    "following_error_max_true_rpm": "largest speed following error, true speed (r/min)",
    "settling_true_s": "settling time, true speed (s)",
}


def _axis_label(name: str) -> str:
    return f"{name} ratio (plant / model)"


def _slices(grid: Grid) -> list[dict[str, float]]:
    # The first two parameters are the map's axes; any further ones make one figure per value.
    rest = grid.axes[2:]
    if not rest:
        return [{}]
    return Grid(rest).points()


def _cells(
    results: Sequence[PointResult],
    grid: Grid,
    controller: str,
    metric: str,
    fixed: dict[str, float],
) -> np.ndarray:
    x = grid.axes[0]
    y = grid.axes[1] if len(grid.axes) > 1 else None
    z = np.full((len(y.values) if y else 1, len(x.values)), np.nan)
    for r in results:
        if r.controller != controller or any(r.params[k] != v for k, v in fixed.items()):
            continue
        i = y.values.index(r.params[y.name]) if y else 0
        j = x.values.index(r.params[x.name])
        value = r.metrics[metric]
        if metric == "stable":
            # 0: did not complete (a fault), 1: unstable, 2: stable.
            value = 0.0 if not r.metrics["completed"] else (2.0 if value else 1.0)
        z[i, j] = float(value)
    return z


def _decorate(ax: Any, grid: Grid) -> None:
    x = grid.axes[0]
    ax.set_xticks(range(len(x.values)), [f"{v:g}" for v in x.values])
    ax.set_xlabel(_axis_label(x.name))
    ny = 1
    if len(grid.axes) > 1:
        y = grid.axes[1]
        ny = len(y.values)
        ax.set_yticks(range(ny), [f"{v:g}" for v in y.values])
        ax.set_ylabel(_axis_label(y.name))
    else:
        ax.set_yticks([])
    # thin white lines between cells, so that a map of one colour still shows its grid
    ax.set_xticks(np.arange(len(x.values) + 1) - 0.5, minor=True)
    ax.set_yticks(np.arange(ny + 1) - 0.5, minor=True)
    ax.grid(which="minor", color="white", linewidth=0.6)
    ax.tick_params(which="minor", length=0)
    if len(x.values) > 10:
        ax.tick_params(axis="x", labelrotation=90)


def _annotate(ax: Any, z: np.ndarray, norm: Normalize) -> None:
    if z.size > 300:
        return
    size = 7 if z.shape[1] <= 8 else 5
    for (i, j), v in np.ndenumerate(z):
        if not math.isfinite(v):
            ax.text(j, i, "fault", ha="center", va="center", fontsize=size, color="black")
            continue
        # light text on the dark end of viridis, dark text on the light end
        color = "white" if float(norm(v)) < 0.55 else "black"
        ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=size, color=color)


def plot_sweep(results: Sequence[PointResult], sweep: Sweep, out_dir: Path) -> list[Path]:
    """Heat maps of the sweep, one panel per controller side by side with one colour scale.

    Returns the files written: per slice of any third parameter, one map per metric of the
    scenario's kind (``MAP_METRICS``) and one stability map.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    sc, grid = sweep.scenario, sweep.grid
    written = []
    for fixed in _slices(grid):
        suffix = "".join(f"_{k}{v:g}" for k, v in fixed.items())
        where = ", ".join(f"{k} = {v:g}" for k, v in fixed.items())
        for metric in (*MAP_METRICS[sc.kind], "stable"):
            zs = [_cells(results, grid, c, metric, fixed) for c in sweep.controllers]
            fig = _map_figure(zs, sweep, metric, where)
            path = out_dir / f"sweep_{sc.name}_{metric}{suffix}.png"
            save_figure(fig, path)
            written.append(path)
    return written


def _map_figure(zs: list[np.ndarray], sweep: Sweep, metric: str, where: str) -> Figure:
    """The map of one metric (``zs``, per controller) over a slice of the grid (``where``
    names it; empty for a grid of two parameters or fewer)."""
    grid, ctrls = sweep.grid, sweep.controllers
    nx = len(grid.axes[0].values)
    ny = len(grid.axes[1].values) if len(grid.axes) > 1 else 1
    fig, axes = plt.subplots(
        1,
        len(ctrls),
        figsize=(1.2 + max(4.4, 0.42 * nx + 1.2) * len(ctrls), max(3.8, 0.3 * ny + 2.2)),
        squeeze=False,
        sharey=True,
        layout="constrained",
    )
    cmap, norm, title = _map_scale(metric, zs)
    image = None
    for ax, c, z in zip(axes[0], ctrls, zs, strict=True):
        image = ax.imshow(
            np.ma.masked_invalid(z), origin="lower", aspect="auto", cmap=cmap, norm=norm
        )
        _decorate(ax, grid)
        ax.set_title(c)
        if metric != "stable":
            _annotate(ax, z, norm)
    if metric == "stable":
        fig.legend(
            handles=[
                Patch(color="#2ca02c", label="stable"),
                Patch(color="#d62728", label="unstable"),
                Patch(color="#555555", label="fault"),
            ],
            loc="outside lower center",
            ncol=3,
            fontsize=8,
        )
    elif image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), shrink=0.9, label=title)
    fig.suptitle(f"{sweep.scenario.name}: {title}" + (f" ({where})" if where else ""))
    return fig


def _map_scale(metric: str, zs: list[np.ndarray]) -> tuple[Colormap, Normalize, str]:
    """The colours of a map, their scale over the values of every panel, and its label."""
    if metric == "stable":
        cmap: Colormap = ListedColormap(["#555555", "#d62728", "#2ca02c"])
        return cmap, BoundaryNorm([-0.5, 0.5, 1.5, 2.5], cmap.N), "stability"
    finite = np.concatenate([z[np.isfinite(z)] for z in zs])
    lo = float(finite.min()) if finite.size else 0.0
    hi = float(finite.max()) if finite.size else 1.0
    # Ripple spans decades across a map (a limit cycle against a clean loop):
    # a log scale keeps both ends readable.
    log = lo > 0 and hi / lo >= 10
    norm = LogNorm(lo, hi) if log else Normalize(lo, hi if hi > lo else lo + 1)
    return (
        plt.get_cmap("viridis").with_extremes(bad="#bbbbbb"),
        norm,
        MAP_LABELS.get(metric, metric),
    )
