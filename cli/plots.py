"""Figures in the manner of the paper's: baseline and improved side by side, same axes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.artist import Artist

from cli.common import atomic_path
from drive.trace import Trace
from sim_backend.matrix import Cell


def save_figure(fig: Any, path: Path, dpi: int = 110) -> None:
    """Save a figure (format from the suffix) atomically and close it."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)


FIGURES: dict[str, tuple[str, tuple[tuple[str, ...], ...], str, float]] = {
    # scenario: (file stem, signals of each row, title, start of the time axis in s)
    "speed_step": (
        "fig9_speed_step",
        (("speed_rpm", "speed_ref_rpm"),),
        "Fig. 9: speed step",
        0.0,
    ),
    "load_step": (
        "fig10_load_step",
        (("speed_rpm", "speed_ref_rpm"), ("tau_load",)),
        "Fig. 10: 5 N m load at 300 r/min",
        0.0,
    ),
    # i_d and i_q on rows of their own: i_d's ripple is invisible on i_q's scale.
    "load_step_200": (
        "fig11_load_step_200",
        (("i_q", "i_q_ref"), ("i_d",)),
        "Fig. 11: load at 200 r/min",
        0.0,
    ),
    # Fig. 7 shows the steady state: the window the ripple metrics use.
    "inductance_2x": ("fig7_inductance_2x", (("i_q",),), "Fig. 7: plant L = 2x model", 0.1),
    "inductance_0p5x": ("fig7b_inductance_0p5x", (("i_q",),), "plant L = 0.5x model", 0.1),
}
AXES: dict[str, str] = {
    "speed_rpm": "speed (r/min)",
    "tau_load": "load torque (N m)",
    "i_q": "i_q (A)",
    "i_d": "i_d (A)",
}
"""The axis label of a row, by its first signal."""


def _series(trace: Trace, name: str) -> Any:
    return trace.tau_load if name == "tau_load" else trace[name]


def plot_comparison(
    traces: dict[str, Trace],
    rows: tuple[tuple[str, ...], ...],
    title: str,
    path: Path,
    t_from: float = 0.0,
) -> None:
    """One column per controller, one row per group of signals, shared axes; references
    dashed under the measured traces."""
    from cli.plot_csv import LABELS, is_reference

    names = list(traces)
    # The load torque is known only where the dynamometer's was recorded (a bus run).
    rows = tuple(
        r for r in rows if any(np.isfinite(_series(tr, r[0])).any() for tr in traces.values())
    )
    fig, axes = plt.subplots(
        len(rows),
        len(names),
        figsize=(4.6 * len(names), 2.6 * len(rows) + 1.0),
        sharex=True,
        sharey="row",
        squeeze=False,
    )
    for col, name in enumerate(names):
        tr = traces[name]
        m = tr.t >= t_from
        for row, signals in enumerate(rows):
            ax = axes[row][col]
            for k, s in enumerate(signals):
                reference = is_reference(s)
                ax.plot(
                    tr.t[m],
                    _series(tr, s)[m],
                    color="0.35" if reference else f"C{k}",
                    ls="--" if reference else "-",
                    lw=1.2 if reference else 0.9,
                    zorder=1 if reference else 2,
                    label=LABELS.get(s, s),
                )
            if col == 0:
                ax.set_ylabel(AXES.get(signals[0], signals[0]), fontsize=9)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=9)
            ax.set_xlim(float(tr.t[m][0]), float(tr.t[m][-1]))
            if row == 0:
                ax.set_title(name, fontsize=10)
            if row == len(rows) - 1:
                ax.set_xlabel("time (s)", fontsize=9)
            if len(signals) > 1:
                ax.legend(loc="best", fontsize=8)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    save_figure(fig, path)


def plot_paper_figures(traces: dict[str, dict[str, Trace]], out_dir: Path) -> list[Path]:
    """The figures of every scenario that has one; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for scenario, (stem, rows, title, t_from) in FIGURES.items():
        if scenario in traces:
            path = out_dir / f"{stem}.png"
            plot_comparison(traces[scenario], rows, title, path, t_from)
            written.append(path)
    return written


def plot_run(trace: Trace, title: str, path: Path) -> None:
    """Speed, load torque, currents, voltages and observer outputs of one run over time (the
    panels of ``drive plot``)."""
    from cli.plot_csv import Series, plot_series

    t = trace.t.tolist()
    series = {name: Series(t, column.tolist()) for name, column in trace.signals.items()}
    if np.isfinite(trace.tau_load).all():
        series["torque_load"] = Series(t, trace.tau_load.tolist())
    plot_series(series, title, path)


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
