"""A run to its end: hosts whose setpoints come from a scenario, served until every axis is done.

``run_drive`` serves them ``Embedded`` (simulated devices in lockstep on a virtual bus, time the
ECUs' ``t_k``, as fast as the machine goes) or ``OnBus`` (in real time), in the caller's thread;
interrupted (Ctrl-C; SIGTERM too in lockstep): every power stage off first, then the bus
(``drive.runtime.serve``, ``serve_in_lockstep``). `drive run` and the experiments run so; a
``Drive``'s loops (``drive.api.loops``) serve one commanded host until closed.
"""

from __future__ import annotations

import logging
import os
from collections import defaultdict
from collections.abc import Callable, Sequence
from contextlib import suppress
from dataclasses import dataclass, field
from functools import partial
from operator import attrgetter
from typing import Protocol

import can

from can_protocol import LAYOUT_OF, GroupSetpoint, frame_id, group_slot
from can_protocol.filters import ecu_ids, host_ids
from drive.host import AxesSupervisor, HostNode, OnFault, group_hosts
from drive.runtime import (
    BUS_ERRORS,
    HOST_FIFO_PRIORITY,
    HOST_SPIN_SHARE,
    STOP_GRACE_S,
    Dropped,
    Frame,
    Lockstep,
    LoopTiming,
    Node,
    OnBus,
    SafeStop,
    open_bus,
    realtime_process,
    resolve_config,
    serve,
    serve_in_lockstep,
    spin_for,
    unique_virtual_channel,
    virtual_buses,
)

_LOG = logging.getLogger(__name__)

REALTIME_TICK_S = 1e-3
"""Tick period of the hosts on a real bus, s: their heartbeat and timeouts; the control law
runs on each Feedback as it arrives."""


class Device(Node, Protocol):
    """A device beside a host (the bench's dynamometer): a node with first frames of its own."""

    def start(self) -> list[Frame]:
        """The frames it sends before anything else."""
        ...


class SimulatedEcu(Node, Protocol):
    """A simulated ECU as a lockstep run serves it: it sends first and paces its axis."""

    def start(self, now: float) -> list[Frame]:
        """Its first frames (identity, first Status and Feedback) at time ``now``, s."""
        ...

    def deadline(self, now: float) -> list[Frame]:
        """No frame will come before its period's deadline: act as if it passed."""
        ...


@dataclass(frozen=True)
class Embedded:
    """Devices simulated in this process, served in lockstep over a virtual bus.

    Parameters
    ----------
    ecus : sequence of SimulatedEcu
        One per host, in the same order: the ECU of that axis (or the ECU behind fault
        injection), which paces its axis.
    clocks : sequence of callable
        Per axis, that ECU's time (its ``t_k``), s: what the axis's nodes get as ``now``, and
        what the frames are stamped with.
    others : sequence of Node
        Other devices on the bus (background traffic), each on a bus of its own so that the
        hosts and the ECUs hear them; they get the latest axis's time.
    channel : str or None
        Virtual channel; a unique one by default, so that runs never hear each other.
    filtered : bool
        The ECUs' bus and the hosts' open with the acceptance filters of their nodes
        (``can_protocol.filters``, the union over the axes); False: every frame reaches them.
    """

    ecus: Sequence[SimulatedEcu]
    clocks: Sequence[Callable[[], float]]
    others: Sequence[Node] = ()
    channel: str | None = None
    filtered: bool = True


@dataclass(frozen=True)
class DriveRun:
    """What ``run_drive`` leaves: the supervisor of the axes (which policy stopped which), in
    lockstep the frames the scheduler moved and the deadlines it declared (0 on a bus), and
    the frames read off the bus and dropped (``receive``), and on a bus the loop's own timing."""

    supervisor: AxesSupervisor
    bus_frames: int = 0
    deadlines: int = 0
    dropped: Dropped = field(default_factory=Dropped)
    loop_timing: LoopTiming | None = None


