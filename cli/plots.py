"""Figures in the manner of the paper's: baseline and improved side by side, same axes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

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


FIGURES: dict[str, tuple[str, tuple[str, ...], str, float]] = {
    # scenario: (file stem, signals, title, start of the time axis in s)
    "speed_step": ("fig9_speed_step", ("speed_rpm", "speed_ref_rpm"), "Fig. 9: speed step", 0.0),
    "load_step": ("fig10_load_step", ("speed_rpm",), "Fig. 10: 5 N m load at 300 r/min", 0.0),
    "load_step_200": ("fig11_load_step_200", ("i_d", "i_q"), "Fig. 11: load at 200 r/min", 0.0),
    # Fig. 7 shows the steady state: the window the ripple metrics use.
    "inductance_2x": ("fig7_inductance_2x", ("i_q",), "Fig. 7: plant L = 2x model", 0.1),
    "inductance_0p5x": ("fig7b_inductance_0p5x", ("i_q",), "plant L = 0.5x model", 0.1),
}
UNITS = {"speed_rpm": "r/min", "speed_ref_rpm": "r/min", "i_d": "A", "i_q": "A"}


def plot_comparison(
    traces: dict[str, Trace], signals: tuple[str, ...], title: str, path: Path, t_from: float = 0.0
) -> None:
    """One column per controller, one row per unit, shared axes."""
    names = list(traces)
    units = sorted({UNITS.get(s, "") for s in signals})
    fig, axes = plt.subplots(
        len(units),
        len(names),
        figsize=(5 * len(names), 2.8 * len(units)),
        sharex=True,
        sharey="row",
        squeeze=False,
    )
    for col, name in enumerate(names):
        tr = traces[name]
        m = tr.t >= t_from
        for row, unit in enumerate(units):
            ax = axes[row][col]
            for s in signals:
                if UNITS.get(s, "") == unit:
                    ax.plot(tr.t[m], tr[s][m], lw=0.8, label=s)
            ax.set_ylabel(unit)
            ax.grid(True, alpha=0.3)
            if row == 0:
                ax.set_title(name)
            if row == len(units) - 1:
                ax.set_xlabel("t (s)")
            ax.legend(loc="best", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)


def plot_paper_figures(traces: dict[str, dict[str, Trace]], out_dir: Path) -> list[Path]:
    """The figures of every scenario that has one; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for scenario, (stem, signals, title, t_from) in FIGURES.items():
        if scenario in traces:
            path = out_dir / f"{stem}.png"
            plot_comparison(traces[scenario], signals, title, path, t_from)
            written.append(path)
    return written


def plot_run(trace: Trace, title: str, path: Path) -> None:
    """Speed, currents, voltages and observer outputs of one run over time."""
    groups = (
        (("speed_rpm", "speed_ref_rpm"), "r/min"),
        (("i_d", "i_q", "i_q_ref"), "A"),
        (("u_d", "u_q"), "V"),
        (("g_d_hat", "g_q_hat"), "A/s"),
        (("f_hat",), "rad/s^2"),
    )
    fig, axes = plt.subplots(len(groups), 1, figsize=(9, 2.0 * len(groups)), sharex=True)
    for ax, (sigs, unit) in zip(axes, groups, strict=True):
        for s in sigs:
            ax.plot(trace.t, trace[s], lw=0.8, label=s)
        ax.set_ylabel(unit)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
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
    bins = np.geomspace(10.0, max(max(values, default=1e3), 1e3) * 1.01, 80)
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
    refused cells hatched grey, unstable or faulted cells marked with a cross."""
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
                    ax.bar(x, 0.0, width, color="0.8")
                    ax.text(x, 0.0, "r", ha="center", va="bottom", fontsize=7, color="0.4")
                    continue
                ax.bar(x, c.dip_true_rpm, width, color=f"C{j}", label=preset if i == 0 else None)
                if not c.stable:
                    ax.plot(x, c.dip_true_rpm, "kx", markersize=8)
        ax.set_xticks(range(len(rates)), [f"{r / 1000:g} kHz" for r in rates])
        ax.set_title(motor, fontsize=9)
        ax.set_ylabel("load dip, true speed (r/min)")
        ax.set_yscale("log")
        ax.grid(True, axis="y", alpha=0.3)
    handles = {}
    for ax in axes[0]:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    fig.legend(handles.values(), handles.keys(), loc="upper right", fontsize=7)
    fig.suptitle("matrix: r = refused by the rules, x = not stable or faulted", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
