"""What `drive run` shows and keeps while it runs: the raw frames as the host's side of the bus
sees them, and a progress line on a terminal.

Both are python-can listeners that the runners call with every frame on the bus (sent and
received), so they need no hook inside the lockstep or the real-time loop: the loop's cost
without them is unchanged, and with them it is one call per frame, the work done once in
``PROGRESS_EVERY`` frames.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from functools import cache

import can
from rich.console import Console
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn

from can_protocol.dbc import NODE_BITS, load_database
from cli.common import progress_bar, stderr
from drive.control import rad_s_to_rpm
from drive.host import HostNode

OWN_SENDERS = ("Host", "Bench")
"""DBC senders of the frames a `drive run` process transmits: the host, and the bench's
dynamometer, which the host process serves (embedded, or on a bus with ``--dyno``)."""

PROGRESS_EVERY = 512
"""Frames between two looks at the clock by the progress display (about 170 periods)."""

REFRESH_S = 0.2
"""Shortest time between two redraws of the progress display, s."""


@cache
def own_message_types() -> frozenset[int]:
    """Message types (identifier bits above the node id) the host process sends."""
    return frozenset(
        m.frame_id >> NODE_BITS
        for m in load_database().messages
        if any(s in OWN_SENDERS for s in m.senders)
    )


class FramesLog(can.Listener):
    """A raw-frame writer fed from the host's side of the bus: every frame named with the
    run's real channel, the frames of this process's nodes (for ``nodes``) marked
    transmitted, the ECU's and other devices' received, as ``candump -L`` marks them.

    The message is marked in place: the runners hand the listener a message that is already
    on the bus (or just read from it) and use it no further.
    """

    def __init__(self, writer: can.Listener, channel: str, nodes: Sequence[int]) -> None:
        self.writer = writer
        self.channel = channel
        types = own_message_types()
        self._own = frozenset((t << NODE_BITS) | n for t in types for n in nodes)

    def on_message_received(self, msg: can.Message) -> None:
        """Mark and write one frame."""
        msg.channel = self.channel
        msg.is_rx = msg.is_extended_id or msg.arbitration_id not in self._own
        self.writer.on_message_received(msg)

    def stop(self) -> None:
        """Flush and close the writer."""
        self.writer.stop()


class Tee(can.Listener):
    """Several listeners as one (a runner takes one)."""

    def __init__(self, *listeners: can.Listener) -> None:
        self.listeners = listeners

    def on_message_received(self, msg: can.Message) -> None:
        """Hand the frame to each listener in turn."""
        for listener in self.listeners:
            listener.on_message_received(msg)


def progress_wanted(quiet: bool, console: Console) -> bool:
    """A progress display goes to a terminal, unless ``--quiet``."""
    return not quiet and console.is_terminal


class RunProgress(can.Listener):
    """A progress line per axis on stderr: periods run of the scenario's, the estimated
    speed, the drive's state as its Status says.

    A context manager: the display is shown on entry and removed on exit (transient), so
    the summary that follows stands alone.
    """

    def __init__(
        self,
        hosts: Sequence[HostNode],
        periods: int,
        console: Console | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.hosts = hosts
        self.clock = clock
        columns = (
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} periods"),
            TextColumn("{task.fields[speed]:>8} r/min"),
            TextColumn("{task.fields[state]}"),
            TimeElapsedColumn(),
        )
        self.progress = progress_bar(*columns, console=console)
        self._tasks = [
            self.progress.add_task(
                f"node {h.config.node_id}", total=periods, speed="", state="starting"
            )
            for h in hosts
        ]
        self._frames = 0
        self._next = 0.0

    def __enter__(self) -> RunProgress:
        self.progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.stop()

    def on_message_received(self, msg: can.Message) -> None:
        """Count the frame; redraw once in ``PROGRESS_EVERY`` frames, at most every
        ``REFRESH_S``."""
        self._frames += 1
        if self._frames % PROGRESS_EVERY:
            return
        now = self.clock()
        if now < self._next:
            return
        self._next = now + REFRESH_S
        self.refresh()

    def refresh(self) -> None:
        """Redraw with every axis's latest periods, speed and state."""
        for task, host in zip(self._tasks, self.hosts, strict=True):
            state = host.ecu_state.name if host.ecu_state is not None else "no Status yet"
            speed = rad_s_to_rpm(host.controller.estimator.w_m)
            self.progress.update(
                task,
                completed=host.report.running_periods,
                speed=f"{speed:.1f}",
                state=state,
            )
        self.progress.refresh()


@contextmanager
def watched(
    log: can.Listener | None, hosts: Sequence[HostNode], periods: int, quiet: bool
) -> Iterator[can.Listener | None]:
    """The listener a run's runner gets: the frames log (or None), with the progress display
    of ``hosts`` beside it on a terminal unless ``quiet``."""
    if not progress_wanted(quiet, stderr):
        yield log
        return
    with RunProgress(hosts, periods) as progress:
        yield progress if log is None else Tee(log, progress)
