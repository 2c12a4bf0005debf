"""`drive plot FILE`: the signals of a dump CSV, a run's trace or a python-can log over time.

The file is the CSV of ``drive dump --out`` or ``drive decode``, a run's ``trace.csv``, or a
python-can log decoded through the DBC. Every panel with a signal in the file is drawn
(``--signal`` chooses), references dashed under the measured trace, one column of panels per
node; a file of frames is drawn on the ECU's own time (``EcuClock``) where it can be. The
formats and the time axis are in docs/inputs.md ("Output files").
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from can_protocol.errors import InvalidInput
from cli.common import NodeFilterOpt, fail, nodes_or_fail, path_option, stderr

if TYPE_CHECKING:
    from matplotlib.figure import Figure

IMAGE_SUFFIXES = (".png", ".svg", ".pdf")
"""What ``drive plot --out`` writes (matplotlib's Agg backend, by the suffix)."""

TIME_COLUMNS = ("timestamp", "t")
"""The time column of a dump CSV and of a run's trace, s."""

_CLOCK_COLUMNS = ("message", "counter", "T_s")
"""The cells of a dump CSV that ``EcuClock`` reads."""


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
    "true_speed_rpm": "speed (true, plant)",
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


class DumpFileError(InvalidInput):
    """The file is not a readable dump CSV, trace or log; ``str`` is one line."""


@dataclass(frozen=True, slots=True)
class Series:
    """One signal's samples: time from the first row of the file, s, and values."""

    t: list[float]
    values: list[float]


Axes = dict[int | None, dict[str, Series]]
"""Per node (None: a file without a node column, a run's trace), the samples per signal."""


class EcuClock:
    """The ECU's own time of the frames of a capture, from what the protocol gives.

    An ECU sends one ``Feedback`` per control period, in every state, with a 4-bit alive
    counter, and announces its period ``T_s`` in ``Identity`` (every second). A ``Feedback``'s
    ECU time is ``T_s`` times the periods since the node's first ``Feedback`` in the file,
    counted from the steps of its counter modulo 16 (lost frames count as the periods they
    were; a loss of 16 or more in a row is short by 16 periods each, which no receiver can
    tell either); every other frame of the node belongs to the period of the latest
    ``Feedback`` before it (the command answering it, the telemetry of that period). The
    origin of each node is when its first ``Feedback`` was received, from the file's first
    row, so that the axes of several nodes start together.

    This is the time of the drive: in lockstep the ECU advances only with the host's answers,
    so the reception timestamps of a lockstep capture run slower (a 0.2 s load step received
    over 0.73 s), and in real time it is free of the reception jitter.

    ``frame`` is fed every row in file order, ``note`` every sample taken from it; ``retime``
    then puts the samples on the ECU's time.
    """

    def __init__(self) -> None:
        self._counter: dict[int, int] = {}  # per node, the last Feedback's alive counter
        self._period: dict[int, int] = {}  # per node, periods since its first Feedback
        self._origin: dict[int, float] = {}  # per node, its first Feedback's row time, s
        self._T_s: dict[int, float] = {}
        self._samples: dict[tuple[int, str], list[int | None]] = {}
        self.frames = False

    def frame(self, node: int, message: str, counter: str, T_s: str, t: float) -> None:
        """One row: its node, message, alive counter and ``T_s`` cells (text, empty when
        absent), and its time from the file's first row, s."""
        self.frames = True
        if message == "Feedback" and counter:
            c = int(counter)
            last = self._counter.get(node)
            if last is None:
                self._period[node] = 0
                self._origin[node] = t
            else:
                self._period[node] += (c - last) % 16
            self._counter[node] = c
        elif message == "Identity" and T_s:
            self._T_s[node] = float(T_s)

    def note(self, node: int, name: str) -> None:
        """A sample of ``name`` taken from the row just fed."""
        self._samples.setdefault((node, name), []).append(self._period.get(node))

    def missing(self, nodes: list[int | None]) -> str | None:
        """Why the samples of ``nodes`` cannot be put on the ECU's time, or None if they can."""
        for node in nodes:
            if node is None:
                return "no node column"
            if node not in self._origin:
                return f"no Feedback of node {node} in the file"
            if node not in self._T_s:
                return f"no Identity of node {node} (its T_s) in the file"
        return None

    def retime(self, axes: Axes) -> Axes:
        """The samples on the ECU's time (``missing`` must be None); a sample before its
        node's first ``Feedback`` has none and is left out."""
        out: Axes = {}
        for node, series in axes.items():
            assert node is not None
            origin, T_s = self._origin[node], self._T_s[node]
            for name, s in series.items():
                kept = [
                    (origin + k * T_s, v)
                    for k, v in zip(self._samples[(node, name)], s.values, strict=True)
                    if k is not None
                ]
                if kept:
                    out.setdefault(node, {})[name] = Series(
                        [t for t, _ in kept], [v for _, v in kept]
                    )
        return out


def _add(axes: Axes, node: int | None, name: str, t: float, value: float) -> None:
    s = axes.setdefault(node, {}).setdefault(name, Series([], []))
    s.t.append(t)
    s.values.append(value)


def read_dump_csv(
    path: Path, wanted: set[str], nodes: list[int] | None = None, clock: EcuClock | None = None
) -> Axes:
    """The samples of the wanted signals present in a dump CSV or a run's trace, per node.

    Parameters
    ----------
    path : Path
        A CSV written by ``drive dump --out``, ``drive decode`` or ``drive run --out``.
    wanted : set of str
        Signal names to read; absent columns are skipped.
    nodes : list of int, optional
        Only the rows of these nodes (axes of a shared bus); all rows by default.
    clock : EcuClock, optional
        Fed every row of a file of frames (a dump), to put the samples on the ECU's time.

    Returns
    -------
    Axes
        Per node with at least one value (None for a file without a node column), per
        signal found with at least one value; time from the file's first row, whatever its
        node.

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
            node_col = header.index("node") if "node" in header else None
            columns = [(i, name) for i, name in enumerate(header) if name in wanted]
            frames = node_col is not None and "message" in header
            if clock is not None and frames:
                cells = [header.index(c) if c in header else None for c in _CLOCK_COLUMNS]
            else:
                clock = None
            axes: Axes = {}
            t0: float | None = None
            for line, row in enumerate(reader, start=2):
                if not row:
                    continue
                try:
                    t = float(row[t_col])
                    if t0 is None:
                        t0 = t
                    node = None if node_col is None else int(row[node_col])
                    if nodes is not None and node is not None and node not in nodes:
                        continue
                    if clock is not None:
                        assert node is not None
                        message, counter, T_s = (
                            "" if c is None or c >= len(row) else row[c] for c in cells
                        )
                        clock.frame(node, message, counter, T_s, t - t0)
                    for i, name in columns:
                        cell = row[i] if i < len(row) else ""
                        if cell:
                            _add(axes, node, name, t - t0, float(cell))
                            if clock is not None:
                                assert node is not None
                                clock.note(node, name)
                except (ValueError, IndexError) as exc:
                    raise DumpFileError(f"{path}:{line}: not a number ({exc})") from None
    except OSError as exc:
        raise DumpFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise DumpFileError(f"{path}: not a text CSV file") from None
    except csv.Error as exc:
        raise DumpFileError(f"{path}: bad CSV ({exc})") from None
    return axes


def read_log_series(
    path: Path, wanted: set[str], nodes: list[int] | None = None, clock: EcuClock | None = None
) -> Axes:
    """The samples of the wanted signals in a python-can log, decoded through the DBC, per
    node (as ``read_dump_csv``, ``clock`` fed every frame decoded).

    Raises
    ------
    DumpFileError
        The log cannot be read.
    """
    from cli.decode import LogFileError, monitor_or_fail, read_log

    axes: Axes = {}
    t0: float | None = None
    try:
        for record in read_log(path, monitor_or_fail(None, nodes)):
            if t0 is None:
                t0 = record.timestamp
            if clock is not None:
                T_s = record.values.get("T_s")
                clock.frame(
                    record.node,
                    record.message,
                    str(record.counter) if record.counter >= 0 else "",
                    "" if T_s is None else str(T_s),
                    record.timestamp - t0,
                )
            for name, value in record.values.items():
                if name in wanted and isinstance(value, int | float):
                    _add(axes, record.node, name, record.timestamp - t0, float(value))
                    if clock is not None:
                        clock.note(record.node, name)
    except LogFileError as exc:
        raise DumpFileError(str(exc)) from None
    return axes


def read_series(
    path: Path, wanted: set[str], nodes: list[int] | None = None, clock: EcuClock | None = None
) -> Axes:
    """A CSV (dump or trace) by its suffix ``.csv``; any other file as a python-can log."""
    if path.suffix.lower() == ".csv":
        return read_dump_csv(path, wanted, nodes, clock)
    return read_log_series(path, wanted, nodes, clock)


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
    """Draw the panels of one axis (by default every panel with data) into an image; return
    them (see ``plot_axes``)."""
    return plot_axes({None: series}, title, path, panels)


def plot_axes(
    axes_series: Axes,
    title: str,
    path: Path,
    panels: list[Panel] | None = None,
    time_label: str = "time (s)",
) -> list[Panel]:
    """Draw the panels of ``axes_figure`` into an image; return them."""
    from cli.plots import save_figure

    fig, panels = axes_figure(axes_series, title, panels, time_label)
    save_figure(fig, path)
    return panels


def axes_figure(
    axes_series: Axes,
    title: str,
    panels: list[Panel] | None = None,
    time_label: str = "time (s)",
) -> tuple[Figure, list[Panel]]:
    """The figure of the panels (by default every panel with data on some axis), one column
    per node, each titled with its node when the file names nodes; and the panels.

    References are dashed and drawn under the measured traces; each axis is labelled with
    its quantity and unit; one time axis for every column, spanning the samples drawn; the
    columns of a row share their value axis, so that axes compare at a glance.
    """
    import matplotlib.pyplot as plt

    if panels is None:
        panels = [p for p in PANELS if any(s in a for a in axes_series.values() for s in p.signals)]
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
        where = "" if node is None else f"node {node}: "
        ax.set_title(where + panel.title, fontsize=10, loc="left")
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize=9)
        if ax.lines:
            ax.legend(loc="upper right", fontsize=8)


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
        float | None, typer.Option("--from", help="Start of the time window, s on the time axis.")
    ] = None,
    t_to: Annotated[
        float | None, typer.Option("--to", help="End of the time window, s on the time axis.")
    ] = None,
    node: NodeFilterOpt = None,
) -> None:
    """Plot a dump CSV, a run's trace.csv or a python-can log over time.

    Several axes (nodes) in the file: one column of panels per node; --node chooses.
    """
    nodes = nodes_or_fail(node)
    for name, value in (("--from", t_from), ("--to", t_to)):
        if value is not None and not math.isfinite(value):
            fail(f"{name} must be a finite number of seconds, got {value}")
        if value is not None and value < 0:
            fail(f"{name} is seconds from the first row, not negative: got {value}")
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
    clock = EcuClock()
    axes = read_series(file, wanted, nodes, clock)
    if nodes is not None and None in axes:
        fail(f"{file}: a run's trace is one axis (no node column); --node does not apply")
    absent = [str(n) for n in nodes or [] if n not in axes]
    if absent:
        fail(f"{file}: no value of node {', '.join(absent)} in the file")
    found = {name for series in axes.values() for name in series}
    if signal:
        missing = [name for name in signal if name not in found]
        if missing:
            fail(f"{file}: no value of {', '.join(missing)} in the file")
    elif not found:
        fail(f"{file}: none of the plotted signals ({', '.join(sorted(wanted))}) has a value")
    bad = sorted(
        {n for a in axes.values() for n, s in a.items() if not all(map(math.isfinite, s.values))}
    )
    if bad:
        fail(f"{file}: non-finite values in {', '.join(bad)}")
    time_label = "time (s)"
    if clock.frames:  # frames, not a run's trace (whose t is the run's own time already)
        why = clock.missing(list(axes))
        if why is None:
            axes = clock.retime(axes)
            time_label = "ECU time (s)"
            stderr.print("time: the ECU's (Feedback periods x T_s of Identity)")
        else:
            stderr.print(f"time: as received ({why})", highlight=False, soft_wrap=True)
    axes = {n: c for n, a in axes.items() if (c := crop(a, lo, hi))}
    if not axes:
        fail(f"{file}: no sample between {lo:g} s and {hi:g} s")
    panels = panels_of(tuple(dict.fromkeys(signal))) if signal else None
    try:
        plot_axes(axes, file.name, target, panels, time_label)
    except OSError as exc:
        fail(f"cannot write {target}: {exc.strerror or exc}")
    stderr.print(f"wrote {target}", highlight=False, soft_wrap=True)
