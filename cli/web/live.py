"""The loop side of the dashboard: the drive in its own thread, commands in, frames out.

``FrameRing`` (every frame of the bus, bounded: a slow server loses the oldest, counted),
``Command`` (queued by the server, applied by the loop between two frames through ``HostNode``'s
command API and ``drive.api``'s mode switch), ``KeepAlive`` (the page's heartbeat: without one
for ``timeout_s`` while enabled, QUICK_STOP), ``SupervisedHost`` (both checked on every tick),
and the three loops: ``EmbeddedDrive`` and ``BusDrive`` are ``drive.api``'s drives and loops,
``ListenOnly``. docs/dashboard.md has the design.
"""

from __future__ import annotations

import gc
import math
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import can

from can_protocol.errors import InvalidInput
from drive.api import (
    BusLoop,
    CommandedHost,
    ModeCommand,
    PacedLockstep,
    PaceStats,
    bus_host,
    idle_host,
    make_move,
    make_torque,
    make_velocity,
    switch,
)
from drive.control import PRESETS, Setpoint, ThermalTracker, rad_s_to_rpm, rpm_to_rad_s
from drive.files import MotorFile, Profile
from drive.host import CommandRefused, HostConfig, HostNode
from drive.runtime import Dropped, Frame, LoopTiming, receive
from sim_backend.dyno import DynoNode
from sim_backend.ecu import EcuNode
from sim_backend.experiments import embedded_drive
from sim_backend.experiments import idle_scenario as idle_scenario  # the dashboard's, re-exported

KEEPALIVE_TIMEOUT_S = 1.0
"""No keep-alive from any page for this long while the drive is enabled: QUICK_STOP."""

KEEPALIVE_PERIOD_S = 0.25
"""How often the page sends one (four chances before the timeout)."""

COMMANDS = (
    "enable",
    "disable",
    "quick_stop",
    "fault_reset",
    "speed",
    "load",
    "preset",
    "speed_kp",
    "mode",
)
"""What the page can ask for; ``speed``, ``load``, ``speed_kp`` take a number, ``preset`` a
preset's name, ``mode`` an object: ``{"mode": "torque", "torque_nm": ...}``, ``{"mode":
"velocity", "speed_rpm": ..., "accel_rpm_s": ...}`` or ``{"mode": "position", "turns": ...,
"v_max_rpm": ..., "a_max_rpm_s": ..., "j_max_rpm_s2": ...}`` (a missing jerk: a trapezoid)."""


class FrameRing:
    """Frames of the bus, from the loop thread to the server thread.

    A ``deque`` with a maximum length: ``append`` and ``popleft`` are atomic in CPython, so
    neither side takes a lock, and the writer never waits.

    Parameters
    ----------
    capacity : int
        Frames held; the oldest are dropped beyond it.
    """

    def __init__(self, capacity: int = 1 << 16) -> None:
        self._q: deque[tuple[float, int, bytes]] = deque(maxlen=capacity)
        self.pushed = 0
        self.taken = 0

    def push(self, timestamp: float, arbitration_id: int, data: bytes) -> None:
        """Append one frame (loop thread)."""
        self._q.append((timestamp, arbitration_id, data))
        self.pushed += 1

    def drain(self, limit: int = 1 << 30) -> list[tuple[float, int, bytes]]:
        """Take up to ``limit`` frames, oldest first (server thread)."""
        out: list[tuple[float, int, bytes]] = []
        popleft = self._q.popleft
        try:
            while len(out) < limit:
                out.append(popleft())
        except IndexError:
            pass
        self.taken += len(out)
        return out

    @property
    def dropped(self) -> int:
        """Frames lost because the reader fell behind by more than the capacity."""
        return max(0, self.pushed - self.taken - len(self._q))


@dataclass(frozen=True)
class Command:
    """One request of the page.

    Parameters
    ----------
    name : str
        One of ``COMMANDS``.
    value : float or str or None
        The number of ``speed`` (r/min), ``load`` (N m) and ``speed_kp`` (1/s), the preset
        name of ``preset``.
    ident : int
        The page's number for it, echoed in the answer.
    """

    name: str
    value: float | str | ModeCommand | None = None
    ident: int = 0