def run_drive(
    hosts: Sequence[HostNode],
    where: Embedded | OnBus,
    *,
    devices: Sequence[Sequence[Device]] = (),
    on_fault: OnFault = OnFault.STOP_ALL,
    log: can.Listener | None = None,
    say: Callable[[str], None] = _LOG.info,
) -> DriveRun:
    """Run the hosts until every axis is done, with the fault policy ``on_fault`` across them.

    Drive-placement axes of one group at one setpoint rate send their setpoints in one
    ``GroupSetpoint`` (``drive.host.group_hosts``; docs/protocol.md, "Group setpoint").

    Parameters
    ----------
    hosts : sequence of HostNode
        One per axis, distinct node ids.
    where : Embedded or OnBus
        The simulated devices, or the bus to open.
    devices : sequence of sequences of Device
        Per axis, devices served beside its host (the bench's dynamometer); empty for none.
    log : can.Listener or None
        Receives every frame on the bus (a ``can.Logger`` writing .blf or .log, say).
    say : callable
        Takes the lines a user may want to read (the bus opened, the real-time settings, an
        interrupt being handled); this module's logger by default.

    Raises
    ------
    BusOpenError
        ``OnBus``: the bus cannot be opened.
    can.CanError, OSError
        ``OnBus``: the bus failed during the run (one best-effort DISABLE_VOLTAGE was sent).
    KeyboardInterrupt
        After the power stages were switched off, or ``STOP_GRACE_S`` passed.
    """
    per_axis = list(devices) or [[] for _ in hosts]
    if len(per_axis) != len(hosts):
        raise ValueError(f"{len(per_axis)} device lists for {len(hosts)} hosts")
    # Drive-placement axes of one group at one setpoint rate share a GroupSetpoint.
    group_hosts(hosts)
    supervisor = AxesSupervisor(hosts, on_fault)
    monitor = log.on_message_received if log is not None else None
    if isinstance(where, OnBus):
        dropped = Dropped()
        timing = _serve_bus(
            supervisor, [d for axis in per_axis for d in axis], where, monitor, say, dropped
        )
        return DriveRun(supervisor, dropped=dropped, loop_timing=timing)
    if len(where.ecus) != len(hosts) or len(where.clocks) != len(hosts):
        raise ValueError(
            f"{len(where.ecus)} ECUs and {len(where.clocks)} clocks for {len(hosts)} hosts"
        )
    sched = _lockstep(supervisor, per_axis, where, monitor)
    return DriveRun(supervisor, sched.sent, sched.deadlines, sched.dropped)


def _lockstep(
    supervisor: AxesSupervisor,
    devices: list[Sequence[Device]],
    where: Embedded,
    monitor: Callable[[can.Message], None] | None,
) -> Lockstep:
    """The axes and ``where``'s devices on a virtual bus, in lockstep; the scheduler after."""
    hosts = supervisor.hosts
    channel = where.channel or unique_virtual_channel("run" if len(hosts) == 1 else "axes")
    starts = [
        [f for e in where.ecus for f in e.start(0.0)],
        [f for d in devices for n in d for f in n.start()],
    ]
    # Two buses whatever the number of axes, and one per other device: the ECUs' and one that
    # the hosts share with their dynamometers, which need only the ECUs' frames (python-can's
    # virtual bus copies every frame once per other bus).
    nodes = [h.config.node_id for h in hosts]
    accept = [ecu_ids(nodes), host_ids(nodes)] if where.filtered else []
    with virtual_buses(channel, 2 + len(where.others), accept) as buses:
        sched, done = _scheduler(buses, supervisor, devices, where, monitor)
        sched.start([*starts, *([] for _ in where.others)])
        serve_in_lockstep(sched, done, _hosts_stop(supervisor))
    return sched


def _scheduler(
    buses: list[can.BusABC],
    supervisor: AxesSupervisor,
    devices: list[Sequence[Device]],
    where: Embedded,
    monitor: Callable[[can.Message], None] | None,
) -> tuple[Lockstep, Callable[[], bool]]:
    """The lockstep scheduler of the axes on ``buses``, and when the run is over."""
    hosts = supervisor.hosts
    if len(hosts) == 1:
        one = axis_lockstep(
            buses, where.ecus[0], where.clocks[0], (hosts[0], *devices[0]), where.others, monitor
        )
        # The host's property read through C callables: no Python frame of its own per round.
        return one, partial(_DONE, hosts[0])
    # Each axis is paced by its own ECU and sees its own ECU's time, so that, with the same
    # seeds, an axis puts the same frames on the bus as it would alone.
    pacers = [OnAxisClock(e, c) for e, c in zip(where.ecus, where.clocks, strict=True)]
    served = [
        OnAxisClock(n, c)
        for host, axis, c in zip(hosts, devices, where.clocks, strict=True)
        for n in (host, *axis)
    ]
    clocks = where.clocks

    def latest() -> float:
        return max(c() for c in clocks)

    several = Lockstep(
        buses,
        [pacers, served, *where.others],
        timestamp=latest,
        monitor=monitor,
        node_clock=latest,
        pacers=pacers,
        axis_of=axis_index([h.config.node_id for h in hosts]),
    )
    return several, supervisor.poll


def axis_lockstep(
    buses: Sequence[can.BusABC],
    ecu: SimulatedEcu,
    clock: Callable[[], float],
    nodes: Sequence[Node],
    others: Sequence[Node] = (),
    monitor: Callable[[can.Message], None] | None = None,
) -> Lockstep:
    """One axis in lockstep: its ECU on the first bus, pacing the run, the host and its
    devices (``nodes``) on the second, each of ``others`` on one more; every node gets, and
    every frame is stamped with, the ECU's time ``clock()``, s."""
    return Lockstep(
        buses,
        [ecu, tuple(nodes), *others],
        timestamp=clock,
        monitor=monitor,
        node_clock=clock,
        pacer=ecu,
    )


