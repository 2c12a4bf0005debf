"""Thin runners: move frames between python-can buses and sans-I/O nodes.

A node has ``on_frame(arbitration_id, data, now) -> frames`` and ``tick(now) -> frames``.
``Lockstep``: one thread, every node on its own bus of one shared channel, bit-exact repeatable;
a round that moves no frame calls the pacing node's ``deadline(now)`` (docs/faults.md, "Time
in lockstep"). ``run_realtime``: nodes on one bus against the wall clock.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from typing import Protocol

import can
from can.interfaces.virtual import VirtualBus

from can_protocol.codec import Frame
from can_protocol.dbc import EXTENDED_FLAG
from can_protocol.errors import DriveError
from drive.runtime.bus import Dropped, Echoes, acceptance, receive
from drive.runtime.latency import LoopTiming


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


class Segment:
    """Nodes behind one bus connection that hear each other, as controllers on one bus do.

    ``run_realtime`` hands a received frame to each of its nodes but never one node's frames to
    another (they share the connection, and a controller does not hear its own frames). Nodes
    that stand for separate devices, such as a simulated ECU and the other devices of its bus,
    go into one ``Segment``: every frame one of them sends is handed to the others at once, and
    what they answer goes round the same way; all of it goes on the bus.

    Parameters
    ----------
    nodes : sequence of Node
        The devices.
    """

    def __init__(self, nodes: Sequence[Node]) -> None:
        self.nodes = tuple(nodes)

    def _spread(self, source: int, frames: list[Frame], now: float) -> list[Frame]:
        out = list(frames)
        queue = [(source, frame) for frame in frames]
        while queue:
            sender, (fid, data) = queue.pop(0)
            for i, node in enumerate(self.nodes):
                if i != sender:
                    answers = node.on_frame(fid, data, now)
                    out.extend(answers)
                    queue.extend((i, a) for a in answers)
        return out

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """A frame from the bus, to every device; what they send, to the bus and each other."""
        out: list[Frame] = []
        for i, node in enumerate(self.nodes):
            out.extend(self._spread(i, node.on_frame(arbitration_id, data, now), now))
        return out

    def tick(self, now: float) -> list[Frame]:
        """Time passes for every device; what they send, to the bus and each other."""
        out: list[Frame] = []
        for i, node in enumerate(self.nodes):
            out.extend(self._spread(i, node.tick(now), now))
        return out


_new = object.__new__


class FrameMessage(can.Message):
    """A ``can.Message`` with a deep copy fifteen times cheaper, and as deep.

    python-can's virtual bus deep-copies every frame for every other bus on the channel, and
    ``can.Message.__deepcopy__`` copies the payload through ``copy.deepcopy``'s generic reduce
    protocol: about 4 us of a frame's 5 us trip. The payload is a bytearray of ints, so
    ``bytearray(data)`` is already a complete copy; the other attributes are immutable. The
    copy sets the attributes itself: ``can.Message.__init__``'s keyword arguments cost more
    than the assignments.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, object] | None) -> FrameMessage:
        m: FrameMessage = _new(FrameMessage)
        m.timestamp = self.timestamp
        m.arbitration_id = self.arbitration_id
        m.is_extended_id = self.is_extended_id
        m.is_remote_frame = self.is_remote_frame
        m.is_error_frame = self.is_error_frame
        m.channel = self.channel
        m.dlc = self.dlc
        m.data = bytearray(self.data)
        m.is_fd = self.is_fd
        m.is_rx = self.is_rx
        m.bitrate_switch = self.bitrate_switch
        m.error_state_indicator = self.error_state_indicator
        return m


