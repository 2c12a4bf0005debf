"""`drive plot FILE`: the signals of a dump CSV, a run's trace or a python-can log over time.

The file is one of: the CSV of ``drive dump --out`` or ``drive decode`` (``timestamp``,
``message``, ``node``, then one column per signal; a row fills only its message's signals), the
``trace.csv`` of ``drive run --out`` (``t``, then one column per signal, every row full), or a
python-can log (``.log``, ``.asc``, ``.blf``, ...: decoded through the DBC as ``drive decode``
does). Every panel with a signal in the file is drawn (``--signal`` chooses), references dashed
under the measured trace; time runs from the first row and the axis spans the data drawn.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from cli.common import NODE, fail, in_range_or_fail, path_option, stderr

IMAGE_SUFFIXES = (".png", ".svg", ".pdf")
"""What ``drive plot --out`` writes (matplotlib's Agg backend, by the suffix)."""

TIME_COLUMNS = ("timestamp", "t")
"""The time column of a dump CSV and of a run's trace, s."""


@dataclass(frozen=True, slots=True)
class Panel:
    """One axes of the figure: a title, a unit, the signals drawn on it and the quantity
    its axis is labelled with."""

    title: str
    unit: str
    signals: tuple[str, ...]
    quantity: str = ""


PANELS: tuple[Panel, ...] = (
    Panel("speed", "r/min", ("speed_rpm", "speed_ref_rpm"), "speed"),
    Panel("load torque", "N m", ("torque_load", "tau_load_hat"), "torque"),
    Panel("rotor-frame currents", "A", ("i_d", "i_q", "i_q_ref"), "current"),
    Panel("phase currents", "A", ("i_a", "i_b"), "current"),
    Panel("rotor-frame voltages", "V", ("u_d", "u_q"), "voltage"),
    Panel("stationary-frame voltages", "V", ("u_alpha", "u_beta"), "voltage"),
    Panel("DC link", "V", ("u_dc",), "voltage"),
    Panel("current disturbance observer", "A/s", ("g_d_hat", "g_q_hat"), "disturbance"),
    Panel("ADRC total disturbance", "rad/s²", ("f_hat",), "disturbance"),
    Panel("ADRC observer bandwidth", "rad/s", ("w_c0",), "bandwidth"),
)
"""Everything ``drive plot`` knows how to draw, top to bottom."""

LABELS: dict[str, str] = {
    "speed_rpm": "speed (measured)",
    "speed_ref_rpm": "speed reference",
    "torque_load": "load torque (dynamometer)",
    "tau_load_hat": "load torque (observer estimate)",
    "i_q_ref": "i_q reference",
    "g_d_hat": "d-axis estimate",
    "g_q_hat": "q-axis estimate",
    "f_hat": "f estimate",
    "w_c0": "observer bandwidth",
}
"""Legend labels where the signal's name is not one already."""


def is_reference(name: str) -> bool:
    """A reference is drawn dashed, under what follows it."""
    return name.endswith("_ref") or "_ref_" in name


class DumpFileError(ValueError):
    """The file is not a readable dump CSV, trace or log; ``str`` is one line."""


@dataclass(frozen=True, slots=True)
class Series:
    """One signal's samples: time from the first row of the file, s, and values."""

    t: list[float]
    values: list[float]


def read_dump_csv(path: Path, wanted: set[str], node: int | None = None) -> dict[str, Series]:
    """The samples of the wanted signals present in a dump CSV or a run's trace.

    Parameters
    ----------
    path : Path
        A CSV written by ``drive dump --out``, ``drive decode`` or ``drive run --out``.
    wanted : set of str
        Signal names to read; absent columns are skipped.
    node : int, optional
        Only the rows of this node (a shared bus); all rows by default.

    Returns
    -------
    dict of str to Series
        Per signal found with at least one value.

    Raises
    ------
    DumpFileError
        Unreadable file, no time column, or a cell that is not a number.
    """
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            time_column = next((c for c in TIME_COLUMNS if header and c in header), None)
            if header is None or time_column is None:
                raise DumpFileError(
                    f"{path}: not a drive dump CSV or run trace (no timestamp or t column)"
                )
            t_col = header.index(time_column)
            node_col = header.index("node") if node is not None and "node" in header else None
            columns = [(i, name) for i, name in enumerate(header) if name in wanted]
            series = {name: Series([], []) for _, name in columns}
            t0: float | None = None
            for line, row in enumerate(reader, start=2):
                if not row:
                    continue
                try:
                    t = float(row[t_col])
                    if t0 is None:
                        t0 = t
                    if node_col is not None and int(row[node_col]) != node:
                        continue
                    for i, name in columns:
                        cell = row[i] if i < len(row) else ""
                        if cell:
                            s = series[name]
                            s.values.append(float(cell))
                            s.t.append(t - t0)
                except (ValueError, IndexError) as exc:
                    raise DumpFileError(f"{path}:{line}: not a number ({exc})") from None
    except OSError as exc:
        raise DumpFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise DumpFileError(f"{path}: not a text CSV file") from None
    except csv.Error as exc:
        raise DumpFileError(f"{path}: bad CSV ({exc})") from None
    return {name: s for name, s in series.items() if s.values}


def read_log_series(path: Path, wanted: set[str], node: int | None = None) -> dict[str, Series]:
    """The samples of the wanted signals in a python-can log, decoded through the DBC.

    Raises
    ------
    DumpFileError
        The log cannot be read.
    """
    from cli.decode import LogFileError, monitor_or_fail, read_log

    series: dict[str, Series] = {}
    t0: float | None = None
    try:
        for record in read_log(path, monitor_or_fail(None, node)):
            if t0 is None:
                t0 = record.timestamp
            for name, value in record.values.items():
                if name in wanted and isinstance(value, int | float):
                    s = series.setdefault(name, Series([], []))
                    s.values.append(float(value))
                    s.t.append(record.timestamp - t0)
    except LogFileError as exc:
        raise DumpFileError(str(exc)) from None
    return series


def read_series(path: Path, wanted: set[str], node: int | None = None) -> dict[str, Series]:
    """A CSV (dump or trace) by its suffix ``.csv``; any other file as a python-can log."""
    if path.suffix.lower() == ".csv":
        return read_dump_csv(path, wanted, node)
    return read_log_series(path, wanted, node)


def crop(series: dict[str, Series], t_from: float, t_to: float) -> dict[str, Series]:
    """The samples with ``t_from <= t <= t_to`` (s), signals left empty dropped."""
    out = {}
    for name, s in series.items():
        kept = [(t, v) for t, v in zip(s.t, s.values, strict=True) if t_from <= t <= t_to]
        if kept:
            out[name] = Series([t for t, _ in kept], [v for _, v in kept])
    return out


def panels_of(signals: tuple[str, ...]) -> list[Panel]:
    """The panels that show ``signals``, in ``PANELS`` order; a signal of no panel gets one
    of its own, below (unit unknown)."""
    known = {name for p in PANELS for name in p.signals}
    panels = [
        Panel(p.title, p.unit, tuple(n for n in p.signals if n in signals), p.quantity)
        for p in PANELS
        if any(n in signals for n in p.signals)
    ]
    return panels + [Panel(name, "", (name,)) for name in signals if name not in known]


def plot_series(
    series: dict[str, Series], title: str, path: Path, panels: list[Panel] | None = None
) -> list[Panel]:
    """Draw the panels (by default every panel with data) into an image; return them.

    References are dashed and drawn under the measured traces; each axis is labelled with
    its quantity and unit; the time axis spans the samples drawn.
    """
    import matplotlib.pyplot as plt

    from cli.plots import save_figure

    if panels is None:
        panels = [p for p in PANELS if any(s in series for s in p.signals)]
    fig, axes = plt.subplots(
        len(panels), 1, figsize=(10, 2.4 * len(panels) + 0.8), sharex=True, squeeze=False
    )
    t_lo = min(s.t[0] for s in series.values())
    t_hi = max(s.t[-1] for s in series.values())
    for ax, panel in zip(axes[:, 0], panels, strict=True):
        for k, name in enumerate(panel.signals):
            if name in series:
                s = series[name]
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
        quantity = panel.quantity or panel.title
        ax.set_ylabel(f"{quantity} ({panel.unit})" if panel.unit else quantity, fontsize=9)
        ax.set_title(panel.title, fontsize=10, loc="left")
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=9)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)", fontsize=9)
    if t_hi > t_lo:
        axes[-1, 0].set_xlim(t_lo, t_hi)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    save_figure(fig, path)
    return panels


