"""Mode commands: pure builders, checked on construction, apart from any transport.

``make_torque``, ``make_velocity`` and ``make_move`` give frozen commands in SI units;
``mode_source`` turns one into the ``SetpointSource`` a host switches to, from the shaft's
present speed (a velocity ramp starts there). docs/api.md, "Commands".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from can_protocol.errors import InvalidInput
from drive.control import (
    FOLLOWING_ERROR_DEFAULT,
    MotionLimits,
    PositionMove,
    SetpointSource,
    SpeedChange,
    SpeedRamps,
    TorqueProfile,
    Trajectory,
    plan_move,
    plan_speed_change,
    rpm_to_rad_s,
)

TWO_PI = 2.0 * math.pi

DEFAULT_ACCEL_RPM_S = 1000.0
"""A velocity command's ramp unless told otherwise, r/min/s."""


def _finite(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidInput(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _positive(name: str, value: float, inf_ok: bool = False) -> float:
    if inf_ok and value == math.inf:
        return math.inf
    if not _finite(name, value) > 0.0:
        raise InvalidInput(f"{name} must be positive, got {value!r}")
    return float(value)


def _one_of(what: str, a: float | None, b: float | None, a_name: str, b_name: str) -> float:
    """The one of two spellings of a quantity that was given (the second in SI, the first not)."""
    if (a is None) == (b is None):
        raise InvalidInput(f"{what}: give exactly one of {a_name}, {b_name}")
    return _finite(a_name, a) if a is not None else _finite(b_name, b)  # type: ignore[arg-type]


@dataclass(frozen=True)
class TorqueCommand:
    """Torque mode: hold a shaft torque, N m (through k_t, within the current limit)."""

    tau: float


@dataclass(frozen=True)
class VelocityCommand:
    """Velocity mode: ramp from the present speed to ``w_m`` (rad/s) with acceleration
    ``a_max`` (rad/s^2) and jerk ``j_max`` (rad/s^3, ``inf``: a linear ramp), then hold it."""

    w_m: float
    a_max: float
    j_max: float = math.inf


@dataclass(frozen=True)
class MoveCommand:
    """Position mode: move the shaft ``distance`` (rad, signed, multi-turn) from where it is,
    within ``limits``; a following error beyond ``following_error_max`` (rad) latches
    ``FOLLOWING_ERROR``."""

    distance: float
    limits: MotionLimits
    following_error_max: float = FOLLOWING_ERROR_DEFAULT


ModeCommand = TorqueCommand | VelocityCommand | MoveCommand
"""Any of the three modes' commands."""


def make_torque(torque_nm: float) -> TorqueCommand:
    """A torque command, N m.

    Raises
    ------
    InvalidInput
        Not a finite number.
    """
    return TorqueCommand(_finite("torque_nm", torque_nm))


def make_velocity(
    speed_rpm: float | None = None,
    *,
    rad_s: float | None = None,
    accel_rpm_s: float | None = None,
    accel_rad_s2: float | None = None,
    jerk_rad_s3: float = math.inf,
) -> VelocityCommand:
    """A velocity command: the speed in r/min or rad/s, its ramp in r/min/s or rad/s^2
    (``DEFAULT_ACCEL_RPM_S`` unless given), its jerk limit in rad/s^3 (``inf``: none).

    Raises
    ------
    InvalidInput
        Neither or both spellings of the speed or the ramp, a number not finite, a limit not
        positive.
    """
    w_m = _one_of("velocity", speed_rpm, rad_s, "speed_rpm", "rad_s")
    if speed_rpm is not None:
        w_m = rpm_to_rad_s(w_m)
    if accel_rpm_s is None and accel_rad_s2 is None:
        accel_rpm_s = DEFAULT_ACCEL_RPM_S
    a = _one_of("velocity ramp", accel_rpm_s, accel_rad_s2, "accel_rpm_s", "accel_rad_s2")
    a = _positive("the ramp", rpm_to_rad_s(a) if accel_rpm_s is not None else a)
    return VelocityCommand(w_m, a, _positive("jerk_rad_s3", jerk_rad_s3, inf_ok=True))


def make_move(
    turns: float | None = None,
    *,
    rad: float | None = None,
    v_max_rpm: float,
    a_max_rpm_s: float,
    j_max_rpm_s2: float = math.inf,
    following_error_turn: float = FOLLOWING_ERROR_DEFAULT / TWO_PI,
) -> MoveCommand:
    """A position move from where the shaft is: the distance in turns or rad; the limits in
    r/min, r/min/s and r/min/s^2 (``inf``: a trapezoid); the following-error limit in turns.

    Raises
    ------
    InvalidInput
        Neither or both spellings of the distance, a number not finite, a limit not positive.
    """
    distance = _one_of("move", turns, rad, "turns", "rad")
    if turns is not None:
        distance *= TWO_PI
    limits = MotionLimits(
        rpm_to_rad_s(_positive("v_max_rpm", v_max_rpm)),
        rpm_to_rad_s(_positive("a_max_rpm_s", a_max_rpm_s)),
        rpm_to_rad_s(_positive("j_max_rpm_s2", j_max_rpm_s2, inf_ok=True)),
    )
    return MoveCommand(
        distance, limits, TWO_PI * _positive("following_error_turn", following_error_turn)
    )


@dataclass(frozen=True)
class MoveFromMotion(PositionMove):
    """A position move entered while the shaft turns at ``w_0`` (rad/s): the reference starts
    at the present angle and speed, brakes to rest within the move's limits, then makes the
    move from where it stopped; from rest, the move alone."""

    w_0: float = 0.0

    def trajectory(self) -> Trajectory:
        """Braking from ``w_0`` to rest, then the move.

        Raises
        ------
        InvalidInput
            ``w_0`` beyond the move's v_max (as ``plan_speed_change`` refuses it).
        """
        brake = plan_speed_change(self.w_0, 0.0, self.limits)
        move = plan_move(brake.end.p, brake.end.p + self.distance, self.limits)
        if brake.duration == 0.0:
            return move
        return Trajectory(
            brake.times + tuple(brake.duration + t for t in move.times),
            brake.states + move.states,
            brake.jerks + move.jerks,
            move.end,
            brake.duration + move.duration,
        )


def mode_source(command: ModeCommand, w_m: float) -> SetpointSource:
    """The mode a host switches to for ``command``, the shaft turning at ``w_m`` (rad/s): a
    velocity ramp and a move's reference start at that speed.

    Raises
    ------
    InvalidInput
        A move while the shaft turns faster than its v_max.
    """
    if isinstance(command, TorqueCommand):
        tau = command.tau
        return TorqueProfile(lambda t: tau)
    if isinstance(command, VelocityCommand):
        # Velocity mode's own ramp: J a + B w and the planned acceleration fed forward.
        v_max = max(abs(w_m), abs(command.w_m))
        limits = MotionLimits(v_max, command.a_max, command.j_max)
        return SpeedRamps(w_m, (SpeedChange(0.0, command.w_m),), limits)
    fe_max = command.following_error_max
    source = MoveFromMotion(command.distance, command.limits, 0.0, fe_max, w_m)
    source.trajectory()  # refused now if it cannot be planned
    return source