class SharedFrameMessage(FrameMessage):
    """A frame the lockstep sends: one message object for every bus that receives it.

    python-can's virtual bus deep-copies a message for each other bus on the channel, so that
    a sender may change or reuse its message after ``send``. The lockstep does neither: it
    builds a message per frame, and its readers take the identifier and a ``bytes`` copy of
    the payload and change nothing, so the copy can be the message itself (the generic
    ``copy.deepcopy`` around even ``FrameMessage``'s cheap copy costs a third of a frame's trip
    through the bus). What the virtual bus sets on its copy, it sets on this one: the same
    values for every receiver (the sender's timestamp, preserved; the channel; ``is_rx``).
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, object] | None) -> SharedFrameMessage:
        return self


def frame_id_of(msg: can.Message) -> int:
    """The ``arbitration_id`` a node receives: ``EXTENDED_FLAG`` marks an extended identifier."""
    fid: int = msg.arbitration_id
    return fid | EXTENDED_FLAG if msg.is_extended_id else fid


def to_message(
    frame: Frame, timestamp: float, kind: type[FrameMessage] = FrameMessage
) -> can.Message:
    """A python-can message for a frame (classic CAN; extended when ``EXTENDED_FLAG`` is set).

    What ``can.Message(arbitration_id=..., data=..., is_extended_id=..., timestamp=...)``
    makes, with the attributes set directly (see ``FrameMessage``): it is built for every
    frame sent. ``kind``: ``SharedFrameMessage`` for the lockstep's sends.
    """
    fid, data = frame
    m: FrameMessage = _new(kind)
    m.timestamp = timestamp
    if fid >= EXTENDED_FLAG:
        m.arbitration_id = fid & ~EXTENDED_FLAG
        m.is_extended_id = True
    else:
        m.arbitration_id = fid
        m.is_extended_id = False
    m.is_remote_frame = False
    m.is_error_frame = False
    m.channel = None
    m.data = bytearray(data)
    m.dlc = len(m.data)
    m.is_fd = False
    m.is_rx = True
    m.bitrate_switch = False
    m.error_state_indicator = False
    return m


def bus_reader(
    bus: can.BusABC, dropped: Dropped | None = None
) -> Callable[[int], list[can.Message]]:
    """The read of ``bus`` in the lockstep: up to ``n`` frames, fewer if fewer are queued.

    A virtual bus with an unbounded queue (python-can's default) is read as ``BusABC.recv``
    would, through ``_recv_internal``'s queue and the bus's acceptance filters
    (``acceptance``), but all of it under one hold of the queue's lock: ``recv`` adds a clock
    read and a log call per frame, ``queue.Queue.get`` its lock, condition and clock read per
    frame (a third of a frame's trip in the lockstep); and ``recv(0)`` returns None at the
    first frame its filters drop, leaving those behind it queued. ``n`` counts the frames
    queued, filtered or not. Frames come in the queue's order either way. Any other bus
    is read frame by frame through ``receive``, which counts what it drops in ``dropped``.
    """
    if isinstance(bus, VirtualBus) and not bus.queue.maxsize:
        check_if_open = bus._check_if_open
        mutex = bus.queue.mutex
        held = bus.queue.queue  # the deque behind Queue.get; unbounded: no put waits on it
        popleft = held.popleft
        passes = acceptance(bus)

        def take(n: int) -> list[can.Message]:
            check_if_open()
            with mutex:
                if len(held) <= n:
                    msgs = list(held)
                    held.clear()
                else:
                    msgs = [popleft() for _ in range(n)]
            return msgs if passes is None else list(filter(passes, msgs))

        return take
    counts = Dropped() if dropped is None else dropped

    def read(n: int) -> list[can.Message]:
        msgs: list[can.Message] = []
        while len(msgs) < n:
            msg = receive(bus, 0.0, counts)
            if msg is None:  # nothing more is queued (someone else may have read it)
                break
            msgs.append(msg)
        return msgs

    return read


_Group = tuple[Callable[[list[Frame]], None], tuple[Node, ...]]
"""A node group of ``Lockstep``: the sender of its bus, and its nodes."""


class LockstepStalled(DriveError, RuntimeError):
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
    pacers : sequence of PacedNode
        Several axes on one bus, each paced by its own node (instead of ``pacer``): after a
        round in which no frame of an axis moved (sent or received), that axis's pacer is
        called with ``deadline``, whatever the other axes did, so that each axis runs as it
        would alone on the bus.
    axis_of : callable or None
        With ``pacers``: the indexes in ``pacers`` of the axes a frame identifier belongs to
        (one, several for a frame to a group of axes, none for another device's).
    """

    buses: Sequence[can.BusABC]
    nodes: Sequence[Node | Sequence[Node]]
    timestamp: Callable[[], float]
    monitor: Callable[[can.Message], None] | None = None
    clock: Callable[[], float] = time.monotonic
    node_clock: Callable[[], float] | None = None
    pacer: PacedNode | None = None
    pacers: Sequence[PacedNode] = ()
    axis_of: Callable[[int], tuple[int, ...]] | None = None
    sent: int = field(default=0, init=False)
    deadlines: int = field(default=0, init=False)
    dropped: Dropped = field(default_factory=Dropped, init=False)
    # Frames each bus holds unread, by position in ``buses``: counting them spares the empty
    # polls (a timed-out queue read costs as much as a frame).
    _pending: list[int] = field(default_factory=list, init=False, repr=False)
    # Per axis of ``pacers``: whether a frame of it moved in the present round.
    _moved: list[bool] = field(default_factory=list, init=False, repr=False)

    def _note(self, fid: int) -> None:
        assert self.axis_of is not None
        for axis in self.axis_of(fid):
            self._moved[axis] = True

    def _sender(self, index: int) -> Callable[[list[Frame]], None]:
        """The function that puts a node group's frames on its bus, counting them for the
        other buses of the channel."""
        bus = self.buses[index]
        send = bus.send
        # One message for every receiver where the virtual bus would only copy it with the
        # sender's own fields (see SharedFrameMessage).
        shared = isinstance(bus, VirtualBus) and bus.preserve_timestamps
        kind = SharedFrameMessage if shared else FrameMessage
        others = [i for i in range(len(self.buses)) if i != index]
        pending = self._pending
        timestamp = self.timestamp
        monitor = self.monitor
        note = self._note if self.pacers else None

        def sender(frames: list[Frame]) -> None:
            ts = timestamp()
            for frame in frames:
                if note is not None:
                    note(frame[0])
                msg = to_message(frame, ts, kind)
                send(msg)
                if monitor is not None:
                    monitor(msg)
            n = len(frames)
            for i in others:
                pending[i] += n
            self.sent += n

        return sender

    def _groups(self) -> list[_Group]:
        if len(self.nodes) != len(self.buses):
            raise ValueError(f"{len(self.buses)} buses for {len(self.nodes)} node groups")
        if len(self._pending) != len(self.buses):
            self._pending[:] = [0] * len(self.buses)
        if self.pacers and (self.pacer is not None or self.axis_of is None):
            raise ValueError("pacers need axis_of, and replace pacer")
        self._moved[:] = [False] * len(self.pacers)
        groups = []
        for i, entry in enumerate(self.nodes):
            group: tuple[Node, ...] = tuple(entry) if isinstance(entry, Sequence) else (entry,)
            groups.append((self._sender(i), group))
        return groups

    def start(self, frames_per_node: Sequence[list[Frame]]) -> None:
        """Send each bus's first frames (what its nodes' ``start`` returned)."""
        for (send, _), frames in zip(self._groups(), frames_per_node, strict=True):
            if frames:
                send(frames)

    def run(self, done: Callable[[], bool], stall_timeout_s: float = 5.0) -> int:
        """Serve the nodes round by round until ``done()``; returns the rounds served.

        Raises
        ------
        LockstepStalled
            If no frame moved for ``stall_timeout_s`` of wall clock.
        """
        groups = self._groups()
        serve_round = self._round(groups)
        after_round = self._deadlines(groups)
        # Poll every bus until empty in the first round: a run interrupted between a send and
        # its count (Ctrl-C lands anywhere) must not leave a frame unread in the next run.
        self._pending[:] = [1 << 30] * len(self._pending)
        clock = self.clock
        rounds = 0
        last_progress = clock()
        while not done():
            moved = after_round(serve_round())
            rounds += 1
            if moved:
                last_progress = clock()
            elif clock() - last_progress > stall_timeout_s:
                raise LockstepStalled(f"no frame moved for {stall_timeout_s:g} s")
        return rounds

    def _round(self, groups: list[_Group]) -> Callable[[], bool]:
        """The function that serves one round: each group in turn hands its nodes the frames
        its bus holds, then ticks them; it returns whether a frame moved."""
        served = [
            (
                i,
                bus_reader(self.buses[i], self.dropped),
                send,
                tuple(node.on_frame for node in group),
                tuple(node.tick for node in group),
            )
            for i, (send, group) in enumerate(groups)
        ]
        pending = self._pending
        node_clock = self.node_clock or self.clock
        note = self._note if self.pacers else None

        def serve_round() -> bool:
            moved = False
            for i, recv, send, on_frames, ticks in served:
                now = node_clock()
                # Frames are only queued here by the other groups' sends, so reading this
                # group's count at once hands them out in the same order as one by one.
                n = pending[i]
                if n:
                    pending[i] = 0
                    for msg in recv(n):
                        moved = True
                        fid = msg.arbitration_id
                        if msg.is_extended_id:
                            fid |= EXTENDED_FLAG
                        if note is not None:
                            note(fid)
                        data = bytes(msg.data)
                        for on_frame in on_frames:
                            out = on_frame(fid, data, now)
                            if out:
                                send(out)
                for tick in ticks:
                    out = tick(now)
                    if out:
                        moved = True
                        send(out)
            return moved

        return serve_round

    def _deadlines(self, groups: list[_Group]) -> Callable[[bool], bool]:
        """The function called after each round with whether it moved a frame: it tells the
        pacers whose deadline passed (see ``pacer``, ``pacers``) and returns whether a frame
        moved, theirs included."""
        node_clock = self.node_clock or self.clock
        axes = [(p.deadline, self._sender_of(p, groups)) for p in self.pacers]
        axis_moved = self._moved
        pacer = self.pacer
        paced = None  # the pacer's deadline, and the sender of its bus
        if pacer is not None and any(pacer in group for _, group in groups):
            paced = (pacer.deadline, self._sender_of(pacer, groups))

        def after_round(moved: bool) -> bool:
            for a, (deadline, send) in enumerate(axes):
                if not axis_moved[a]:
                    self.deadlines += 1
                    out = deadline(node_clock())
                    if out:
                        moved = True
                        send(out)
                axis_moved[a] = False
            if not moved and paced is not None:
                self.deadlines += 1
                out = paced[0](node_clock())
                if out:
                    moved = True
                    paced[1](out)
            return moved

        return after_round

    @staticmethod
    def _sender_of(node: Node, groups: list[_Group]) -> Callable[[list[Frame]], None]:
        """The sender of the bus that ``node`` is on."""
        for send, group in groups:
            if node in group:
                return send
        raise ValueError("every pacer must be one of the nodes")

    def wind_down(self, done: Callable[[], bool], grace_s: float) -> bool:
        """Go on serving the nodes until ``done()`` (a node walking its peer to a safe state
        after an interrupt or an error), for at most ``grace_s`` of wall clock: the way out
        never hangs, and a second Ctrl-C ends it at once.

        Returns
        -------
        bool
            Whether ``done()`` became true in time.
        """
        deadline = self.clock() + grace_s
        try:
            self.run(lambda: done() or self.clock() > deadline, stall_timeout_s=grace_s)
        except (LockstepStalled, KeyboardInterrupt):
            return False
        return done()


BACKLOG_MAX_S = 0.1
"""Longest a real-time loop reads past its backlog at start (``discard_backlog``), s: a bus
that fills faster than the loop reads does not hold it back for longer."""


def run_realtime(
    bus: can.BusABC,
    nodes: Sequence[Node],
    tick_period_s: float,
    stop: Callable[[], bool],
    clock: Callable[[], float] = time.monotonic,
    first_frames: list[Frame] | None = None,
    monitor: Callable[[can.Message], None] | None = None,
    tick_after_frame: bool = False,
    spin_s: float = 0.0,
    await_s: float = 0.0,
    rx_period_s: float | None = None,
    rx_timestamps: bool = False,
    start: float | None = None,
    dropped: Dropped | None = None,
    timing: LoopTiming | None = None,
    discard_backlog: bool = False,
) -> None:
    """Serve nodes on one bus against the wall clock until ``stop()``.

    Every received frame goes to every node (each filters its own); ``tick`` is called at every
    multiple of ``tick_period_s`` from ``start`` (missed boundaries are caught up one call
    each; after 100 the schedule skips ahead by whole periods, keeping its phase). Nodes
    sharing the bus do not hear each other's frames, as on a real bus where a controller does
    not receive its own.
    Frames are read with ``receive``: one the interface cannot unpack, an error frame, and on
    a bus that echoes (udp_multicast) this loop's own frames coming back are counted in
    ``dropped`` and never handed to the nodes; only this bus's own bus-off
    (``BusOff``) and python-can's errors propagate, to the caller, which decides how to stop.

    Parameters
    ----------
    monitor : callable or None
        Called with every message received and sent (a raw-frame logger, say).
    tick_after_frame : bool
        Also tick right after each received frame: a lockstep ECU advances on the answer it
        was waiting for, not at the next tick boundary.
    spin_s : float
        Busy-wait tail, s: within ``spin_s`` of the next tick, and of the next frame expected
        (``rx_period_s``), the bus is polled without blocking instead of waited on. A blocked
        process wakes up late (tens of microseconds on bare metal, hundreds in a virtual
        machine whose idle vCPU halts); a polling one sees a frame as soon as the kernel has
        it. ``spin_s >= tick_period_s`` polls all the time: one core busy, the lowest latency.
    await_s : float
        Also poll for this long after sending: the answer to what was sent is due (an ECU
        waiting for the command that answers its Feedback).
    rx_period_s : float or None
        Frames are expected every ``rx_period_s`` (a host receiving Feedback): poll from
        ``spin_s`` before the next one is due until a frame comes, or ``spin_s`` after it was
        due (then wait blocked: a silent peer does not keep the loop polling).
    start : float or None
        Origin of the tick schedule on ``clock`` (default: now). An ECU started at ``t_0``
        passes ``t_0``, so that the ticks fall on its period boundaries, not beside them.
    rx_timestamps : bool
        Hand ``on_frame`` the frame's reception timestamp (SocketCAN and udp_multicast stamp
        frames in the kernel, on the ``time.time`` clock; it is mapped onto ``clock``), not the
        moment the loop woke up to read it: an ECU then judges a command by when it arrived,
        as a CAN controller's timestamp would, not by when its process was scheduled.
    dropped : Dropped or None
        Where the frames read and dropped are counted (a new count, unseen, if None).
    timing : LoopTiming or None
        Where the loop times its answers: for each frame of ``timing.timed_ids`` that a node
        answered, its reception (the bus's timestamp mapped onto ``clock``; the moment it was
        read on a bus that stamps none) and the moment the last answer was sent.
    discard_backlog : bool
        Read what the bus holds when the loop starts, for ``BACKLOG_MAX_S`` at most, and hand
        the nodes only the newest frame of each identifier (the others counted in
        ``timing.backlog``): frames queued while the caller set up (60-260 ms of Feedback for
        `drive run`, measured) would each be answered a period late or more, and keep the
        loop behind into the first enabled periods. What is said once (an ECU's Identity at
        its start, a lockstep ECU's last Feedback, which it waits on) still arrives.

    Polling only in these windows keeps a SCHED_FIFO loop under the kernel's real-time
    throttling (``sched_rt_runtime_us``, 95 % by default), which stops a loop that never
    sleeps for 50 ms of every second.
    """
    counts = Dropped() if dropped is None else dropped
    # Untimed: a timing of no frame, which the loop feeds as it would any.
    timing = timing or LoopTiming(tick_period_s, frozenset())
    newest = _read_backlog(bus, counts, clock, timing) if discard_backlog else []
    now = clock()
    if start is None:
        start = now
    poll_until = now
    epoch_offset = time.time() - now
    echoes = Echoes.for_bus(bus)

    def send(frames: list[Frame], now: float) -> bool:
        """Put ``frames`` on the bus; whether there were any."""
        nonlocal poll_until
        for frame in frames:
            msg = to_message(frame, now)
            bus.send(msg)
            if echoes is not None:
                echoes.sent(msg)
            if monitor is not None:
                monitor(msg)
        if frames and await_s:
            poll_until = max(poll_until, now + await_s)
        return bool(frames)

    def hand_out(msg: can.Message, now: float) -> None:
        """A received frame to every node (and their ticks, ``tick_after_frame``)."""
        if monitor is not None:
            monitor(msg)
        data = bytes(msg.data)
        received = min(now, msg.timestamp - epoch_offset) if msg.timestamp else now
        at = received if rx_timestamps else now
        fid = frame_id_of(msg)
        answered = False
        for node in nodes:
            answered |= send(node.on_frame(fid, data, at), now)
        if answered:
            timing.answered(fid, received, clock())
        if tick_after_frame:
            for node in nodes:
                send(node.tick(now), now)

    if first_frames:
        send(first_frames, now)
    for queued in newest:
        hand_out(queued, clock())
    next_tick = start + tick_period_s
    next_rx = math.inf
    while not stop():
        now = clock()
        if now > next_rx + spin_s:  # the frame due is late: wait for it blocked, not polling
            next_rx = math.inf
        wait = 0.0 if now < poll_until else min(next_tick, next_rx) - now - spin_s
        msg = receive(bus, wait if wait > 0.0 else 0.0, counts, echoes=echoes)
        now = clock()
        if msg is not None:
            if rx_period_s is not None:
                next_rx = now + rx_period_s
            hand_out(msg, now)
        if now >= next_tick:
            for node in nodes:
                send(node.tick(now), now)
            next_tick = _next_tick(next_tick, now, tick_period_s)


def _read_backlog(
    bus: can.BusABC, dropped: Dropped, clock: Callable[[], float], timing: LoopTiming
) -> list[can.Message]:
    """Read what ``bus`` holds now until it holds nothing, or ``BACKLOG_MAX_S`` passes (a
    flood ends it too): the newest frame of each identifier, in the order they came, the older
    ones counted in ``timing.backlog`` (what ``receive`` drops is counted in ``dropped``)."""
    until = clock() + BACKLOG_MAX_S
    read: list[can.Message | None] = []
    last: dict[int, int] = {}
    while clock() < until:
        before = dropped.to_dict()
        msg = receive(bus, 0.0, dropped)
        if msg is not None:
            fid = frame_id_of(msg)
            if fid in last:
                read[last[fid]] = None
            last[fid] = len(read)
            read.append(msg)
        elif dropped.to_dict() == before:
            break  # nothing more was queued
    newest = [m for m in read if m is not None]
    timing.backlog += len(read) - len(newest)
    return newest


def _next_tick(tick: float, now: float, period: float) -> float:
    """The tick boundary after ``tick``, at ``now``: the next one, or, more than 100 periods
    behind, the first after ``now`` on the same phase."""
    tick += period
    if now - tick > 100 * period:
        tick += math.ceil((now - tick) / period) * period
    return tick


def wind_down_realtime(
    bus: can.BusABC,
    nodes: Sequence[Node],
    done: Callable[[], bool],
    grace_s: float,
    tick_period_s: float = 1e-3,
    monitor: Callable[[can.Message], None] | None = None,
    dropped: Dropped | None = None,
) -> bool:
    """``run_realtime`` until ``done()`` (a node walking its peer to a safe state after an
    interrupt or an error), for at most ``grace_s`` of wall clock, so that the way out never
    hangs; ``Lockstep.wind_down`` on a real bus.

    Returns
    -------
    bool
        Whether ``done()`` became true in time.
    """
    deadline = time.monotonic() + grace_s
    run_realtime(
        bus,
        nodes,
        tick_period_s,
        lambda: done() or time.monotonic() > deadline,
        monitor=monitor,
        dropped=dropped,
    )
    return done()


@contextmanager
def interrupts_between_rounds() -> Iterator[Callable[[], bool]]:
    """Hold Ctrl-C and SIGTERM for the scheduler's next round instead of raising where they land.

    A ``KeyboardInterrupt`` raised inside a bus operation (python-can's virtual bus puts frames
    in a ``queue.Queue``, whose lock it then leaves held) deadlocks the very next send, which is
    the ``DISABLE_VOLTAGE`` of the way out (measured: the 7th of 7 Ctrl-C sent to `drive commission`
    hung it there). Inside
    the block both signals only set a flag; the caller polls it (the yielded function) in its
    ``done`` test, stops the run at a round boundary, and winds down. Outside the main thread,
    where handlers cannot be set, the flag stays false and signals act as before.
    """
    hit = [False]
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return

    def hold(signum: int, frame: object) -> None:
        hit[0] = True

    previous = {sig: signal.signal(sig, hold) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield partial(hit.__getitem__, 0)  # no Python frame: the scheduler reads it every round
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
