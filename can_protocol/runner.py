"""Thin runners: move frames between python-can buses and sans-I/O nodes.

A node is any object with ``on_frame(arbitration_id, data, now) -> frames`` and
``tick(now) -> frames`` (frames are ``(arbitration_id, data)`` pairs). The host, the simulated
ECU and the dynamometer are such nodes; nothing in them knows about buses, threads or clocks.
These runners are the only code that does.

- ``Lockstep``: one thread shuttles frames between several nodes, each on its own python-can
  bus on one shared channel (a virtual bus in-process). Every node sees every other node's
  frames in the order they were sent, and nothing depends on the wall clock but the watchdogs,
  so two runs put exactly the same frames on the bus. A round that moves no frame at all is
  quiescence: every node waits for a frame that will not come (it was lost). The scheduler
  then calls ``deadline(now)`` of the pacing node (the ECU): the period's deadline has passed,
  deterministically, without waiting for any wall-clock timeout.
- ``run_realtime``: nodes on one bus against the wall clock: frames as they arrive, ``tick``
  every ``tick_period_s``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import can

Frame = tuple[int, bytes]
"""(arbitration_id, data) of a classic CAN frame."""


class Node(Protocol):
    """A sans-I/O protocol endpoint."""

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """Take one received frame; return the frames to send."""
        ...

    def tick(self, now: float) -> list[Frame]:
        """Time passes; return the frames to send."""
        ...


class PacedNode(Node, Protocol):
    """A node that paces a lockstep run and can be told that its deadline has passed."""

    def deadline(self, now: float) -> list[Frame]:
        """No frame will come before the deadline: act as if it passed; frames to send."""
        ...


def to_message(frame: Frame, timestamp: float) -> can.Message:
    """A python-can message for a frame (classic CAN, standard ID)."""
    return can.Message(
        arbitration_id=frame[0],
        data=frame[1],
        is_extended_id=False,
        timestamp=timestamp,
        check=False,
    )


CAN_ERR_BUSOFF = 0x40
"""Error-class bit of a SocketCAN error frame's identifier: the controller went bus-off."""


class BusOff(can.CanOperationError):
    """The CAN controller reported bus-off (an error frame with ``CAN_ERR_BUSOFF``)."""


class LockstepStalled(RuntimeError):
    """No node had anything to do for the wall-clock timeout."""


