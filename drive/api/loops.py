"""The thread side of a ``Drive``: the host as a runner's node, and the two loops that serve it.

``CommandedHost`` applies calls from other threads between two frames; ``PacedLockstep``
serves it with simulated devices on a virtual bus, paced to the wall clock; ``BusLoop`` serves
it on a bus in real time. Both stop as every run stops: the power stage off first, then the
bus (``drive.runtime.SafeStop``). docs/api.md, "Threads".
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import can

from drive.api.batch import Device, SimulatedEcu, axis_lockstep
from drive.host import HostNode
from drive.runtime import (
    STOP_GRACE_S,
    Dropped,
    Frame,
    LoopTiming,
    SafeStop,
    open_virtual_buses,
    serve,
    unique_virtual_channel,
)

T = TypeVar("T")
TWO_PI = 2.0 * math.pi

BUS_STOP_GRACE_S = 0.5
"""Wall clock a drive on a bus gets, when closed, to report its power stage off."""


def idle_host(host: HostNode, speed_limit_rpm: float = math.inf) -> HostNode:
    """Make a fresh host one that commands come to: no trace (it may run for hours), no end
    of its own, the speed limit (r/min), and stopped until enabled."""
    host.recorder = None
    host.duration_s = math.inf
    host.speed_limit_rpm = speed_limit_rpm
    host.request_disable()
    return host


class CommandedHost:
    """A ``HostNode`` as a runner's node, with calls from other threads applied between frames.

    ``on_frame`` is the host's own (no extra call per frame); ``tick`` first runs the queued
    calls, then the hooks (a dashboard's keep-alive), counts the shaft's turns from the
    estimator's angle, then lets the host supervise the ECU.

    Parameters
    ----------
    host : HostNode
        The host, ``idle_host`` already.
    """

    def __init__(self, host: HostNode) -> None:
        self.host = host
        self.on_frame = host.on_frame
        self.hooks: list[Callable[[], None]] = []
        self._calls: queue.SimpleQueue[tuple[Callable[[HostNode], Any], Future[Any]]] = (
            queue.SimpleQueue()
        )
        self._theta = host.controller.estimator.theta_hat
        self.turns = 0
        """Whole turns counted since the start (``position``)."""

    def submit(self, fn: Callable[[HostNode], T]) -> Future[T]:
        """Run ``fn(host)`` in the loop thread at its next tick; its result or error in the
        future (any thread)."""
        future: Future[T] = Future()
        self._calls.put((fn, future))
        return future

    @property
    def position(self) -> float:
        """The shaft's angle from the encoder's zero, its turns counted since the start, rad."""
        return self.turns * TWO_PI + self._theta

    def tick(self, now: float) -> list[Frame]:
        """Apply the queued calls, run the hooks, count the turns, supervise the ECU."""
        host = self.host
        calls = self._calls
        while not calls.empty():
            fn, future = calls.get_nowait()
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn(host))
                except Exception as exc:  # handed to the caller's thread
                    future.set_exception(exc)
        for hook in self.hooks:
            hook()
        theta = host.controller.estimator.theta_hat
        step = theta - self._theta
        if step > math.pi:  # wrapped backwards across 0 (less than half a turn a tick)
            self.turns -= 1
        elif step < -math.pi:
            self.turns += 1
        self._theta = theta
        return host.tick(now)


class DriveLoop(Protocol):
    """What a ``Drive`` runs in its thread."""

    error: BaseException | None

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set, then stop the drive safely."""
        ...


class Paced(SimulatedEcu, Protocol):
    """A simulated ECU that paces a lockstep run and tells its time."""

    t: float


@dataclass
class PaceStats:
    """How a paced loop keeps up with the wall clock.

    Attributes
    ----------
    lag_s : deque of float
        Recent lags of simulated time behind the wall clock, s.
    late_slices : int
        Slices whose end was more than ``PacedLockstep.LATE_S`` behind the wall clock.
    slices : int
        Slices run.
    speed : float or None
        Simulated seconds per wall-clock second over the last ``SPEED_WINDOW_S``: 1 is real
        time, less says the machine cannot simulate the drive in real time.
    slipped_s : float
        Simulated time given up instead of caught up (lags beyond ``MAX_LAG_S``), s.
    """

    lag_s: deque[float] = field(default_factory=lambda: deque(maxlen=4096))
    late_slices: int = 0
    slices: int = 0
    speed: float | None = None
    slipped_s: float = 0.0


class PacedLockstep:
    """A host and simulated devices on a virtual bus in lockstep, paced to the wall clock.

    The scheduler runs in slices: each serves the nodes until the ECU's time has caught up
    with the wall clock, then the thread sleeps until the next slice. The run is a lockstep
    run's (deterministic frames, the ECU never misses a deadline), only held back to real
    time. Up to ``MAX_LAG_S`` behind it catches up (runs as fast as it can), beyond that it
    gives the time up (``PaceStats.slipped_s``) rather than race through seconds of the drive
    in a burst.

    Parameters
    ----------
    ecu : Paced
        The simulated ECU.
    node : CommandedHost
        The host.
    devices : sequence of Device
        Served beside the host (the dynamometer).
    stats : PaceStats
        Filled as it runs.
    on_slice : callable
        Called after each slice (a sample of the plant for a page).
    channel : str or None
        Virtual channel (a unique one by default).
    monitor : callable or None
        Receives every frame.
    slice_s : float
        Length of a slice, s.
    """

    LATE_S = 0.02
    MAX_LAG_S = 0.1
    SPEED_WINDOW_S = 1.0

    def __init__(
        self,
        ecu: Paced,
        node: CommandedHost,
        devices: Sequence[Device] = (),
        stats: PaceStats | None = None,
        on_slice: Callable[[], None] = lambda: None,
        channel: str | None = None,
        monitor: Callable[[can.Message], None] | None = None,
        slice_s: float = 0.002,
    ) -> None:
        self.ecu = ecu
        self.node = node
        self.devices = tuple(devices)
        self.stats = stats if stats is not None else PaceStats()
        self.on_slice = on_slice
        self.channel = channel or unique_virtual_channel("embedded")
        self.monitor = monitor
        self.slice_s = slice_s
        self.error: BaseException | None = None

    def run(self, stop: threading.Event, clock: Callable[[], float] = time.monotonic) -> None:
        """Serve until ``stop`` is set, then stop the drive in order."""
        buses = open_virtual_buses(self.channel, 2)
        ecu, stats, host = self.ecu, self.stats, self.node.host
        try:
            sched = axis_lockstep(
                buses, ecu, lambda: ecu.t, (self.node, *self.devices), monitor=self.monitor
            )
            sched.start([ecu.start(0.0), [f for d in self.devices for f in d.start()]])
            t_0 = clock()
            target = 0.0
            mark = (t_0, ecu.t)  # the start of the window that measures the speed

            def caught_up() -> bool:
                return ecu.t >= target

            while not stop.is_set():
                target += self.slice_s
                sched.run(caught_up)
                self.on_slice()
                now = clock()
                lag = now - t_0 - ecu.t
                stats.slices += 1
                stats.lag_s.append(max(0.0, lag))
                if now - mark[0] >= self.SPEED_WINDOW_S:
                    stats.speed = (ecu.t - mark[1]) / (now - mark[0])
                    mark = (now, ecu.t)
                if lag > self.LATE_S:
                    stats.late_slices += 1
                    if lag > self.MAX_LAG_S:  # too far behind: give the time up, no burst
                        t_0 += lag
                        target = ecu.t
                        stats.slipped_s += lag
                elif lag < 0.0:
                    time.sleep(-lag)
            # The stop of every lockstep run (``serve_in_lockstep``): the power stage off
            # first, for at most STOP_GRACE_S, then the bus.
            host.request_disable()
            sched.wind_down(lambda: host.done, STOP_GRACE_S)
            self.on_slice()
        except BaseException as exc:  # the Drive's close reports it
            self.error = exc
            raise
        finally:
            for b in buses:
                b.shutdown()


class BusLoop:
    """The host of a drive on a bus (a board, or ``drive sim`` in another process), in real
    time; closed, DISABLE_VOLTAGE until the ECU reports it, for ``BUS_STOP_GRACE_S`` at most.

    Parameters
    ----------
    bus : can.BusABC
        The opened bus (the caller shuts it after the loop).
    node : CommandedHost
        The host.
    spin_s : float
        The runner's busy-wait window, s.
    monitor : callable or None
        Receives every frame, stamped with the loop's clock.
    """

    def __init__(
        self,
        bus: can.BusABC,
        node: CommandedHost,
        spin_s: float = 0.0,
        monitor: Callable[[float, can.Message], None] | None = None,
    ) -> None:
        self.bus = bus
        self.node = node
        self.spin_s = spin_s
        self.monitor = monitor
        self.error: BaseException | None = None
        self.dropped = Dropped()
        config = node.host.config
        self.timing = LoopTiming.for_hosts([config])
        """The loop's own latency and jitter (``drive.runtime.LoopTiming``)."""

    def run(self, stop: threading.Event, clock: Callable[[], float] = time.monotonic) -> None:
        """Serve until ``stop`` is set, then stop the drive safely."""
        host = self.node.host
        seen = self.monitor

        def monitor(msg: can.Message) -> None:
            # One clock for both directions: the loop's (a received frame's own timestamp is
            # on the kernel's epoch clock, a sent one on the loop's).
            assert seen is not None
            seen(clock(), msg)

        def disable() -> list[Frame]:
            host.request_disable()  # DISABLE_VOLTAGE goes out with the next Feedback
            return []

        stop_safely = SafeStop(
            request=disable,
            off=lambda: host.done,
            grace_s=BUS_STOP_GRACE_S,
            last_words=host.stop_request,
            at_end=True,
        )
        try:
            serve(
                self.bus,
                [self.node],
                1e-3,
                stop.is_set,
                stop_safely,
                monitor=None if seen is None else monitor,
                dropped=self.dropped,
                clock=clock,
                spin_s=self.spin_s,
                rx_period_s=host.config.T_s if self.spin_s else None,
                timing=self.timing,
                discard_backlog=True,
            )
        except BaseException as exc:
            self.error = exc
            raise
