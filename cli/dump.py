"""`drive dump`: an extra listener on a live bus that decodes every frame with the DBC.

The decoding and the accounting are ``can_protocol.monitor.BusMonitor`` (sans-I/O); this
module is the thin runner around it: one bus, one receive loop that drains the bus
continuously (python-can's virtual bus queues frames in memory, udp_multicast and SocketCAN in
the kernel's socket buffer, which is enlarged here so that a slow terminal refresh cannot
overflow it), a CSV writer for the decoded signals, a python-can writer for the raw frames,
and a live table on stderr refreshed from the loop itself (no extra thread).

Filters (``--message``, ``--node``) choose what is decoded, shown and written to the CSV; the
raw log (``--log``) holds every frame received, rejected and filtered ones included.
Ctrl-C (or SIGTERM) stops the loop between two frames; the frames already received are drained
and every file is flushed and closed, so a dump stopped by hand is complete.
"""

from __future__ import annotations

import contextlib
import csv
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Annotated, Any, TextIO

import can
import typer
from rich.live import Live
from rich.table import Table

from can_protocol.bus import BusOpenError, open_bus, resolve_config
from can_protocol.monitor import BusMonitor, CsvLayout, MonitorSummary, Record, format_value
from cli.busopts import BusKwargs, bus_kwargs_or_fail
from cli.common import fail, print_json, stderr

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
    interrupted : bool
        Stopped by Ctrl-C / SIGTERM rather than by the duration.
    """

    duration_s: float
    frames: int
    error_frames: int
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
    errors = 0

    def handle(msg: can.Message) -> None:
        nonlocal frames, errors
        frames += 1
        if raw is not None:
            raw(msg)
        if msg.is_error_frame:
            errors += 1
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
        msg = bus.recv(timeout=wait)
        if msg is not None:
            handle(msg)
    # Whatever the bus already holds was received before the stop: keep it.
    drain_end = clock() + DRAIN_LIMIT_S
    while clock() < drain_end:
        msg = bus.recv(timeout=0.0)
        if msg is None:
            break
        handle(msg)
    end = clock()
    if on_refresh is not None:
        on_refresh(end - start)
    return CaptureResult(end - start, frames, errors, interrupted)


class LiveView:
    """The live table: per message and node, latest values, rates, gaps and rejections."""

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
            expand=False,
        )
        table.add_column("message")
        for name in ("node", "frames", "rate Hz", "gaps", "lost", "rejected"):
            table.add_column(name, justify="right", no_wrap=True)
        table.add_column("latest")
        for key, s in m.stats.items():
            frames_before, t_before = self._previous.get(key, (0, 0.0))
            dt = elapsed - t_before
            rate = (s.frames - frames_before) / dt if dt > 0 else 0.0
            self._previous[key] = (s.frames, elapsed)
            latest = " ".join(f"{k}={format_value(s.message, k, v)}" for k, v in s.latest.items())
            table.add_row(
                s.message,
                str(s.node),
                str(s.frames),
                f"{rate:.0f}",
                str(s.gaps),
                str(s.lost),
                str(sum(s.rejected.values())),
                latest,
            )
        for node, tally in sorted(m.ecu.items()):
            table.add_row(
                "ECU receiver", str(node), "", "", "", "", "", ecu_counts_line(tally.counts)
            )
        for arbitration_id, n in sorted(m.unknown_ids.items()):
            label = "extended ids" if arbitration_id < 0 else f"0x{arbitration_id:03X}"
            table.add_row(f"foreign {label}", "", str(n), "", "", "", "", "")
        return table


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
        f" {sum(summary.foreign.values())} foreign, {result.error_frames} error frames"
    )
    for name, m in summary.messages.items():
        if not (m.frames or any(m.rejected.values())):
            continue
        typer.echo(
            f"{name:>18}: {m.frames:8d} frames {m.rate_hz:9.1f} Hz  gaps {m.gaps}"
            f" (lost {m.lost})  rejected {sum(m.rejected.values())}"
        )
    typer.echo("rejected: " + ", ".join(f"{k} {v}" for k, v in summary.rejected.items()))
    typer.echo("foreign: " + ", ".join(f"{k} {v}" for k, v in summary.foreign.items()))
    for node, counts in sorted(summary.ecu_counters.items()):
        typer.echo(f"ECU node {node} receiver during the capture: {ecu_counts_line(counts)}")


def ecu_counts_line(counts: dict[str, int]) -> str:
    """An ECU receiver's counts (``Diagnostics``, over the capture) as one line."""
    return ", ".join(f"{k.removeprefix('rejected_')} {v}" for k, v in counts.items())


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
        Path | None,
        typer.Option("--out", "-o", help="Decoded signals to FILE.csv, one row per frame."),
    ] = None,
    log: Annotated[
        Path | None,
        typer.Option(
            "--log", help="Raw frames (all of them) to FILE.log|.asc|.blf|... (python-can)."
        ),
    ] = None,
    duration: Annotated[
        float | None, typer.Option("--duration", help="Capture time, s (default: Ctrl-C).")
    ] = None,
    message: Annotated[
        list[str] | None,
        typer.Option("--message", "-m", help="Decode only this message (repeatable)."),
    ] = None,
    node: Annotated[int | None, typer.Option("--node", help="Only this node id (1..15).")] = None,
    no_live: Annotated[
        bool, typer.Option("--no-live", help="No live table (also off when not a terminal).")
    ] = False,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON summary object on stdout.")
    ] = False,
) -> None:
    """Listen to a bus and decode every frame: live table, CSV of signals, raw log."""
    if duration is not None and not duration > 0:
        fail(f"--duration must be positive, got {duration}")
    try:
        monitor = BusMonitor(messages=message or None, node=node)
    except ValueError as exc:
        fail(str(exc))
    layout = CsvLayout(monitor.messages)
    options = bus_kwargs_or_fail(bus_kwargs)
    try:
        config = resolve_config(interface, channel, bitrate, fd or None, data_bitrate, **options)
        bus = open_bus(interface, channel, bitrate, fd or None, data_bitrate, **options)
    except BusOpenError as exc:
        fail(str(exc))
    title = f"{config['interface']} {config.get('channel')}"
    with contextlib.ExitStack() as stack:
        stack.callback(bus.shutdown)
        csv_file: TextIO | None = None
        on_record: Callable[[Record], None] | None = None
        raw: Callable[[can.Message], None] | None = None
        try:
            if out is not None:
                csv_file = stack.enter_context(out.open("w", newline="", encoding="utf-8"))
                writer = csv.writer(csv_file)
                writer.writerow(layout.columns)
                cells = layout.cells
                writerow = writer.writerow

                def on_record(record: Record) -> None:
                    writerow(cells(record))

            if log is not None:
                log.parent.mkdir(parents=True, exist_ok=True)
                logger = can.Logger(str(log))
                stack.callback(logger.stop)
                raw = logger.on_message_received
        except ValueError as exc:
            fail(f"cannot write {log}: {exc}")
        except OSError as exc:
            fail(f"cannot write {exc.filename or out or log}: {exc.strerror or exc}")
        enlarge_receive_buffer(bus)
        live_on = not no_live and stderr.is_terminal
        view = LiveView(monitor, title)
        live = (
            stack.enter_context(Live(console=stderr, auto_refresh=False, transient=False))
            if live_on
            else None
        )

        def refresh(elapsed: float) -> None:
            if csv_file is not None:
                csv_file.flush()
            if live is not None:
                live.update(view.render(elapsed), refresh=True)

        stderr.print(
            f"listening on {title}"
            + (f" for {duration:g} s" if duration is not None else " (Ctrl-C to stop)"),
            highlight=False,
            soft_wrap=True,
        )
        with stop_on_signals() as stop:
            try:
                result = capture(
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
    summary = monitor.summary()
    written = [str(p) for p in (out, log) if p is not None]
    if written:
        stderr.print(f"wrote {' and '.join(written)}", highlight=False, soft_wrap=True)
    if json_out:
        report: dict[str, Any] = {
            "bus": title,
            "duration_s": result.duration_s,
            "interrupted": result.interrupted,
            "error_frames": result.error_frames,
            **summary.to_dict(),
            "csv": str(out) if out is not None else None,
            "log": str(log) if log is not None else None,
        }
        print_json(report)
    else:
        _print_summary(summary, result)
