"""``Drive``: one axis driven from a script or a notebook, synchronously.

The host's loop runs in a thread of its own (``drive.api.loops``); every method of ``Drive``
hands a call to that thread, applied between two frames, and waits for its answer. Open one
with ``Drive.on_bus`` or ``sim_backend.embedded.embedded_drive``. docs/api.md.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import TimeoutError as FutureTimeout
from contextlib import suppress
from dataclasses import dataclass, replace
from types import TracebackType
from typing import TypeVar

from can_protocol.errors import BusError, CannotRun, DriveFault, InvalidInput
from can_protocol.filters import host_ids
from can_protocol.values import HostState
from drive.api.commands import (
    ModeCommand,
    MoveCommand,
    TorqueCommand,
    make_move,
    make_torque,
    make_velocity,
    mode_source,
)
from drive.api.loops import BusLoop, CommandedHost, DriveLoop, idle_host
from drive.control import (
    FOLLOWING_ERROR_DEFAULT,
    ControllerConfig,
    EncoderParams,
    MotorParams,
    PositionLoop,
    PositionMove,
    SetpointSource,
    SpeedProfile,
    SpeedRamps,
    check_move,
    plan_move,
    rad_s_to_rpm,
    rpm_to_rad_s,
)
from drive.control import preset as named_preset
from drive.files import MotorFile
from drive.host import HostConfig, HostNode
from drive.runtime import BUS_ERRORS, BusConfig, BusOpenError, build_host, open_bus

T = TypeVar("T")
TWO_PI = 2.0 * math.pi

CALL_TIMEOUT_S = 5.0
"""Longest a call waits for the loop thread to apply it, s (the loop ticks every ms)."""

POLL_S = 0.005
"""How often ``enable`` and ``wait`` look at the host, s of wall clock."""


@dataclass(frozen=True)
class DriveState:
    """What a ``Drive`` reads of its axis at one instant (``Drive.state``).

    Attributes
    ----------
    t_s : float
        Time since the loops started at the last enable, s; -1 before.
    mode : str
        The outer loop's kind: ``torque``, ``speed`` or ``position``.
    host_state : str
        The host's phase (``HostState``): STOPPED, HANDSHAKE, RUNNING, STOPPING, FAULT.
    cia402_state : str or None
        The drive's CiA 402 state in its last Status, None before the first.
    enabled : bool
        Walking to, or running in, OPERATION_ENABLED.
    speed_rpm : float
        The host's speed estimate, r/min.
    position_turn : float
        The shaft's angle from the encoder's zero, its turns counted since the connection,
        turns.
    i_d, i_q, i_q_ref : float or None
        Measured dq currents and the q reference of the last controlled period, A (None
        before the first).
    following_error_turn : float or None
        Position mode: the last period's reference - position, turns.
    ecu_fault : str
        The drive's fault in its last Status (``NONE`` without one).
    host_fault : str or None
        The host's own fault (``FOLLOWING_ERROR``, ``FEEDBACK_LOST``, a refusal), or None.
    faults : tuple of str
        Every fault seen since the connection, in order.
    """

    t_s: float
    mode: str
    host_state: str
    cia402_state: str | None
    enabled: bool
    speed_rpm: float
    position_turn: float
    i_d: float | None
    i_q: float | None
    i_q_ref: float | None
    following_error_turn: float | None
    ecu_fault: str
    host_fault: str | None
    faults: tuple[str, ...]


def read_state(node: CommandedHost) -> DriveState:
    """The state of ``node``'s axis (in the loop thread)."""
    host = node.host
    out = host.output
    loop = host.controller.outer_loop
    position = loop.error / TWO_PI if isinstance(loop, PositionLoop) else None
    ecu = host.ecu_state
    return DriveState(
        t_s=host.t,
        mode=str(loop.kind),
        host_state=host.state.name,
        cia402_state=None if ecu is None else ecu.name,
        enabled=host.enabled,
        speed_rpm=rad_s_to_rpm(host.controller.estimator.w_m),
        position_turn=node.position / TWO_PI,
        i_d=None if out is None else out.i_d,
        i_q=None if out is None else out.i_q,
        i_q_ref=None if out is None else out.i_q_ref,
        following_error_turn=position,
        ecu_fault=host.ecu_fault.name,
        host_fault=host.report.host_fault,
        faults=tuple(host.report.faults),
    )