@dataclass
class Lockstep:
    """Single-threaded scheduler of several nodes on one bus channel.

    Parameters
    ----------
    buses : sequence of can.BusABC
        One bus per entry of ``nodes``, all on the same channel, so that each receives the
        others' frames.
    nodes : sequence of Node, or of sequences of Node
        The nodes, in the order they are served in each round. An entry that is a sequence
        shares one bus: each of its nodes gets every frame the bus receives, and they do not
        hear each other, as controllers on one bus do not hear their own frames. Fewer buses
        mean fewer copies: python-can's virtual bus deep-copies every frame for every other
        bus on the channel.
    timestamp : callable
        Simulation time stamped on each frame sent, s (the ECU's t_k): logs are then
        identical from run to run. Buses must preserve timestamps (virtual:
        ``preserve_timestamps=True``).
    monitor : callable or None
        Called with every message sent, in order (a raw-frame logger, say).
    clock : callable
        Wall clock of the stall timeout, and handed to the nodes unless ``node_clock`` is
        given.
    node_clock : callable or None
        Time handed to the nodes (``on_frame``, ``tick``, ``deadline``): a simulation time
        (the ECU's t_k) keeps their timeouts deterministic.
    pacer : PacedNode or None
        One of ``nodes``: called with ``deadline`` after every round that moved no frame.
    """

    buses: Sequence[can.BusABC]
    nodes: Sequence[Node | Sequence[Node]]
    timestamp: Callable[[], float]
    monitor: Callable[[can.Message], None] | None = None
    clock: Callable[[], float] = time.monotonic
    node_clock: Callable[[], float] | None = None
    pacer: PacedNode | None = None
    sent: int = field(default=0, init=False)
    deadlines: int = field(default=0, init=False)
    _pending: dict[int, int] = field(default_factory=dict, init=False, repr=False)

    def _send(self, bus: can.BusABC, frames: list[Frame]) -> None:
        if not frames:
            return
        ts = self.timestamp()
        pending = self._pending
        for frame in frames:
            msg = to_message(frame, ts)
            bus.send(msg)
            self.sent += 1
            # Every other bus of the channel now holds one more frame: counting them spares
            # the empty polls (a timed-out queue read costs as much as a frame).
            for key in pending:
                if key != id(bus):
                    pending[key] += 1
            if self.monitor is not None:
                self.monitor(msg)

    def _groups(self) -> list[tuple[can.BusABC, tuple[Node, ...]]]:
        groups: list[tuple[can.BusABC, tuple[Node, ...]]] = []
        for bus, entry in zip(self.buses, self.nodes, strict=True):
            group: tuple[Node, ...] = tuple(entry) if isinstance(entry, Sequence) else (entry,)
            groups.append((bus, group))
        self._pending.update({id(bus): self._pending.get(id(bus), 0) for bus in self.buses})
        return groups

    def start(self, frames_per_node: Sequence[list[Frame]]) -> None:
        """Send each bus's first frames (what its nodes' ``start`` returned)."""
        self._groups()
        for bus, frames in zip(self.buses, frames_per_node, strict=True):
            self._send(bus, frames)

    def run(self, done: Callable[[], bool], stall_timeout_s: float = 5.0) -> int:
        """Serve the nodes round by round until ``done()``; returns the rounds served.

        Raises
        ------
        LockstepStalled
            If no frame moved for ``stall_timeout_s`` of wall clock.
        """
        rounds = 0
        last_progress = self.clock()
        groups = self._groups()
        pending = self._pending
        # Poll every bus until empty in the first round: a run interrupted between a send and
        # its count (Ctrl-C lands anywhere) must not leave a frame unread in the next run.
        for key in pending:
            pending[key] = 1 << 30
        node_clock = self.node_clock or self.clock
        pacer_bus = None
        if self.pacer is not None:
            pacer_bus = next(b for b, g in groups if self.pacer in g)
        while not done():
            moved = False
            for bus, group in groups:
                now = node_clock()
                key = id(bus)
                while pending[key]:
                    pending[key] -= 1
                    msg = bus.recv(timeout=0.0)
                    if msg is None:  # someone else read it: nothing more is queued
                        pending[key] = 0
                        break
                    moved = True
                    data = bytes(msg.data)
                    for node in group:
                        self._send(bus, node.on_frame(msg.arbitration_id, data, now))
                for node in group:
                    out = node.tick(now)
                    if out:
                        moved = True
                        self._send(bus, out)
            rounds += 1
            if not moved and self.pacer is not None and pacer_bus is not None:
                self.deadlines += 1
                out = self.pacer.deadline(node_clock())
                if out:
                    moved = True
                    self._send(pacer_bus, out)
            now = self.clock()
            if moved:
                last_progress = now
            elif now - last_progress > stall_timeout_s:
                raise LockstepStalled(f"no frame moved for {stall_timeout_s:g} s")
        return rounds


def run_realtime(
    bus: can.BusABC,
    nodes: Sequence[Node],
    tick_period_s: float,
    stop: Callable[[], bool],
    clock: Callable[[], float] = time.monotonic,
    first_frames: list[Frame] | None = None,
    monitor: Callable[[can.Message], None] | None = None,
    tick_after_frame: bool = False,
) -> None:
    """Serve nodes on one bus against the wall clock until ``stop()``.

    Every received frame goes to every node (each filters its own); ``tick`` is called at every
    multiple of ``tick_period_s`` from the start (missed boundaries are caught up one call each,
    and after 100 the schedule resynchronises instead of drifting). Nodes sharing the bus do not
    hear each other's frames, as on a real bus where a controller does not receive its own.
    Error frames are not handed to the nodes; one reporting bus-off raises ``BusOff``.
    python-can errors propagate to the caller, which decides how to stop.

    Parameters
    ----------
    monitor : callable or None
        Called with every message received and sent (a raw-frame logger, say).
    tick_after_frame : bool
        Also tick right after each received frame: a lockstep ECU advances on the answer it
        was waiting for, not at the next tick boundary.
    """
    start = clock()

    def send(frames: list[Frame], now: float) -> None:
        for frame in frames:
            msg = to_message(frame, now)
            bus.send(msg)
            if monitor is not None:
                monitor(msg)

    if first_frames:
        send(first_frames, start)
    next_tick = start + tick_period_s
    while not stop():
        now = clock()
        wait = next_tick - now
        msg = bus.recv(timeout=wait if wait > 0.0 else 0.0)
        now = clock()
        if msg is not None and msg.is_error_frame:
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                raise BusOff("the CAN controller reported bus-off")
            msg = None
        if msg is not None:
            if monitor is not None:
                monitor(msg)
            data = bytes(msg.data)
            for node in nodes:
                send(node.on_frame(msg.arbitration_id, data, now), now)
            if tick_after_frame:
                for node in nodes:
                    send(node.tick(now), now)
        if now >= next_tick:
            for node in nodes:
                send(node.tick(now), now)
            next_tick += tick_period_s
            if now - next_tick > 100 * tick_period_s:
                next_tick = now + tick_period_s
