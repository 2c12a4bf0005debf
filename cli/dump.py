"""`drive dump`: an extra listener on a live bus that decodes every frame with the DBC.

The decoding and the accounting are ``can_protocol.monitor.BusMonitor`` (sans-I/O); this module
is the thin runner around it: one bus drained continuously, a CSV writer for the decoded
signals, a python-can writer for the raw frames, and a live table on stderr refreshed from the
loop itself (no extra thread). Filters, files and the way out: docs/running.md.
"""

from __future__ import annotations

import bisect
import contextlib
import csv
import importlib.util
import io
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Annotated, Any

import can
import typer
from rich import box
from rich.live import Live
from rich.table import Table

from can_protocol.codec import LAYOUTS
from can_protocol.monitor import (
    MESSAGE_NAMES,
    BusMonitor,
    CsvLayout,
    MonitorSummary,
    Record,
    format_value,
)
from cli import exitcodes
from cli.busopts import BusKwargs, BusOptions, bitrates_or_fail
from cli.common import (
    WALL_DURATION,
    JsonOut,
    MessageFilterOpt,
    NodeFilterOpt,
    atomic_path,
    fail,
    in_range_or_fail,
    nodes_or_fail,
    path_option,
    print_json,
    stderr,
)
from cli.runview import FramesLog
from drive.runtime import BusConfig, Dropped, open_bus, receive, resolve_config

RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024
"""Socket receive buffer asked for (the kernel caps it at net.core.rmem_max)."""

REFRESH_S = 0.25
"""Live table and file flush period, s."""

POLL_S = 0.05
"""Longest wait in one recv call, s: how late a stop request or the deadline is seen."""

DRAIN_LIMIT_S = 1.0
"""After a stop, how long at most to keep reading frames already queued, s."""


@dataclass(frozen=True, slots=True)
class CaptureResult:
    """What the receive loop did.

    Attributes
    ----------
    duration_s : float
        Wall-clock time from the start of the loop to its end, s.
    frames : int
        Frames received from the bus (error frames included).
    error_frames : int
        CAN error frames (logged raw, not decoded).
    unreadable : int
        Frames the interface could not unpack (``drive.runtime.bus.receive``): dropped,
        neither logged nor decoded.
    interrupted : bool
        Stopped by Ctrl-C / SIGTERM rather than by the duration.
    """

    duration_s: float
    frames: int
    error_frames: int
    unreadable: int
    interrupted: bool


def enlarge_receive_buffer(bus: can.BusABC, size: int = RECEIVE_BUFFER_BYTES) -> int | None:
    """Ask for a larger kernel receive buffer on a socket-based bus; best effort.

    Returns
    -------
    int or None
        The buffer size the kernel reports afterwards, or None if the bus has no socket
        (virtual bus: frames queue in memory, unbounded).
    """
    try:
        fd = bus.fileno()
    except (NotImplementedError, OSError, AttributeError):
        return None
    if not isinstance(fd, int) or fd < 0:
        return None
    try:
        # A duplicate of the descriptor: options apply to the bus's own socket, and closing
        # the duplicate leaves the bus untouched.
        sock = socket.socket(fileno=os.dup(fd))
    except OSError:
        return None
    with sock:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        try:
            return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
        except OSError:
            return None