def switch(host: HostNode, command: ModeCommand) -> str:
    """Switch ``host`` to ``command``'s mode now (in the loop thread); what was done, one line.

    A move or a speed ramp is checked first: a speed against ``host.speed_limit_rpm``, then
    against the motor (``check_move``, ``SpeedRamps.check``: speed, current, voltage).

    Raises
    ------
    InvalidInput
        The command cannot be made (beyond a limit, a move while the shaft turns).
    """
    c = host.controller
    source = mode_source(command, c.estimator.w_m)
    if isinstance(source, PositionMove):
        check_move(source, c.motor, c.config.limits.i_q_max, c.u_dc, _speed_max(host))
    if isinstance(source, SpeedRamps):
        target = rad_s_to_rpm(source.changes[-1].speed)
        if abs(target) > host.speed_limit_rpm:
            raise InvalidInput(
                f"speed {target:g} r/min beyond the limit of +-{host.speed_limit_rpm:g} r/min"
            )
        source.check(c.motor, c.config.limits.i_q_max, c.u_dc, _speed_max(host))
    host.switch_mode(source)
    return _said(command)


def _speed_max(host: HostNode) -> float:
    """The fastest a move may go, rad/s: the host's speed limit, or the motor's no-load speed."""
    if math.isfinite(host.speed_limit_rpm):
        return rpm_to_rad_s(host.speed_limit_rpm)
    m = host.controller.motor
    return host.controller.u_dc / math.sqrt(3.0) / (m.p * m.psi_f)


def _said(command: ModeCommand) -> str:
    if isinstance(command, MoveCommand):
        return f"position move {command.distance / TWO_PI:g} turn"
    if isinstance(command, TorqueCommand):
        return f"torque {command.tau:g} N m"
    return f"velocity {rad_s_to_rpm(command.w_m):g} r/min"


