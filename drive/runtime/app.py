"""A drive run: the host stack and a bus, against simulated devices or a real board.

``build_host`` builds the host of an axis (`drive run`, the dashboard, the experiments);
``run_drive`` runs hosts ``Embedded`` (simulated devices in lockstep on a virtual bus, time the
ECUs' ``t_k``) or ``OnBus`` (in real time). Every command's nodes run and stop through
``serve`` (real time) or ``serve_in_lockstep``: on Ctrl-C or SIGTERM, as its ``SafeStop`` says,
the power stage off first (for at most ``grace_s``), then the bus; then the interrupt
propagates.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from contextlib import suppress
from dataclasses import dataclass, field
from functools import partial
from operator import attrgetter
from typing import Any, Protocol

import can

from can_protocol import LAYOUT_OF, Frame, Placement, frame_id
from can_protocol.secoc import SecOC
from drive.control import (
    ControllerConfig,
    EncoderParams,
    InverterParams,
    MotorParams,
    SetpointSource,
    setup_of,
)
from drive.host import AxesSupervisor, HostConfig, HostNode, OnFault
from drive.runtime.bus import (
    BUS_ERRORS,
    BusConfig,
    Dropped,
    open_bus,
    resolve_config,
    unique_virtual_channel,
    virtual_buses,
)
from drive.runtime.realtime import HOST_SPIN_SHARE, realtime_process, spin_for
from drive.runtime.runner import (
    Lockstep,
    Node,
    interrupts_between_rounds,
    run_realtime,
    to_message,
    wind_down_realtime,
)

STOP_GRACE_S = 3.0
"""Wall clock an interrupted run gets to walk the ECUs' power stages off: a few hundred
periods, which a loaded machine can take a second or two to compute."""

REALTIME_TICK_S = 1e-3
"""Tick period of the hosts on a real bus, s: their heartbeat and timeouts; the control law
runs on each Feedback as it arrives."""


def build_host(
    motor: MotorParams,
    encoder: EncoderParams,
    inverter: InverterParams,
    config: ControllerConfig,
    T_s: float,
    source: SetpointSource,
    duration_s: float,
    host_config: HostConfig,
    key: bytes | None = None,
) -> HostNode:
    """The host stack of one axis: the controller of ``source``'s mode (the host's estimates of
    motor, encoder and inverter, period ``T_s`` in s) in the node that supervises the ECU,
    its setpoints from ``source``; ``key``: the axis's 128-bit SecOC key, or None. In the drive
    placement (``host_config.placement``) the controller at ``T_s`` gives the board's current
    loop, the mode's controller at the setpoint period its outer loop.

    Raises
    ------
    ValueError
        A motor and rate the controller cannot serve.
    """
    secoc = None if key is None else SecOC(key)
    ctrl = source.controller(motor, encoder, inverter, config, T_s)
    if host_config.placement is Placement.HOST:
        return HostNode(ctrl, source.setpoints(ctrl), duration_s, host_config, secoc=secoc)
    T_o = host_config.period_s
    setup = setup_of(ctrl, Placement.DRIVE, T_o, host_config.setpoint_timeout_s)
    outer = source.controller(motor, encoder, inverter, config, T_o)
    return HostNode(
        outer, source.setpoints(outer), duration_s, host_config, secoc=secoc, current_loop=setup
    )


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
    """

    ecus: Sequence[SimulatedEcu]
    clocks: Sequence[Callable[[], float]]
    others: Sequence[Node] = ()
    channel: str | None = None


@dataclass(frozen=True)
class OnBus:
    """A bus to open, served in real time; ``spin_s``: the busy-wait window before each tick
    and each Feedback due, s (``run_realtime``), or None for one measured at start
    (``default_spin_s``)."""

    config: BusConfig = field(default_factory=BusConfig)
    spin_s: float | None = None


@dataclass(frozen=True)
class DriveRun:
    """What ``run_drive`` leaves: the supervisor of the axes (which policy stopped which), in
    lockstep the frames the scheduler moved and the deadlines it declared (0 on a bus), and
    the frames read off the bus and dropped (``receive``)."""

    supervisor: AxesSupervisor
    bus_frames: int = 0
    deadlines: int = 0
    dropped: Dropped = field(default_factory=Dropped)


def _ignore(line: str) -> None:
    """Say nothing."""


def run_drive(
    hosts: Sequence[HostNode],
    where: Embedded | OnBus,
    *,
    devices: Sequence[Sequence[Device]] = (),
    on_fault: OnFault = OnFault.STOP_ALL,
    log: can.Listener | None = None,
    say: Callable[[str], None] = _ignore,
) -> DriveRun:
    """Run the hosts until every axis is done, with the fault policy ``on_fault`` across them.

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
        interrupt being handled).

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
    supervisor = AxesSupervisor(hosts, on_fault)
    monitor = log.on_message_received if log is not None else None
    if isinstance(where, OnBus):
        dropped = Dropped()
        _serve_bus(supervisor, [d for axis in per_axis for d in axis], where, monitor, say, dropped)
        return DriveRun(supervisor, dropped=dropped)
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
    with virtual_buses(channel, 2 + len(where.others)) as buses:
        sched, done = _scheduler(buses, supervisor, devices, where, monitor)
        sched.start([*starts, *([] for _ in where.others)])
        serve_in_lockstep(sched, done, _hosts_stop(supervisor))
    return sched


def serve_in_lockstep(
    sched: Lockstep,
    done: Callable[[], bool],
    stop: SafeStop,
    send: Callable[[list[Frame]], None] | None = None,
) -> None:
    """``serve`` in lockstep: the scheduler's rounds until ``done()``, Ctrl-C and SIGTERM
    taken between two rounds (``interrupts_between_rounds``) and answered as ``stop`` says,
    its request's frames put on the bus at once by ``send``; then the interrupt propagates.

    Raises
    ------
    KeyboardInterrupt
        After the power stage was reported off, or ``stop.grace_s`` of wall clock passed.
    """
    try:
        with interrupts_between_rounds() as interrupted:
            sched.run(lambda: interrupted() or done())
        if interrupted():
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        frames = stop.request()
        if send is not None:
            send(frames)
        if stop.grace_s > 0.0:
            sched.wind_down(stop.off, stop.grace_s)
        raise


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
        clock = where.clocks[0]
        one = Lockstep(
            buses,
            [where.ecus[0], (hosts[0], *devices[0]), *where.others],
            timestamp=clock,
            monitor=monitor,
            node_clock=clock,
            pacer=where.ecus[0],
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


_DONE = attrgetter("done")
"""A node's ``done``."""