def capture(
    bus: can.BusABC,
    monitor: BusMonitor,
    *,
    on_record: Callable[[Record], None] | None = None,
    raw: Callable[[can.Message], None] | None = None,
    duration: float | None = None,
    stop: Callable[[], bool] = lambda: False,
    on_refresh: Callable[[float], None] | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> CaptureResult:
    """Receive frames until the duration is over or ``stop()`` is true, then drain the bus.

    Parameters
    ----------
    bus : can.BusABC
        An open bus; not shut down here.
    monitor : BusMonitor
        Fed every frame but error frames.
    on_record : callable, optional
        Called with every accepted record (the CSV writer).
    raw : callable, optional
        Called with every message received (the raw log).
    duration : float, optional
        Seconds of capture; None: until ``stop()``.
    stop : callable
        Polled between frames and at least every ``POLL_S``.
    on_refresh : callable, optional
        Called with the elapsed time every ``REFRESH_S`` (live table, flushes).
    clock : callable
        Monotonic clock, s.

    Returns
    -------
    CaptureResult
    """
    start = clock()
    deadline = None if duration is None else start + duration
    next_refresh = start + REFRESH_S
    frames = 0
    dropped = Dropped()

    def handle(msg: can.Message) -> None:
        nonlocal frames
        frames += 1
        if raw is not None:
            raw(msg)
        if msg.is_error_frame:
            return
        result = monitor.feed(msg.timestamp, msg.arbitration_id, msg.data, msg.is_extended_id)
        if on_record is not None and type(result) is Record:
            on_record(result)

    interrupted = False
    while True:
        now = clock()
        if stop():
            interrupted = True
            break
        if deadline is not None and now >= deadline:
            break
        if on_refresh is not None and now >= next_refresh:
            on_refresh(now - start)
            next_refresh = now + REFRESH_S
        wait = POLL_S if deadline is None else max(0.0, min(POLL_S, deadline - now))
        msg = receive(bus, wait, dropped, error_frames=True)
        if msg is not None:
            handle(msg)
    # Whatever the bus already holds was received before the stop: keep it.
    drain_end = clock() + DRAIN_LIMIT_S
    while clock() < drain_end:
        unreadable = dropped.unreadable
        msg = receive(bus, 0.0, dropped, error_frames=True)
        if msg is None:
            if dropped.unreadable == unreadable:
                break
            continue  # a frame was dropped: the bus may hold more
        handle(msg)
    end = clock()
    if on_refresh is not None:
        on_refresh(end - start)
    return CaptureResult(end - start, frames, dropped.error_frames, dropped.unreadable, interrupted)


class RowFile:
    """The CSV of a dump, written whole rows at a time and renamed into place at the end, so
    that neither a reader nor a full disk nor the file-size limit ever sees half a row.

    ``add`` keeps a row in memory; ``flush`` (each refresh, and on close) formats the rows kept
    and writes them in one piece. If that write fails, the file is cut back to the end of the
    last whole row (every row written before stays readable), ``failed`` is set and the
    ``OSError`` raised; nothing more is written. A context manager: the temporary file is
    created on entry (header first), flushed, closed and renamed to ``path`` on exit, also
    when the block raises (what it holds is whole rows).

    Attributes
    ----------
    written : int
        Rows on disk, header excluded.
    failed : bool
        A write has failed.
    """

    def __init__(self, path: Path, layout: CsvLayout) -> None:
        self.path = path
        self.layout_cells = layout.cells
        self.columns = layout.columns
        self.written = 0
        self.failed = False
        self._rows: list[list[str]] = []
        self._fd = -1
        self._size = 0
        self._atomic = contextlib.ExitStack()

    def __enter__(self) -> RowFile:
        with contextlib.ExitStack() as stack:
            tmp = stack.enter_context(atomic_path(self.path, keep_on_error=True))
            self._fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            stack.callback(os.close, self._fd)
            self._write([list(self.columns)])
            self.written = 0  # the header is not a row of data
            self._atomic = stack.pop_all()
        return self

    def __exit__(self, *exc: object) -> None:
        with self._atomic:  # closes, then renames
            if not self.failed:
                self.flush()

    def add(self, row: list[str]) -> None:
        """Keep one row for the next flush."""
        self._rows.append(row)

    def flush(self) -> None:
        """Write the rows kept; see the class for what a failure leaves."""
        if self.failed or not self._rows:
            return
        rows, self._rows = self._rows, []
        self.written += self._write(rows)

    def _write(self, rows: list[list[str]]) -> int:
        """Write rows in one piece; return how many; on a failure, cut the file back to the
        last whole row on disk, count those, and raise."""
        buf = io.StringIO(newline="")
        writer = csv.writer(buf)
        ends = []  # where each row ends in the text, characters
        for row in rows:
            writer.writerow(row)
            ends.append(buf.tell())
        text = buf.getvalue()
        data = memoryview(text.encode("utf-8"))
        done = 0
        try:
            while done < len(data):
                done += os.write(self._fd, data[done:])
        except OSError:
            self.failed = True
            ascii_only = len(data) == len(text)

            def on_disk(i: int) -> bool:
                end = ends[i] if ascii_only else len(text[: ends[i]].encode("utf-8"))
                return end <= done

            whole = bisect.bisect_left(range(len(rows)), True, key=lambda i: not on_disk(i))
            if whole:
                end = ends[whole - 1]
                self._size += end if ascii_only else len(text[:end].encode("utf-8"))
            self.written += whole
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, self._size)
            raise
        self._size += done
        return len(rows)


