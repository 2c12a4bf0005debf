"""Where an axis's setpoints come from: the controller its mode needs, and its setpoints.

Velocity mode holds a speed profile (``SpeedProfile``) or makes planned speed changes
(``SpeedRamps``: acceleration- and jerk-limited, J a + B w fed forward); either may latch
FOLLOWING_ERROR beyond a speed error (``SpeedGuard``). docs/running.md, "Velocity mode".
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Protocol, runtime_checkable

from can_protocol.errors import InvalidInput
from drive.control.controller import (
    ControllerConfig,
    DriveController,
    Scheme,
    resolve,
    scheme_speed_loop,
)
from drive.control.outer_loop import OuterCommand, OuterLoop
from drive.control.params import RPM_PER_RAD_S, EncoderParams, InverterParams, MotorParams
from drive.control.position_control import (
    FOLLOWING_ERROR,
    check_limits,
    estimate_lag_s,
    torque_lag_s,
)
from drive.control.setpoint import Setpoint, SetpointKind, speed_setpoints
from drive.control.trajectory import MotionLimits, MotionState, Trajectory, plan_speed_change

_new_tuple = tuple.__new__


class SetpointSource(Protocol):
    """A mode of an axis: what ``drive.runtime.build_host`` builds a host from.

    ``TorqueProfile`` (torque mode), ``SpeedProfile`` and ``SpeedRamps`` (velocity mode) and
    ``PositionMove`` (position mode) are the ones today; a new mode is a class with these two
    methods, its outer loop and its setpoint kind.
    """

    def controller(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
    ) -> DriveController:
        """The controller of this mode (the host's estimates; period ``T_s``, s)."""
        ...

    def setpoints(self, controller: DriveController) -> Callable[[float], Setpoint]:
        """The setpoint at each instant of the loop's time, s, for ``controller``."""
        ...


@runtime_checkable
class LatchingLoop(Protocol):
    """An outer loop that latches a host fault (``PositionLoop``, ``SpeedGuard``): the host
    reads ``fault`` every period and stops the drive once it is set."""

    fault: str | None


class SpeedGuard:
    """Velocity mode's following-error limit: the scheme's speed loop, and FOLLOWING_ERROR
    latched when |speed reference - speed estimate| exceeds the limit.

    Parameters
    ----------
    speed_loop : OuterLoop
        The speed loop it watches (speed setpoints), unchanged.
    following_error_max : float
        The largest speed error before it latches, rad/s.

    Attributes
    ----------
    error : float
        The last period's speed error, reference - estimate, rad/s.
    fault : str or None
        Why it latched ``FOLLOWING_ERROR``; None while it has not.
    """

    kind = SetpointKind.SPEED

    def __init__(self, speed_loop: OuterLoop, following_error_max: float) -> None:
        if not (math.isfinite(following_error_max) and following_error_max > 0.0):
            raise InvalidInput(
                f"the speed following-error limit must be a positive number of r/min, got "
                f"{following_error_max * RPM_PER_RAD_S!r}"
            )
        self.speed_loop = speed_loop
        self.following_error_max = following_error_max
        self.error = 0.0
        self.fault: str | None = None

    def reset(self, w_m: float, i_q: float = 0.0) -> None:
        """Start the speed loop bumplessly; nothing latched."""
        self.speed_loop.reset(w_m, i_q)
        self.error = 0.0
        self.fault = None

    def compute(self, setpoint: Setpoint, theta_m: float, w_m: float) -> OuterCommand:
        """The speed loop's i_q reference."""
        return self.speed_loop.compute(setpoint, theta_m, w_m)

    def update(
        self,
        setpoint: Setpoint,
        theta_m: float,
        w_m: float,
        cmd: OuterCommand,
        i_q_applied: float,
        i_q: float,
    ) -> None:
        """Advance the speed loop; latch a speed error beyond the limit."""
        self.speed_loop.update(setpoint, theta_m, w_m, cmd, i_q_applied, i_q)
        e = self.error = setpoint.w_m - w_m
        lim = self.following_error_max
        if self.fault is None and abs(e) > lim:
            self.fault = (
                f"{FOLLOWING_ERROR}: speed following error {e * RPM_PER_RAD_S:.4g} r/min "
                f"beyond the limit of {lim * RPM_PER_RAD_S:.4g} r/min"
            )


def velocity_controller(
    motor: MotorParams,
    encoder: EncoderParams,
    inverter: InverterParams,
    config: ControllerConfig,
    T_s: float,
    following_error_max: float | None,
    *,
    ramped: bool = False,
) -> DriveController:
    """A controller in velocity mode: the scheme's speed loop (as ``config`` tunes it for the
    motor and the rate), in a ``SpeedGuard`` when a following-error limit (rad/s) is given.

    ``ramped``: the reference is a planned ramp, its torque fed forward; the PI's reference
    weighting (kr < kp), which softens a speed step, would only lag it: full weight, as under
    a position loop.

    Raises
    ------
    drive.control.rules.TuningError
        The rate does not resolve the motor, or a bandwidth exceeds what it supports.
    """
    if following_error_max is None and not ramped:
        return DriveController(motor, encoder, inverter, config, T_s)
    resolved = resolve(config, motor, encoder, T_s)
    if ramped:
        resolved = replace(resolved, pi=replace(resolved.pi, kr=None))
    loop = scheme_speed_loop(motor, resolved, T_s)
    if following_error_max is not None:
        loop = SpeedGuard(loop, following_error_max)
    return DriveController(motor, encoder, inverter, config, T_s, outer_loop=loop)


@dataclass(frozen=True)
class SpeedProfile:
    """Velocity mode: a speed profile, r/min over the loop's time, s; the scheme's speed loop.

    Parameters
    ----------
    speed_rpm : callable
        The speed reference at time t, r/min.
    following_error_max : float or None
        The speed error beyond which FOLLOWING_ERROR latches, rad/s; None: no limit.
    """

    speed_rpm: Callable[[float], float]
    following_error_max: float | None = None

    def controller(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
    ) -> DriveController:
        """The scheme's controller, its speed loop outside (``velocity_controller``)."""
        return velocity_controller(motor, encoder, inverter, config, T_s, self.following_error_max)

    def setpoints(self, controller: DriveController) -> Callable[[float], Setpoint]:
        """The profile as speed setpoints (``speed_setpoints``)."""
        del controller
        return speed_setpoints(self.speed_rpm)


@dataclass(frozen=True)
class TorqueProfile:
    """Torque mode: a torque profile, N m over the loop's time, s; no outer loop (the torque
    over the estimated k_t is the i_q reference, within the current limit, with an integral
    trim: ``TorqueFeedthrough``).

    Parameters
    ----------
    torque_nm : callable
        The torque reference at time t, N m.
    """

    torque_nm: Callable[[float], float]

    def controller(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
    ) -> DriveController:
        """The scheme's current loop alone (``DriveController(..., outer_loop=None)``)."""
        return DriveController(motor, encoder, inverter, config, T_s, outer_loop=None)

    def setpoints(self, controller: DriveController) -> Callable[[float], Setpoint]:
        """The profile as torque setpoints (``Setpoint.torque``)."""
        del controller
        torque_nm = self.torque_nm
        return lambda t: Setpoint.torque(torque_nm(t))


@dataclass(frozen=True)
class SpeedChange:
    """One planned speed change of velocity mode.

    Parameters
    ----------
    start_s : float
        When it begins, s after the loop starts.
    speed : float
        The speed it reaches and holds, rad/s.
    """

    start_s: float
    speed: float


@dataclass(frozen=True)
class SpeedRamps:
    """Velocity mode with planned speed changes: from ``initial``, each change a ramp of
    ``plan_speed_change`` within the limits (a trapezoid, or an S-curve with a finite j_max),
    fed to the speed loop with J a + B w as its torque feedforward.

    Parameters
    ----------
    initial : float
        The speed before the first change, rad/s (the run starts there).
    changes : tuple of SpeedChange
        In order; each begins once the one before has ended.
    limits : MotionLimits
        v_max (at least every speed), a_max and j_max.
    following_error_max : float or None
        The speed error beyond which FOLLOWING_ERROR latches, rad/s; None: no limit.

    Raises
    ------
    InvalidInput
        No change, a time or speed that is not finite, a limit that is not a positive number,
        a speed beyond v_max, or a change that begins before the one before it has ended.
    """

    initial: float
    changes: tuple[SpeedChange, ...]
    limits: MotionLimits
    following_error_max: float | None = None
    trajectories: tuple[Trajectory, ...] = field(init=False, repr=False, compare=False)
    _starts: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.changes:
            raise InvalidInput("a ramped velocity mode needs at least one speed change")
        planned: list[Trajectory] = []
        speed, free_from = self.initial, 0.0
        for c in self.changes:
            if not (math.isfinite(c.start_s) and c.start_s >= 0.0):
                raise InvalidInput(f"a speed change must start at a time >= 0 s, got {c.start_s!r}")
            if c.start_s < free_from:
                raise InvalidInput(
                    f"the speed change at {c.start_s:g} s begins before the one before it ends "
                    f"at {free_from:g} s (a_max {self.limits.a_max * RPM_PER_RAD_S:g} r/min/s)"
                )
            tr = plan_speed_change(speed, c.speed, self.limits)
            planned.append(tr)
            speed, free_from = c.speed, c.start_s + tr.duration
        object.__setattr__(self, "trajectories", tuple(planned))
        object.__setattr__(self, "_starts", tuple(c.start_s for c in self.changes))

    def ends_s(self) -> tuple[float, ...]:
        """When each change reaches its speed, s after the loop starts."""
        return tuple(s + tr.duration for s, tr in zip(self._starts, self.trajectories, strict=True))

    def reference(self, t: float) -> MotionState:
        """The planned speed (v, rad/s) and acceleration (a, rad/s^2) at ``t``, s; p is the
        angle since the change began, rad."""
        i = bisect_right(self._starts, t) - 1
        if i < 0:
            return MotionState(0.0, self.initial, 0.0)
        return self.trajectories[i].at(t - self._starts[i])

    def check(self, motor: MotorParams, i_max: float, u_dc: float, speed_max: float) -> None:
        """Refuse changes the motor cannot make (``check_limits``: speed, current, voltage).

        Raises
        ------
        InvalidInput
            One line naming the limit and both numbers.
        """
        check_limits(self.limits, motor, i_max, u_dc, speed_max, "the speed change")

    def controller(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
    ) -> DriveController:
        """The scheme's speed loop at full reference weight (``velocity_controller``)."""
        return velocity_controller(
            motor, encoder, inverter, config, T_s, self.following_error_max, ramped=True
        )

    def setpoints(self, controller: DriveController) -> Callable[[float], Setpoint]:
        """Speed setpoints of the planned ramps: as reference, the speed the loop's estimate
        reads when the shaft follows the plan (v less the estimator's lag times a,
        ``estimate_lag_s``); as torque, J a + B v of the controller's model ``torque_lag_s``
        ahead. ADRC's ESO estimates the friction with the load (eq. 4): J a alone there, as
        for a position move (``PositionMove.setpoints``)."""
        ref = self.reference
        lag, lead = estimate_lag_s(controller), torque_lag_s(controller)
        motor = controller.motor
        J = motor.J
        B = 0.0 if controller.config.scheme is Scheme.IMPROVED else motor.B
        speed = SetpointKind.SPEED

        def at(t: float) -> Setpoint:
            _, v, a = ref(t)
            _, v_ahead, a_ahead = ref(t + lead)
            return _new_tuple(Setpoint, (speed, v - lag * a, J * a_ahead + B * v_ahead, 0.0, a))

        return at