class Drive:
    """One axis, driven synchronously; a context manager that stops it safely on exit.

    Build one with ``Drive.on_bus`` (a bus ECU) or ``sim_backend.embedded.embedded_drive``
    (a simulated one in this process). Every method is safe from any thread.

    Parameters
    ----------
    node : CommandedHost
        The host, as the loop serves it.
    loop : DriveLoop
        What the thread runs.
    on_close : callable
        Called once the loop has stopped (shuts the bus a ``Drive`` opened).
    """

    def __init__(
        self, node: CommandedHost, loop: DriveLoop, on_close: Callable[[], None] = lambda: None
    ) -> None:
        self.node = node
        self.loop = loop
        self._on_close = on_close
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="drive-loop", daemon=True)
        self._closed = False

    @classmethod
    def on_bus(
        cls,
        bus: BusConfig,
        motor_file: MotorFile | None = None,
        *,
        preset: str = "improved",
        rate_hz: float = 10_000.0,
        node_id: int = 1,
        speed_limit_rpm: float | None = None,
        peer_timeout_s: float = 0.05,
        telemetry_decimation: int = 10,
        spin_s: float = 0.0,
    ) -> Drive:
        """The host of the ECU ``node_id`` on ``bus`` at the ECU's rate ``rate_hz`` (Hz), with
        the motor file's model (Table 1's motor by default) and a controller preset; speed
        setpoints limited to ``speed_limit_rpm`` (the motor file's speed_max_rpm by default).

        Raises
        ------
        InvalidInput
            An unknown preset, a rate or limit that is not positive.
        BusError
            The bus cannot be opened.
        """
        mf = motor_file or MotorFile(MotorParams(), EncoderParams())
        config = named_preset(preset)
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise InvalidInput(f"rate_hz must be positive, got {rate_hz!r}")
        T_s = 1.0 / rate_hz
        hc = HostConfig(
            node_id=node_id,
            T_s=T_s,
            telemetry_decimation=telemetry_decimation,
            feedback_timeout_s=peer_timeout_s,
            status_timeout_s=peer_timeout_s,
        )
        host = bus_host(mf, config, hc)
        if speed_limit_rpm is None:
            speed_limit_rpm = mf.limits.speed_max_rpm if mf.limits is not None else math.inf
        try:
            opened = open_bus(bus, accept=host_ids([node_id]))
        except BusOpenError as exc:
            raise BusError(str(exc)) from exc
        node = CommandedHost(idle_host(host, speed_limit_rpm))

        def shut() -> None:
            # A bus that failed may fail to close too: the loop reports the first error.
            with suppress(*BUS_ERRORS):
                opened.shutdown()

        return cls(node, BusLoop(opened, node, spin_s), shut)

    # -- life ------------------------------------------------------------------------------

    def start(self) -> Drive:
        """Start the loop thread (``with`` does it); the power stage stays off."""
        if not self._thread.is_alive() and not self._closed:
            self._thread.start()
        return self

    def _run(self) -> None:
        # Kept in loop.error, raised by close in the caller's thread.
        with suppress(BaseException):
            self.loop.run(self._stop)

    def close(self) -> None:
        """Stop safely: the power stage off first (DISABLE_VOLTAGE until reported), then the
        bus; raises what stopped the loop, if anything did.

        Raises
        ------
        BusError
            The bus failed during the run.
        """
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(10.0)
        self._on_close()
        self._raise_loop_error()

    def __enter__(self) -> Drive:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _raise_loop_error(self) -> None:
        error = self.loop.error
        if error is None:
            return
        if isinstance(error, BUS_ERRORS):
            raise BusError(f"the bus failed ({type(error).__name__}: {error})") from error
        raise CannotRun(f"the drive's loop failed ({type(error).__name__}: {error})") from error

    def call(self, fn: Callable[[HostNode], T], timeout_s: float = CALL_TIMEOUT_S) -> T:
        """Run ``fn(host)`` in the loop thread between two frames and return its result (its
        exception raised here).

        Raises
        ------
        CannotRun
            The loop is not running, or did not answer within ``timeout_s`` (s).
        """
        if not self._thread.is_alive():
            self._raise_loop_error()
            raise CannotRun("the drive is not running: start it (or use it in a with block)")
        try:
            return self.node.submit(fn).result(timeout_s)
        except FutureTimeout:
            raise CannotRun(f"the drive's loop did not answer within {timeout_s:g} s") from None

    # -- commands --------------------------------------------------------------------------

    def enable(self, timeout_s: float = 5.0) -> DriveState:
        """Walk the drive to OPERATION_ENABLED and wait until the loops run.

        Raises
        ------
        CannotRun
            The ECU did not answer or was refused (identity, key), or not enabled in time.
        DriveFault
            A fault latched on the way.
        """
        self.call(lambda h: h.request_enable())
        end = time.monotonic() + timeout_s
        while True:
            state = self.state()
            if state.host_state == HostState.RUNNING.name:
                return state
            self._raise_fault(state)
            if time.monotonic() > end:
                raise CannotRun(
                    f"not enabled within {timeout_s:g} s (host {state.host_state}, drive "
                    f"{state.cia402_state})"
                )
            time.sleep(POLL_S)

    def disable(self) -> None:
        """DISABLE_VOLTAGE: the power stage off; the drive stays stopped until enabled."""
        self.call(lambda h: h.request_disable())

    def quick_stop(self) -> None:
        """QUICK_STOP: the ECU inhibits the pulses at once."""
        self.call(lambda h: h.request_quick_stop())

    def fault_reset(self) -> None:
        """FAULT_RESET the latched fault; the drive then stays stopped until enabled."""
        self.call(lambda h: h.request_fault_reset())

    def command(self, command: ModeCommand) -> str:
        """Switch to ``command``'s mode now (bumpless while enabled); what was done.

        Raises
        ------
        InvalidInput
            Beyond a limit of the motor or the drive, or a move while the shaft turns.
        """
        return self.call(lambda h: switch(h, command))

    def torque(self, torque_nm: float) -> None:
        """Torque mode: hold ``torque_nm`` (N m)."""
        self.command(make_torque(torque_nm))

    def velocity(
        self,
        speed_rpm: float | None = None,
        *,
        rad_s: float | None = None,
        accel_rpm_s: float | None = None,
        accel_rad_s2: float | None = None,
    ) -> None:
        """Velocity mode: ramp to a speed (r/min or rad/s) from the present one, its ramp in
        r/min/s or rad/s^2 (``make_velocity``)."""
        self.command(
            make_velocity(
                speed_rpm, rad_s=rad_s, accel_rpm_s=accel_rpm_s, accel_rad_s2=accel_rad_s2
            )
        )

    def move(
        self,
        turns: float | None = None,
        *,
        rad: float | None = None,
        v_max_rpm: float,
        a_max_rpm_s: float,
        j_max_rpm_s2: float = math.inf,
        following_error_turn: float = FOLLOWING_ERROR_DEFAULT / TWO_PI,
    ) -> float:
        """Position mode: move the shaft from where it is by ``turns`` (or ``rad``) within the
        limits (``make_move``); returns how long the planned move takes, s (``wait`` it)."""
        command = make_move(
            turns,
            rad=rad,
            v_max_rpm=v_max_rpm,
            a_max_rpm_s=a_max_rpm_s,
            j_max_rpm_s2=j_max_rpm_s2,
            following_error_turn=following_error_turn,
        )
        self.command(command)
        return plan_move(0.0, command.distance, command.limits).duration

    def set_preset(self, preset: str) -> None:
        """Another controller preset (only with the drive disabled)."""
        config = named_preset(preset)
        self.call(lambda h: h.set_controller(config))

    # -- reading ---------------------------------------------------------------------------

    def state(self) -> DriveState:
        """The axis now (``DriveState``)."""
        return self.call(lambda h: read_state(self.node))

    def wait(self, seconds: float) -> DriveState:
        """Let the drive run for ``seconds`` of wall clock; the state after.

        Raises
        ------
        DriveFault
            A fault latched meanwhile (the power stage is already off).
        """
        end = time.monotonic() + seconds
        while True:
            state = self.state()
            self._raise_fault(state)
            left = end - time.monotonic()
            if left <= 0.0:
                return state
            time.sleep(min(POLL_S, left))

    @staticmethod
    def _raise_fault(state: DriveState) -> None:
        if state.host_fault is not None and state.host_fault.startswith("REFUSED"):
            raise CannotRun(state.host_fault)
        if state.host_fault is not None:
            raise DriveFault(state.host_fault)
        if state.cia402_state in ("FAULT", "FAULT_REACTION_ACTIVE"):
            raise DriveFault(f"the drive faulted: {state.ecu_fault}")


def bus_host(
    mf: MotorFile,
    config: ControllerConfig,
    hc: HostConfig,
    source: SetpointSource | None = None,
    duration_s: float = math.inf,
    key: bytes | None = None,
) -> HostNode:
    """The host of an ECU on a bus (``build_host``) for the motor file's model and the
    controller configuration: its setpoints from ``source`` for ``duration_s`` (s), or from
    commands (speed 0 until one comes) for as long as it runs; ``key``: the 128-bit SecOC key.

    Raises
    ------
    ValueError
        A motor and rate the controller cannot serve.
    """
    zero = SpeedProfile(lambda t: 0.0)
    return build_host(
        mf.motor,
        mf.encoder,
        mf.inverter,
        config,
        hc.T_s,
        zero if source is None else source,
        duration_s,
        replace(hc),
        key,
    )