def log_format_or_fail(path: Path) -> None:
    """Refuse, before the bus is opened, a raw-log format python-can cannot write here (an
    unknown suffix, or .mf4 without asammdf)."""
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes.pop()
    suffix = suffixes[-1] if suffixes else ""
    known = can.io.logger.MESSAGE_WRITERS
    if suffix not in known:
        fail(
            f"--log {path}: unknown log format {suffix or '(no suffix)'!r};"
            f" choose one of {', '.join(sorted(known))} (optionally .gz)"
        )
    if suffix == ".mf4" and importlib.util.find_spec("asammdf") is None:
        fail(f"--log {path}: MF4 needs asammdf: pip install 'pmsm-drive[mf4]'")


UNITS: dict[str, str] = {"rpm": "r/min", "rad/s^2": "rad/s²", "kg m^2": "kg·m²"}
"""DBC unit strings as the live table writes them."""


def _unit(message: str, signal: str) -> str:
    for sig in LAYOUTS[message].signals:
        if sig.name == signal:
            return UNITS.get(sig.unit, sig.unit)
    return ""


class LiveView:
    """The live table: per message and node, latest values with their units, rates, losses
    and rejections; readable in 80 columns (the values wrap within their cell, nothing is
    cut). Several axes: one section per node, its messages in DBC order, then its ECU
    receiver's counts."""

    def __init__(self, monitor: BusMonitor, title: str) -> None:
        self.monitor = monitor
        self.title = title
        self._previous: dict[tuple[str, int], tuple[int, float]] = {}

    def render(self, elapsed: float) -> Table:
        """A rich table of the monitor's state after ``elapsed`` seconds of capture."""
        m = self.monitor
        rejected = ", ".join(f"{k} {v}" for k, v in m.rejected.items() if v) or "none"
        table = Table(
            title=f"{self.title}  {elapsed:.1f} s  {m.received} frames",
            caption=f"rejected: {rejected}; counter gaps {m.gaps} ({m.lost} frames lost);"
            f" filtered out {m.ignored}; foreign (other devices): extended ids"
            f" {m.foreign['extended_id']}, unknown ids {m.foreign['unknown_id']}",
            box=box.SIMPLE_HEAD,
            padding=(0, 1),
            expand=True,
        )
        table.add_column("message", no_wrap=True)
        for name in ("node", "frames", "Hz", "lost/rej"):
            table.add_column(name, justify="right", no_wrap=True)
        table.add_column("latest values", ratio=1, overflow="fold")
        order = {name: i for i, name in enumerate(MESSAGE_NAMES)}
        by_node = sorted(m.stats.items(), key=lambda item: (item[0][1], order[item[0][0]]))
        node_before = None
        for key, s in by_node:
            if node_before is not None and s.node != node_before:
                self._ecu_row(table, node_before)
                table.add_section()
            node_before = s.node
            frames_before, t_before = self._previous.get(key, (0, 0.0))
            dt = elapsed - t_before
            rate = (s.frames - frames_before) / dt if dt > 0 else 0.0
            self._previous[key] = (s.frames, elapsed)
            # name=value+unit with no space: a value is never wrapped away from its name.
            latest = " ".join(
                f"{k}={format_value(s.message, k, v)}{_unit(s.message, k).replace(' ', '·')}"
                for k, v in s.latest.items()
                if k != "counter"  # its gaps are the lost column
            )
            table.add_row(
                s.message,
                str(s.node),
                str(s.frames),
                f"{rate:.0f}",
                f"{s.lost}/{sum(s.rejected.values())}",
                latest,
            )
        if node_before is not None:
            self._ecu_row(table, node_before)
        for arbitration_id, n in sorted(m.unknown_ids.items()):
            label = "extended ids" if arbitration_id < 0 else f"0x{arbitration_id:03X}"
            table.add_row(f"foreign {label}", "", str(n), "", "", "")
        return table

    def _ecu_row(self, table: Table, node: int) -> None:
        """The node's ECU receiver counts (its ``Diagnostics``), if any came."""
        tally = self.monitor.ecu.get(node)
        if tally is not None:
            table.add_row("ECU receiver", str(node), "", "", "", ecu_counts_line(tally.counts))