def parse_command(obj: Any) -> Command:
    """A command from the page's JSON (``{"cmd": ..., "value": ..., "id": ...}``).

    Raises
    ------
    CommandRefused
        Not an object, an unknown command, or a value of the wrong kind.
    """
    if not isinstance(obj, dict):
        raise CommandRefused("a command is a JSON object")
    name = obj.get("cmd")
    if name not in COMMANDS:
        raise CommandRefused(f"unknown command {name!r}; one of {', '.join(COMMANDS)}")
    ident = obj.get("id", 0)
    ident = ident if isinstance(ident, int) and not isinstance(ident, bool) else 0
    value = obj.get("value")
    if name in ("speed", "load", "speed_kp"):
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise CommandRefused(f"{name}: not a number ({value!r})") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CommandRefused(f"{name}: not a number ({value!r})")
        return Command(name, float(value), ident)
    if name == "mode":
        return Command(name, parse_mode(value), ident)
    if name == "preset":
        if not isinstance(value, str):
            raise CommandRefused(f"preset: a name, one of {', '.join(PRESETS)}")
        return Command(name, value, ident)
    return Command(name, None, ident)


def _number(obj: dict[str, Any], key: str, default: float | None = None) -> float:
    value = obj.get(key, default)
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise CommandRefused(f"mode: {key} is not a number ({value!r})") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CommandRefused(f"mode: {key} must be a number, got {value!r}")
    return float(value)


def parse_mode(value: Any) -> ModeCommand:
    """The ``drive.api`` command of a ``mode`` command's object (``COMMANDS``).

    Raises
    ------
    CommandRefused
        Not an object, an unknown mode, a number missing or out of its range.
    """
    if not isinstance(value, dict):
        raise CommandRefused("mode: an object with a mode, torque, velocity or position")
    mode = value.get("mode")
    try:
        if mode == "torque":
            return make_torque(_number(value, "torque_nm"))
        if mode == "velocity":
            return make_velocity(
                _number(value, "speed_rpm"), accel_rpm_s=_number(value, "accel_rpm_s")
            )
        if mode == "position":
            return make_move(
                _number(value, "turns"),
                v_max_rpm=_number(value, "v_max_rpm"),
                a_max_rpm_s=_number(value, "a_max_rpm_s"),
                j_max_rpm_s2=_number(value, "j_max_rpm_s2", math.inf),
            )
    except InvalidInput as exc:
        raise CommandRefused(f"mode: {exc}") from None
    raise CommandRefused(f"mode: {mode!r} is none of torque, velocity, position")


@dataclass(frozen=True)
class Answer:
    """What became of a command: applied, or refused and why (one line)."""

    ident: int
    name: str
    ok: bool
    message: str