def plot_dump(series: dict[str, Series], title: str, path: Path) -> list[Panel]:
    """Draw every panel that has data; return the panels drawn."""
    return plot_series(series, title, path)


def plot(
    file: Annotated[
        Path,
        typer.Argument(
            help="A CSV of `drive dump --out` or `drive decode`, the trace.csv of `drive run"
            " --out`, or a python-can log (.log, .asc, .blf, ...)."
        ),
    ],
    out: Annotated[
        str | None, typer.Option("--out", "-o", help="PNG to write (default: FILE.png).")
    ] = None,
    signal: Annotated[
        list[str] | None,
        typer.Option("--signal", "-s", help="Plot only this signal (repeatable; default: all)."),
    ] = None,
    t_from: Annotated[
        float | None, typer.Option("--from", help="Start of the time window, s from the first row.")
    ] = None,
    t_to: Annotated[
        float | None, typer.Option("--to", help="End of the time window, s from the first row.")
    ] = None,
    node: Annotated[
        int | None, typer.Option("--node", help="Only this node's rows (shared bus).")
    ] = None,
) -> None:
    """Plot a dump CSV, a run's trace.csv or a python-can log over time."""
    if node is not None:
        in_range_or_fail("--node", node, NODE)
    for name, value in (("--from", t_from), ("--to", t_to)):
        if value is not None and not math.isfinite(value):
            fail(f"{name} must be a finite number of seconds, got {value}")
    lo = 0.0 if t_from is None else t_from
    hi = math.inf if t_to is None else t_to
    if hi <= lo:
        fail(f"--to {t_to} must be after --from {lo:g}")
    target = path_option("--out", out) or file.with_suffix(".png")
    if target.suffix.lower() not in IMAGE_SUFFIXES:
        fail(f"--out {target}: give one of {', '.join(IMAGE_SUFFIXES)}")
    if not target.parent.is_dir():
        fail(f"cannot write {target}: directory {target.parent} does not exist")
    known = {name for p in PANELS for name in p.signals}
    wanted = set(signal) if signal else known
    try:
        series = read_series(file, wanted, node)
    except DumpFileError as exc:
        fail(str(exc))
    if signal:
        missing = [name for name in signal if name not in series]
        if missing:
            fail(f"{file}: no value of {', '.join(missing)} in the file")
    elif not series:
        fail(f"{file}: none of the plotted signals ({', '.join(sorted(wanted))}) has a value")
    bad = [n for n, s in series.items() if not all(math.isfinite(v) for v in s.values)]
    if bad:
        fail(f"{file}: non-finite values in {', '.join(bad)}")
    series = crop(series, lo, hi)
    if not series:
        fail(f"{file}: no sample between {lo:g} s and {hi:g} s")
    panels = panels_of(tuple(dict.fromkeys(signal))) if signal else None
    try:
        plot_series(series, file.name, target, panels)
    except OSError as exc:
        fail(f"cannot write {target}: {exc.strerror or exc}")
    stderr.print(f"wrote {target}", highlight=False, soft_wrap=True)