@contextlib.contextmanager
def stop_on_signals() -> Iterator[Callable[[], bool]]:
    """Turn SIGINT and SIGTERM into a flag that the loop polls (main thread only)."""
    requested = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield requested.is_set
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        requested.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield requested.is_set
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _print_summary(summary: MonitorSummary, result: CaptureResult) -> None:
    typer.echo(
        f"{result.frames} frames in {result.duration_s:.2f} s: {summary.accepted} decoded,"
        f" {sum(summary.rejected.values())} rejected, {summary.ignored} filtered out,"
        f" {sum(summary.foreign.values())} foreign, {result.error_frames} error frames,"
        f" {result.unreadable} unreadable"
    )
    for name, m in summary.messages.items():
        if not (m.frames or any(m.rejected.values())):
            continue
        nodes = ",".join(str(n) for n in m.nodes)
        typer.echo(
            f"{name:>18}: {m.frames:8d} frames {m.rate_hz:9.1f} Hz  gaps {m.gaps}"
            f" (lost {m.lost})  rejected {sum(m.rejected.values())}  node {nodes}"
        )
    typer.echo("rejected: " + ", ".join(f"{k} {v}" for k, v in summary.rejected.items()))
    typer.echo("foreign: " + ", ".join(f"{k} {v}" for k, v in summary.foreign.items()))
    for node, counts in sorted(summary.ecu_counters.items()):
        typer.echo(f"ECU node {node} receiver during the capture: {ecu_counts_line(counts)}")


def ecu_counts_line(counts: dict[str, int]) -> str:
    """An ECU receiver's counts (``Diagnostics``, over the capture) as one line."""
    return ", ".join(f"{k.removeprefix('rejected_')} {v}" for k, v in counts.items())


def _record(
    bus: can.BusABC,
    monitor: BusMonitor,
    title: str,
    channel: str,
    rows: RowFile | None,
    log_path: Path | None,
    duration: float | None,
    live: bool,
) -> CaptureResult:
    """Capture into the files until stopped; the bus is shut down and every file closed and
    renamed into place on every way out (an ``OSError`` of a write propagates after that)."""
    with contextlib.ExitStack() as stack:
        stack.callback(bus.shutdown)
        on_record: Callable[[Record], None] | None = None
        raw: Callable[[can.Message], None] | None = None
        try:
            if rows is not None:
                stack.enter_context(rows)
                cells = rows.layout_cells
                add = rows.add

                def on_record(record: Record) -> None:
                    add(cells(record))

            if log_path is not None:
                tmp_log = stack.enter_context(atomic_path(log_path, keep_on_error=True))
                # Every frame named with the bus's real channel (python-can's .log writer
                # says vcan0 for a frame without one, as udp_multicast's are), all received.
                logger = FramesLog(can.Logger(str(tmp_log)), channel, ())
                stack.callback(logger.stop)
                raw = logger.on_message_received
        except ValueError as exc:
            fail(f"cannot write {log_path}: {exc}")
        except OSError as exc:
            where = rows.path if rows is not None and rows.failed else log_path
            fail(f"cannot write {where}: {exc.strerror or exc}")
        enlarge_receive_buffer(bus)
        view = LiveView(monitor, title)
        shown = (
            stack.enter_context(Live(console=stderr, auto_refresh=False, transient=False))
            if live and stderr.is_terminal
            else None
        )

        def refresh(elapsed: float) -> None:
            if rows is not None:
                rows.flush()
            if shown is not None:
                shown.update(view.render(elapsed), refresh=True)

        stderr.print(
            f"listening on {title}"
            + (f" for {duration:g} s" if duration is not None else " (Ctrl-C to stop)"),
            highlight=False,
            soft_wrap=True,
        )
        with stop_on_signals() as stop:
            try:
                return capture(
                    bus,
                    monitor,
                    on_record=on_record,
                    raw=raw,
                    duration=duration,
                    stop=stop,
                    on_refresh=refresh,
                )
            except can.CanError as exc:
                fail(f"bus error on {title}: {' '.join(str(exc).split())}")