def _nothing() -> list[Frame]:
    """No frame to send."""
    return []


def _at_once() -> bool:
    """Stopped already."""
    return True


@dataclass(frozen=True)
class SafeStop:
    """How nodes on a bus stop safely (``serve``): the power stage off first, then the bus.

    Attributes
    ----------
    request : callable
        Ask for the power stage off (Ctrl-C, SIGTERM; with ``at_end`` the run's end too); the
        frames to send at once, the rest going out as the nodes answer.
    off : callable
        Whether the power stage is reported off: the run goes on until then, for at most
        ``grace_s`` of wall clock (0: not at all).
    grace_s : float
        s.
    last_words : callable
        The bus or a node failed: the frames to send once, best effort, before giving up.
    at_end : bool
        Stop so at the run's end too, not only on an interrupt.
    """

    request: Callable[[], list[Frame]] = _nothing
    off: Callable[[], bool] = _at_once
    grace_s: float = 0.0
    last_words: Callable[[], list[Frame]] = _nothing
    at_end: bool = False


def send_best_effort(bus: can.BusABC, frames: list[Frame]) -> None:
    """Put ``frames`` on ``bus``, giving up at the first that fails (a failing bus)."""
    for frame in frames:
        try:
            bus.send(to_message(frame, time.time()))
        except BUS_ERRORS:
            break


def serve(
    bus: can.BusABC,
    nodes: Sequence[Node],
    tick_period_s: float,
    done: Callable[[], bool],
    stop: SafeStop,
    *,
    say: Callable[[str], None] = _ignore,
    monitor: Callable[[can.Message], None] | None = None,
    dropped: Dropped | None = None,
    **realtime: Any,
) -> None:
    """The nodes on ``bus`` in real time until ``done()`` (``run_realtime``, its further
    options in ``realtime``), stopped as ``stop`` says on Ctrl-C, SIGTERM (raised as
    ``KeyboardInterrupt``) and a failure, which then propagate; the caller shuts the bus.

    Raises
    ------
    KeyboardInterrupt
        After the power stage was reported off, or ``stop.grace_s`` passed.
    can.CanError, OSError
        The bus failed (``stop.last_words`` were sent, best effort).
    """
    try:
        run_realtime(bus, nodes, tick_period_s, done, monitor=monitor, dropped=dropped, **realtime)
        if stop.at_end:
            _stop(bus, nodes, tick_period_s, stop, monitor, dropped)
    except KeyboardInterrupt:
        say(f"stopping: DISABLE_VOLTAGE until the ECU reports it ({stop.grace_s:g} s at most)")
        _stop(bus, nodes, tick_period_s, stop, monitor, dropped)
        raise
    except Exception:
        send_best_effort(bus, stop.last_words())
        raise


def _stop(
    bus: can.BusABC,
    nodes: Sequence[Node],
    tick_period_s: float,
    stop: SafeStop,
    monitor: Callable[[can.Message], None] | None,
    dropped: Dropped | None,
) -> None:
    """``stop.request`` sent, then the nodes served until the power stage is off."""
    send_best_effort(bus, stop.request())
    if stop.grace_s > 0.0:
        wind_down_realtime(bus, nodes, stop.off, stop.grace_s, tick_period_s, monitor, dropped)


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
) -> None:
    """The hosts (and ``devices``) on the bus of ``where`` in real time until every axis is
    done, the frames dropped counted in ``dropped``; the bus shut down after."""
    hosts = supervisor.hosts
    bus = open_bus(where.config)
    config = resolve_config(where.config)
    say(f"bus: {config.get('interface')} {config.get('channel')}")

    stop = _hosts_stop(supervisor)
    try:
        # The host takes the lowest core, an ECU simulated on this machine the highest.
        with realtime_process(cpu=min(os.sched_getaffinity(0)), fifo_priority=None) as applied:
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
            )
    finally:
        # A bus that already failed may fail to close too: the caller reports the first error.
        with suppress(*BUS_ERRORS):
            bus.shutdown()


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


def axis_index(node_ids: Sequence[int]) -> Callable[[int], int | None]:
    """The position in ``node_ids`` of the axis a frame identifier belongs to (any message of
    the protocol for that node), or None for another device's frame."""
    index = {
        frame_id(layout.message_type, node): i
        for i, node in enumerate(node_ids)
        for layout in LAYOUT_OF.values()
    }
    return index.get
