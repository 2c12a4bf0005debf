"""`drive plot FILE`: the signals of a dump CSV, a run's trace or a python-can log over time.

The file is the CSV of ``drive dump --out`` or ``drive decode``, a run's ``trace.csv``, or a
python-can log decoded through the DBC. The panels of the file's mode with a signal in it are
drawn (``cli.panels.panels_for``; ``--signal`` chooses), references dashed under the measured
trace, one column of panels per node; a file of frames is drawn on the ECU's own time
(``EcuClock``) where it can be. The formats, the trace's columns and the panels are in
docs/inputs.md ("Output files").
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from can_protocol.errors import InvalidInput
from cli.common import NodeFilterOpt, fail, nodes_or_fail, path_option, stderr
from cli.panels import COLUMNS, Axes, Panel, Series, panels_for, panels_of

IMAGE_SUFFIXES = (".png", ".svg", ".pdf")
"""What ``drive plot --out`` writes (matplotlib's Agg backend, by the suffix)."""

TIME_COLUMNS = ("timestamp", "t")
"""The time column of a dump CSV and of a run's trace, s."""

_CLOCK_COLUMNS = ("message", "counter", "T_s")
"""The cells of a dump CSV that ``EcuClock`` reads."""


class DumpFileError(InvalidInput):
    """The file is not a readable dump CSV, trace or log; ``str`` is one line."""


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


def _add(
    axes: Axes, node: int | None, name: str, t: float, value: float, clock: EcuClock | None
) -> None:
    """A sample of ``name`` at ``t``, s, noted by ``clock`` (a file of frames) if given."""
    s = axes.setdefault(node, {}).setdefault(name, Series([], []))
    s.t.append(t)
    s.values.append(value)
    if clock is not None:
        assert node is not None
        clock.note(node, name)


@dataclass(frozen=True, slots=True)
class _Columns:
    """Where a CSV keeps what is read: the time, the node (None: a run's trace), the wanted
    signals (index, name) and the cells ``EcuClock`` reads (None: not a file of frames)."""

    time: int
    node: int | None
    signals: list[tuple[int, str]]
    clock: list[int | None] | None

    @classmethod
    def of(cls, path: Path, header: list[str] | None, wanted: set[str]) -> _Columns:
        """The columns of ``header``; DumpFileError without a time column."""
        time_column = next((c for c in TIME_COLUMNS if header and c in header), None)
        if header is None or time_column is None:
            raise DumpFileError(
                f"{path}: not a drive dump CSV or run trace (no timestamp or t column)"
            )
        node = header.index("node") if "node" in header else None
        frames = node is not None and "message" in header
        return cls(
            time=header.index(time_column),
            node=node,
            signals=[(i, name) for i, name in enumerate(header) if name in wanted],
            clock=[header.index(c) if c in header else None for c in _CLOCK_COLUMNS]
            if frames
            else None,
        )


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
            columns = _Columns.of(path, next(reader, None), wanted)
            return _read_rows(
                path, reader, columns, nodes, None if columns.clock is None else clock
            )
    except OSError as exc:
        raise DumpFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise DumpFileError(f"{path}: not a text CSV file") from None
    except csv.Error as exc:
        raise DumpFileError(f"{path}: bad CSV ({exc})") from None


def _read_rows(
    path: Path,
    reader: Iterator[list[str]],
    columns: _Columns,
    nodes: list[int] | None,
    clock: EcuClock | None,
) -> Axes:
    """The rows after the header, of ``nodes`` (all by default); DumpFileError at the first
    cell that is not a number."""
    axes: Axes = {}
    t0: float | None = None
    for line, row in enumerate(reader, start=2):
        if not row:
            continue
        try:
            t = float(row[columns.time])
            if t0 is None:
                t0 = t
            node = None if columns.node is None else int(row[columns.node])
            if nodes is not None and node is not None and node not in nodes:
                continue
            _read_row(row, t - t0, node, columns, axes, clock)
        except (ValueError, IndexError) as exc:
            raise DumpFileError(f"{path}:{line}: not a number ({exc})") from None
    return axes


def _read_row(
    row: list[str],
    t: float,
    node: int | None,
    columns: _Columns,
    axes: Axes,
    clock: EcuClock | None,
) -> None:
    """One row at ``t``, s: fed to ``clock`` (a file of frames), its wanted cells kept."""
    if clock is not None:
        assert node is not None and columns.clock is not None
        message, counter, T_s = (
            "" if c is None or c >= len(row) else row[c] for c in columns.clock
        )
        clock.frame(node, message, counter, T_s, t)
    for i, name in columns.signals:
        cell = row[i] if i < len(row) else ""
        if cell:
            _add(axes, node, name, t, float(cell), clock)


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
                    _add(axes, record.node, name, record.timestamp - t0, float(value), clock)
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

    A position run's trace: reference vs true position, following error, speed, currents.

    A torque run's trace: reference vs true torque, currents.

    Several axes (nodes) in the file: one column of panels per node; --node chooses.
    """
    nodes = nodes_or_fail(node)
    lo, hi = _window_or_fail(t_from, t_to)
    target = _image_or_fail(path_option("--out", out) or file.with_suffix(".png"))
    chosen, wanted = _chosen(signal)
    clock = EcuClock()
    axes = read_series(file, wanted, nodes, clock)
    _check_nodes(file, axes, nodes)
    _check_values(file, axes, signal, wanted)
    axes, time_label = _on_ecu_time(axes, clock)
    axes = {n: c for n, a in axes.items() if (c := crop(a, lo, hi))}
    if not axes:
        fail(f"{file}: no sample between {lo:g} s and {hi:g} s")
    panels = chosen or panels_for({name for series in axes.values() for name in series})
    # matplotlib only once the file is read and checked: a bad file fails in a fraction of
    # the time.
    from cli.plots import plot_axes

    try:
        plot_axes(axes, file.name, target, panels, time_label)
    except OSError as exc:
        fail(f"cannot write {target}: {exc.strerror or exc}")
    stderr.print(f"wrote {target}", highlight=False, soft_wrap=True)


def _chosen(signal: list[str] | None) -> tuple[list[Panel] | None, set[str]]:
    """The panels of ``--signal`` (None: the file's mode chooses) and the columns to read."""
    if not signal:
        return None, set(COLUMNS)
    chosen = panels_of(tuple(dict.fromkeys(signal)))
    return chosen, {name for p in chosen for name in p.columns}


def _window_or_fail(t_from: float | None, t_to: float | None) -> tuple[float, float]:
    """The time window of ``--from`` and ``--to``, s (the whole file by default)."""
    for name, value in (("--from", t_from), ("--to", t_to)):
        if value is not None and not math.isfinite(value):
            fail(f"{name} must be a finite number of seconds, got {value}")
        if value is not None and value < 0:
            fail(f"{name} is seconds from the first row, not negative: got {value}")
    lo = 0.0 if t_from is None else t_from
    hi = math.inf if t_to is None else t_to
    if hi <= lo:
        fail(f"--to {t_to} must be after --from {lo:g}")
    return lo, hi


def _image_or_fail(target: Path) -> Path:
    """``target``, an image in a directory that exists."""
    if target.suffix.lower() not in IMAGE_SUFFIXES:
        fail(f"--out {target}: give one of {', '.join(IMAGE_SUFFIXES)}")
    if not target.parent.is_dir():
        fail(f"cannot write {target}: directory {target.parent} does not exist")
    return target


def _check_nodes(file: Path, axes: Axes, nodes: list[int] | None) -> None:
    """Every node of ``--node`` has a value in the file (a run's trace has no nodes)."""
    if nodes is not None and None in axes:
        fail(f"{file}: a run's trace is one axis (no node column); --node does not apply")
    absent = [str(n) for n in nodes or [] if n not in axes]
    if absent:
        fail(f"{file}: no value of node {', '.join(absent)} in the file")


def _check_values(file: Path, axes: Axes, signal: list[str] | None, wanted: set[str]) -> None:
    """Every signal of ``--signal`` (by default: some signal) has values, all finite."""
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


def _on_ecu_time(axes: Axes, clock: EcuClock) -> tuple[Axes, str]:
    """The samples on the ECU's time where the file of frames tells it (said on stderr
    either way), and the time axis's label."""
    if not clock.frames:  # a run's trace, whose t is the run's own time already
        return axes, "time (s)"
    why = clock.missing(list(axes))
    if why is not None:
        stderr.print(f"time: as received ({why})", highlight=False, soft_wrap=True)
        return axes, "time (s)"
    stderr.print("time: the ECU's (Feedback periods x T_s of Identity)")
    return clock.retime(axes), "ECU time (s)"