def dump(
    interface: Annotated[
        str | None,
        typer.Option("-i", "--interface", help="python-can interface (default: config file)."),
    ] = None,
    channel: Annotated[
        str | None, typer.Option("-c", "--channel", help="python-can channel.")
    ] = None,
    bitrate: Annotated[int | None, typer.Option("-b", "--bitrate", help="Bit/s.")] = None,
    fd: Annotated[bool, typer.Option("--fd", help="CAN FD.")] = False,
    data_bitrate: Annotated[
        int | None, typer.Option("--data-bitrate", help="CAN FD data phase bit/s.")
    ] = None,
    bus_kwargs: BusKwargs = None,
    out: Annotated[
        str | None,
        typer.Option("--out", "-o", help="Decoded signals to FILE.csv, one row per frame."),
    ] = None,
    log: Annotated[
        str | None,
        typer.Option(
            "--log",
            help="Raw frames (all of them) to FILE.log|.asc|.blf|.trc|.csv|.db|.mf4 (with"
            " asammdf), optionally .gz (python-can).",
        ),
    ] = None,
    duration: Annotated[
        float | None, typer.Option("--duration", help="Capture time, s (default: Ctrl-C).")
    ] = None,
    message: MessageFilterOpt = None,
    node: NodeFilterOpt = None,
    no_live: Annotated[
        bool, typer.Option("--no-live", help="No live table (also off when not a terminal).")
    ] = False,
    json_out: JsonOut = False,
) -> None:
    """Listen to a bus and decode every frame: live table, CSV of signals, raw log.

    The files are written beside their names and renamed into place when the dump stops
    (Ctrl-C, SIGTERM, --duration, an error): a reader never sees half a file, and the CSV
    holds whole rows only, also when the disk fills up or the file-size limit is reached.
    """
    bus_options = BusOptions(interface, channel, bitrate, fd, data_bitrate, bus_kwargs)
    out_path, log_path, monitor, given = _plan_dump(out, log, duration, message, node, bus_options)
    config = resolve_config(given)
    bus = open_bus(given)
    title = f"{config['interface']} {config.get('channel')}"
    rows = RowFile(out_path, CsvLayout(monitor.messages)) if out_path is not None else None
    try:
        result = _record(
            bus, monitor, title, str(config.get("channel")), rows, log_path, duration, not no_live
        )
    except OSError as exc:  # the disk is full, the file-size limit is reached
        where = out_path if rows is not None and rows.failed else log_path
        kept = f"; {rows.written} rows kept in {out_path}" if rows is not None else ""
        fail(f"cannot write {where}: {exc.strerror or exc}; stopped{kept}")
    _report_dump(monitor.summary(), result, title, out_path, log_path, json_out)
    if result.interrupted:
        raise typer.Exit(exitcodes.INTERRUPTED)


def _plan_dump(
    out: str | None,
    log: str | None,
    duration: float | None,
    message: list[str] | None,
    node: list[int] | None,
    bus: BusOptions,
) -> tuple[Path | None, Path | None, BusMonitor, BusConfig]:
    """Check every option before the bus is opened: the CSV and log paths (the log's
    directory created), the monitor of the filters and the bus (its ``--bus-kwargs``); or
    exit 2."""
    if duration is not None:
        in_range_or_fail("--duration", duration, WALL_DURATION)
    nodes = nodes_or_fail(node)
    bitrates_or_fail(bus.bitrate, bus.data_bitrate)
    out_path = path_option("--out", out)
    log_path = path_option("--log", log)
    if out_path is not None and out_path.suffix.lower() != ".csv":
        fail(f"--out {out_path}: drive dump writes CSV; give a .csv file")
    if log_path is not None:
        log_format_or_fail(log_path)
    if out_path is not None and log_path is not None and out_path.resolve() == log_path.resolve():
        fail(f"--out and --log are one file ({out_path}): give each its own")
    monitor = BusMonitor(messages=message or None, node=nodes)
    config = bus.config_or_fail()
    if out_path is not None and not out_path.parent.is_dir():
        fail(f"cannot write {out_path}: directory {out_path.parent} does not exist")
    if log_path is not None:
        try:
            log_path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            fail(f"cannot write {log_path}: {exc.strerror or exc}")
    return out_path, log_path, monitor, config


def _report_dump(
    summary: MonitorSummary,
    result: CaptureResult,
    title: str,
    out_path: Path | None,
    log_path: Path | None,
    json_out: bool,
) -> None:
    """The files written (stderr), then the capture's summary as JSON or as lines."""
    written = [str(p) for p in (out_path, log_path) if p is not None]
    if written:
        stderr.print(f"wrote {' and '.join(written)}", highlight=False, soft_wrap=True)
    if json_out:
        report: dict[str, Any] = {
            "bus": title,
            "duration_s": result.duration_s,
            "interrupted": result.interrupted,
            "dropped": {"unreadable": result.unreadable, "error_frames": result.error_frames},
            **summary.to_dict(),
            "csv": str(out_path) if out_path is not None else None,
            "log": str(log_path) if log_path is not None else None,
        }
        print_json(report)
    else:
        _print_summary(summary, result)