class KeepAlive:
    """The page's heartbeat, written by the server thread and read by the loop thread.

    One float attribute: its assignment is atomic, no lock is needed.
    """

    def __init__(
        self, timeout_s: float = KEEPALIVE_TIMEOUT_S, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.timeout_s = timeout_s
        self.clock = clock
        self.last: float | None = None

    def beat(self) -> None:
        """A page is there (server thread)."""
        self.last = self.clock()

    def expired(self) -> bool:
        """No beat for ``timeout_s`` (or none ever)."""
        last = self.last
        return last is None or self.clock() - last > self.timeout_s


@dataclass
class LoopStats(PaceStats):
    """What the loop measures of itself, for the page and the benchmark: how a paced loop
    keeps up (``PaceStats``), and the page's commands.

    Attributes
    ----------
    commands, refused : int
        Commands applied and refused.
    keepalive_stops : int
        QUICK_STOPs requested because the page went silent.
    """

    commands: int = 0
    refused: int = 0
    keepalive_stops: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the lag's median, 99th percentile and maximum over the recent slices."""
        lags = sorted(self.lag_s)

        def pct(q: float) -> float | None:
            return None if not lags else 1e3 * lags[min(len(lags) - 1, int(q * len(lags)))]

        return {
            "slices": self.slices,
            "late_slices": self.late_slices,
            "lag_p50_ms": pct(0.5),
            "lag_p99_ms": pct(0.99),
            "lag_max_ms": pct(1.0),
            "speed": self.speed,
            "slipped_s": self.slipped_s,
            "commands": self.commands,
            "refused": self.refused,
            "keepalive_stops": self.keepalive_stops,
        }


class SupervisedHost:
    """The host node with the page's commands and keep-alive, as a runner's node.

    ``on_frame`` is the host's own (no extra call per frame); ``tick`` first applies the
    queued commands, then checks the keep-alive (``supervise``), then lets the host supervise
    the ECU. Under a ``drive.api`` loop, ``supervise`` is a hook of its ``CommandedHost``.

    Parameters
    ----------
    host : HostNode
        The supervisor.
    keepalive : KeepAlive
        The page's heartbeat.
    dyno : DynoNode or None
        The simulated dynamometer (``load`` is refused without one).
    tau_load_max : float
        Largest load torque accepted, N m (both directions).
    """

    def __init__(
        self,
        host: HostNode,
        keepalive: KeepAlive,
        dyno: DynoNode | None = None,
        tau_load_max: float = math.inf,
    ) -> None:
        self.host = host
        self.keepalive = keepalive
        self.dyno = dyno
        self.tau_load_max = tau_load_max
        self.commands: queue.SimpleQueue[Command] = queue.SimpleQueue()
        self.answers: deque[Answer] = deque(maxlen=256)
        self.stats = LoopStats()
        self.preset = ""
        self.tau_load = 0.0
        self.on_frame = host.on_frame
        self.timing: LoopTiming | None = None
        """The real-time loop's own timing (a drive on a bus), None in lockstep."""

    def submit(self, command: Command) -> None:
        """Queue a command (server thread)."""
        self.commands.put(command)

    def tick(self, now: float) -> list[Frame]:
        """Apply the queued commands, watch the keep-alive, supervise the ECU."""
        self.supervise()
        return self.host.tick(now)

    def supervise(self) -> None:
        """Apply the queued commands, watch the keep-alive (loop thread)."""
        host = self.host
        if not self.commands.empty():
            self._drain()
        if host.enabled and self.keepalive.expired():
            host.request_quick_stop()
            self.stats.keepalive_stops += 1
            self.answers.append(Answer(0, "quick_stop", True, "page silent: QUICK_STOP"))

    def _drain(self) -> None:
        while True:
            try:
                command = self.commands.get_nowait()
            except queue.Empty:
                return
            try:
                message = self.apply(command)
            except CommandRefused as exc:
                self.stats.refused += 1
                self.answers.append(Answer(command.ident, command.name, False, str(exc)))
            else:
                self.stats.commands += 1
                self.answers.append(Answer(command.ident, command.name, True, message))

    def apply(self, command: Command) -> str:
        """Apply one command now (loop thread); returns what was done.

        Raises
        ------
        CommandRefused
            The supervisor refuses it (unsafe now, out of limits, unknown).
        """
        host = self.host
        name, value = command.name, command.value
        if name == "enable":
            self.keepalive.beat()  # the command itself shows the page is there
            host.request_enable()
            return "enabling"
        if name == "disable":
            host.request_disable()
            return "DISABLE_VOLTAGE"
        if name == "quick_stop":
            host.request_quick_stop()
            return "QUICK_STOP"
        if name == "fault_reset":
            host.request_fault_reset()
            return "FAULT_RESET"
        if name == "speed":
            assert isinstance(value, float)
            host.set_setpoint(Setpoint.speed(rpm_to_rad_s(value)))
            return f"speed setpoint {value:g} r/min"
        if name == "speed_kp":
            assert isinstance(value, float)
            return f"speed kp {host.set_speed_kp(value):g} 1/s"
        if name == "preset":
            if value not in PRESETS:
                raise CommandRefused(f"unknown preset {value!r}; one of {', '.join(PRESETS)}")
            host.set_controller(PRESETS[str(value)])
            self.preset = str(value)
            return f"controller {value}"
        if name == "load":
            assert isinstance(value, float)
            return self._set_load(value)
        if name == "mode":
            return self._set_mode(value)
        raise CommandRefused(f"unknown command {name!r}")

    def _set_mode(self, command: float | str | ModeCommand | None) -> str:
        """Switch to a mode (``drive.api.switch``: bumpless while enabled)."""
        assert command is not None and not isinstance(command, (float, str))
        try:
            return switch(self.host, command)
        except InvalidInput as exc:
            raise CommandRefused(str(exc)) from None

    def _set_load(self, tau: float) -> str:
        if self.dyno is None:
            raise CommandRefused("load torque is the simulated dynamometer's; none here")
        if not (math.isfinite(tau) and abs(tau) <= self.tau_load_max):
            raise CommandRefused(
                f"load torque must lie within +-{self.tau_load_max:.3g} N m, got {tau:g}"
            )
        self.dyno.tau_load = Profile.constant(tau).value
        self.tau_load = tau
        return f"load {tau:g} N m"

    def snapshot(self) -> dict[str, Any]:
        """What the page shows besides the frames (read from the server thread)."""
        host = self.host
        # The scheme's speed loops have a tuning with a kp; other outer loops may have none.
        tuning = getattr(host.controller.outer_loop, "tuning", None)
        return {
            "host_state": host.state.name,
            "enabled": host.enabled,
            "preset": self.preset,
            "speed_kp": getattr(tuning, "kp", None),
            "speed_ref_rpm": rad_s_to_rpm(host.setpoint(max(0.0, host.t)).w_m),
            "mode": str(host.controller.outer_loop.kind),
            "tau_load": self.tau_load if self.dyno is not None else None,
            "host_fault": host.report.host_fault,
            "faults": list(host.report.faults[-8:]),
            "loop": self.stats.to_dict(),
            "loop_timing": None if self.timing is None else self.timing.report().to_dict(),
            "thermal": thermal_reading(host.controller.thermal),
        }


def thermal_reading(tracker: ThermalTracker | None) -> dict[str, float] | None:
    """The host's sensorless temperature as the page shows it (None: not tracked)."""
    if tracker is None:
        return None
    return {
        "r_hat_ohm": tracker.R,
        "psi_f_hat_wb": tracker.psi_f,
        "t_winding_hat_c": tracker.t_winding_c,
        "t_magnet_hat_c": tracker.t_magnet_c,
        "current_limit_share": tracker.share,
    }


def peak_torque(mf: MotorFile, config_i_q_max: float) -> float:
    """The torque at the current limit, 1.5 p psi_f i_q_max, N m: the largest load the drive
    can hold, and the bound of the dashboard's load command."""
    i_max = config_i_q_max if mf.limits is None else min(config_i_q_max, mf.limits.i_max)
    return 1.5 * mf.motor.p * mf.motor.psi_f * i_max


new_host = idle_host
"""Make a fresh host the dashboard's (``drive.api.idle_host``): no trace, the speed limit,
stopped until the page enables it."""


class EmbeddedDrive:
    """The embedded simulated drive of ``drive.api`` (``embedded_drive``: host, simulated ECU
    and dynamometer on a virtual bus, paced to the wall clock), with the page's supervision.

    The run is the same as ``drive run``'s (deterministic frames, the ECU never misses a
    deadline), only held back to real time (``drive.api.PacedLockstep``); ``LoopStats`` says
    how it keeps up.

    Parameters
    ----------
    mf : MotorFile
        The motor (controller's model and simulated plant).
    preset : str
        Controller preset at start.
    T_s : float
        Sampling period, s.
    seed : int
        Sensor-noise seed.
    ring : FrameRing
        Receives every frame.
    keepalive : KeepAlive
        The page's heartbeat.
    speed_limit_rpm : float
        Largest speed setpoint, r/min.
    channel : str or None
        Virtual channel (a unique one by default); a test listens on it.
    slice_s : float
        Length of a slice, s.
    telemetry_decimation : int
        Telemetry every N periods.
    """

    LATE_S = PacedLockstep.LATE_S
    MAX_LAG_S = PacedLockstep.MAX_LAG_S

    def __init__(
        self,
        mf: MotorFile,
        preset: str,
        T_s: float,
        seed: int,
        ring: FrameRing,
        keepalive: KeepAlive,
        speed_limit_rpm: float,
        channel: str | None = None,
        slice_s: float = 0.002,
        telemetry_decimation: int = 10,
    ) -> None:
        def monitor(msg: can.Message) -> None:
            ring.push(msg.timestamp, msg.arbitration_id, bytes(msg.data))

        stats = LoopStats()
        self.drive = embedded_drive(
            mf,
            preset=preset,
            rate_hz=1.0 / T_s,
            seed=seed,
            speed_limit_rpm=speed_limit_rpm,
            telemetry_decimation=telemetry_decimation,
            channel=channel,
            monitor=monitor,
            on_slice=lambda: self._sample(),  # looked up at each call: a test replaces it
            stats=stats,
            slice_s=slice_s,
        )
        self.ecu: EcuNode = self.drive.ecu
        self.host = self.drive.node.host
        self.dyno = self.drive.dyno
        limits = PRESETS[preset].limits
        self.node = SupervisedHost(self.host, keepalive, self.dyno, peak_torque(mf, limits.i_q_max))
        self.node.stats = stats
        self.node.preset = preset
        self.drive.node.hooks.append(self.node.supervise)
        self.ring = ring
        self.true_speed: deque[tuple[float, float, float]] = deque(maxlen=1 << 14)
        """(ECU time s, the plant's true speed r/min, the load torque N m), once a slice."""

    @property
    def error(self) -> BaseException | None:
        """What stopped the loop, or None."""
        return self.drive.loop.error

    def run(self, stop: threading.Event, clock: Callable[[], float] = time.monotonic) -> None:
        """Serve until ``stop`` is set, then stop the drive in order (power stage off, then
        the bus)."""
        loop = self.drive.loop
        assert isinstance(loop, PacedLockstep)
        loop.run(stop, clock)

    def _sample(self) -> None:
        state = self.ecu.bench.plant.state
        self.true_speed.append((self.ecu.t, rad_s_to_rpm(state.w_m), self.node.tau_load))


class BusDrive:
    """The host of a drive on a real bus (or ``drive sim`` in another process), in real time:
    ``drive.api``'s ``BusLoop`` with the page's supervision.

    Parameters
    ----------
    bus : can.BusABC
        The opened bus.
    host : HostNode
        The supervisor, fresh.
    ring, keepalive, speed_limit_rpm, preset
        As for ``EmbeddedDrive``.
    spin_s : float
        The runner's busy-wait window (``--spin-us``).
    """

    def __init__(
        self,
        bus: can.BusABC,
        host: HostNode,
        ring: FrameRing,
        keepalive: KeepAlive,
        speed_limit_rpm: float,
        preset: str,
        spin_s: float = 0.0,
    ) -> None:
        self.bus = bus
        self.host = idle_host(host, speed_limit_rpm)
        commanded = CommandedHost(self.host)
        self.node = SupervisedHost(self.host, keepalive)
        self.node.preset = preset
        commanded.hooks.append(self.node.supervise)
        self.ring = ring

        def monitor(now: float, msg: can.Message) -> None:
            # A bus's echo of our own frames never gets here: the runner reads past it
            # (drive.runtime.bus.receive).
            ring.push(now, msg.arbitration_id, bytes(msg.data))

        self.loop = BusLoop(bus, commanded, spin_s, monitor)
        self.dropped = self.loop.dropped
        self.node.timing = self.loop.timing

    @property
    def error(self) -> BaseException | None:
        """What stopped the loop, or None."""
        return self.loop.error

    def run(self, stop: threading.Event, clock: Callable[[], float] = time.monotonic) -> None:
        """Serve until ``stop`` is set, then DISABLE_VOLTAGE and wait up to 0.5 s for it."""
        self.loop.run(stop, clock)


def pin_process() -> str:
    """Pin this process, every thread of it, to the lowest core, as ``drive run`` pins its
    host, and freeze the objects built so far out of the garbage collector's sight.

    Call it before the threads start (they inherit the affinity). All on one core because the
    threads share the GIL: a server thread holding it on a core where something of higher
    priority runs (``drive sim``'s SCHED_FIFO ECU takes the highest core) would keep the loop
    thread waiting for milliseconds (measured, docs/dashboard.md). The collector stays on,
    unlike in ``realtime_process``: the server allocates for hours; frozen, the long-lived
    objects of the imports are no longer traversed by each full collection.
    """
    gc.freeze()
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
    except (AttributeError, OSError) as exc:
        return f"affinity not set ({type(exc).__name__})"
    return f"cpu {cpu}"


class ListenOnly:
    """Only listens: every frame of the bus into the ring, nothing sent."""

    def __init__(self, bus: can.BusABC, ring: FrameRing) -> None:
        self.bus = bus
        self.ring = ring
        self.error: BaseException | None = None
        self.dropped = Dropped()

    def run(self, stop: threading.Event, clock: Callable[[], float] = time.monotonic) -> None:
        """Receive until ``stop`` is set."""
        try:
            while not stop.is_set():
                msg = receive(self.bus, 0.05, self.dropped)
                if msg is not None:
                    self.ring.push(clock(), msg.arbitration_id, bytes(msg.data))
        except BaseException as exc:
            self.error = exc
            raise


def host_for(mf: MotorFile, preset: str, T_s: float, hc: HostConfig) -> HostNode:
    """A host on a bus for the motor file and preset (no scenario: setpoints from the page),
    as ``drive.api`` builds its own (``bus_host``)."""
    return bus_host(mf, PRESETS[preset], replace(hc, T_s=T_s))
