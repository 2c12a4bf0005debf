"""How a run's nodes are built, run and stopped: the host of an axis and the bus they serve on.

``build_host`` builds the host of an axis (`drive run`, the dashboard, the experiments, through
``drive.api``). Every command's nodes run and stop through ``serve`` (real time) or
``serve_in_lockstep``: on Ctrl-C or SIGTERM, as its ``SafeStop`` says, the power stage off first
(for at most ``grace_s``), then the bus; then the interrupt propagates. ``OnBus`` names a bus to
serve on in real time.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from can_protocol import Frame, Placement
from can_protocol.secoc import SecOC
from drive.control import (
    ControllerConfig,
    EncoderParams,
    InverterParams,
    MotorParams,
    SetpointSource,
    over_board,
    setup_of,
)
from drive.host import HostConfig, HostNode
from drive.runtime.bus import BUS_ERRORS, BusConfig, Dropped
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
    outer_config = over_board(config, motor, encoder, T_s)
    outer = source.controller(motor, encoder, inverter, outer_config, T_o)
    return HostNode(
        outer, source.setpoints(outer), duration_s, host_config, secoc=secoc, current_loop=setup
    )


@dataclass(frozen=True)
class OnBus:
    """A bus to open, served in real time; ``spin_s``: the busy-wait window before each tick
    and each Feedback due, s (``run_realtime``), or None for one measured at start
    (``default_spin_s``)."""

    config: BusConfig = field(default_factory=BusConfig)
    spin_s: float | None = None


def _ignore(line: str) -> None:
    """Say nothing."""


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