_DONE = attrgetter("done")
"""A node's ``done``."""


def _hosts_stop(supervisor: AxesSupervisor) -> SafeStop:
    """How the hosts stop: DISABLE_VOLTAGE with each ECU's next Feedback, until every ECU
    reports its power stage off; the bus failing, one best-effort DISABLE_VOLTAGE each (the
    ECU's watchdog switches the power stage off anyway when the commands stop)."""
    hosts = supervisor.hosts

    def abort() -> list[Frame]:
        supervisor.abort()
        return []

    return SafeStop(
        request=abort,
        off=lambda: all(h.done for h in hosts),
        grace_s=STOP_GRACE_S,
        last_words=lambda: [f for host in hosts for f in host.stop_request()],
    )


def _serve_bus(
    supervisor: AxesSupervisor,
    devices: list[Device],
    where: OnBus,
    monitor: Callable[[can.Message], None] | None,
    say: Callable[[str], None],
    dropped: Dropped,
) -> LoopTiming:
    """The hosts (and ``devices``) on the bus of ``where`` in real time until every axis is
    done, the frames dropped counted in ``dropped``, from a fresh bus (what it held at the
    loop's start is read past); the bus shut down after. Returns the loop's timing."""
    hosts = supervisor.hosts
    timing = LoopTiming.for_hosts(h.config for h in hosts)
    # The devices beside the hosts (a dynamometer) take the ECUs' frames, a subset of these.
    bus = open_bus(where.config, accept=host_ids(h.config.node_id for h in hosts))
    config = resolve_config(where.config)
    say(f"bus: {config.get('interface')} {config.get('channel')}")

    stop = _hosts_stop(supervisor)
    try:
        # The host takes the lowest core, an ECU simulated on this machine the highest.
        with realtime_process(
            cpu=min(os.sched_getaffinity(0)), fifo_priority=HOST_FIFO_PRIORITY
        ) as applied:
            spin_s, how = spin_for(
                where.spin_s,
                hosts[0].config.T_s,
                HOST_SPIN_SHARE,
                in_process=isinstance(bus, can.interfaces.virtual.VirtualBus),
            )
            say(f"real time: {', '.join(applied.values())}, spin {spin_s * 1e6:.0f} us ({how})")
            # The devices first: a bench dynamometer's LoadCommand reaches the ECU before
            # the host's answer to the same Feedback, on which a lockstep ECU steps, so
            # that it acts over that very step (docs/protocol.md, Lockstep).
            serve(
                bus,
                [*devices, *hosts],
                REALTIME_TICK_S,
                supervisor.poll,
                stop,
                say=say,
                monitor=monitor,
                dropped=dropped,
                first_frames=[f for d in devices for f in d.start()],
                spin_s=spin_s,
                rx_period_s=hosts[0].config.T_s if spin_s else None,
                timing=timing,
                discard_backlog=True,
            )
    finally:
        # A bus that already failed may fail to close too: the caller reports the first error.
        with suppress(*BUS_ERRORS):
            bus.shutdown()
    return timing


class OnAxisClock:
    """A node of one axis, handed its own ECU's time (t_k) whatever the scheduler's clock.

    Axes on one lockstep bus advance in the same rounds while their frames flow, but one whose
    command was lost waits for its deadline alone: each axis's timeouts then stay what they
    would be on a bus of its own.
    """

    def __init__(self, node: Node, clock: Callable[[], float]) -> None:
        self.node = node
        self.clock = clock
        self._deadline: Callable[[float], list[Frame]] | None = getattr(node, "deadline", None)

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """A frame, at the axis's time."""
        return self.node.on_frame(arbitration_id, data, self.clock())

    def tick(self, now: float) -> list[Frame]:
        """Time passes, the axis's time."""
        return self.node.tick(self.clock())

    def deadline(self, now: float) -> list[Frame]:
        """The axis's pacing ECU: no answer will come this period."""
        assert self._deadline is not None
        return self._deadline(self.clock())


def axis_index(node_ids: Sequence[int]) -> Callable[[int], tuple[int, ...]]:
    """The positions in ``node_ids`` of the axes a frame identifier belongs to: the one of its
    node (any message of the protocol), every axis of its group (``GroupSetpoint``), none for
    another device's frame."""
    group_type = LAYOUT_OF[GroupSetpoint].message_type
    index: dict[int, tuple[int, ...]] = {
        frame_id(layout.message_type, node): (i,)
        for i, node in enumerate(node_ids)
        for layout in LAYOUT_OF.values()
        if layout.message_type != group_type
    }
    for i, node in enumerate(node_ids):
        fid = frame_id(group_type, group_slot(node)[0])
        index[fid] = (*index.get(fid, ()), i)
    # A C call per frame, no Python frame: another device's identifier is kept, with no axis.
    return defaultdict(tuple, index).__getitem__
