"""The position loop: a P loop on the multi-turn shaft angle over the scheme's speed loop.

An ``OuterLoop`` on position setpoints that composes either speed loop (PI or ADRC): the
speed reference is the setpoint's speed feedforward plus k_p times the position error, the
setpoint's torque (J a + B w of a trajectory) goes on as the speed loop's feedforward. The
angle is an unwrapped integer count, and a following error beyond the limit latches.
docs/control.md, "Position loop".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from can_protocol.errors import InvalidInput
from drive.control.controller import (
    ControllerConfig,
    DriveController,
    Scheme,
    resolve,
    scheme_speed_loop,
)
from drive.control.outer_loop import OuterCommand, OuterLoop, speed_loop_of
from drive.control.params import RPM_PER_RAD_S, EncoderParams, InverterParams, MotorParams
from drive.control.rules import position_gain
from drive.control.setpoint import Setpoint, SetpointKind
from drive.control.speed_control import AdrcSpeedController
from drive.control.trajectory import MotionLimits, Trajectory, plan_move

TWO_PI = 2.0 * math.pi
_new_tuple = tuple.__new__

FOLLOWING_ERROR = "FOLLOWING_ERROR"
"""The name of the host-side fault a following error beyond the limit latches
(docs/faults.md)."""

FOLLOWING_ERROR_DEFAULT = 0.25 * TWO_PI
"""The following-error limit of a move unless told otherwise, rad (a quarter turn)."""

SPEED_HEADROOM = 1.25
"""The position loop's speed reference limit over the move's v_max: room for the correction
on top of the feedforward, never far beyond what the move was checked for."""


@dataclass(frozen=True)
class PositionTuning:
    """The position loop's gain and limits.

    Parameters
    ----------
    k_p : float
        Speed reference per rad of position error, 1/s (``rules.position_gain``).
    following_error_max : float
        Largest |reference - position| before the loop latches ``FOLLOWING_ERROR``, rad.
    speed_max : float
        Limit of the speed reference the loop gives its speed loop, rad/s.
    """

    k_p: float
    following_error_max: float
    speed_max: float

    def __post_init__(self) -> None:
        for name in ("k_p", "following_error_max", "speed_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise InvalidInput(
                    f"position tuning {name} must be a positive number, got {value!r}"
                )


def speed_bandwidth(config: ControllerConfig, motor: MotorParams) -> float:
    """The speed loop's bandwidth alpha_s of a resolved configuration, rad/s: the rules'
    (rule-based), ADRC's kp, or the PI's double pole kp k_t / (2 J) (kp in A per r/min)."""
    if config.rule is not None and config.rule.speed is not None:
        return config.rule.speed
    if config.scheme is Scheme.IMPROVED:
        return config.adrc.kp
    return config.pi.kp * RPM_PER_RAD_S * motor.k_t / (2.0 * motor.J)


class PositionLoop:
    """P position loop with speed and torque feedforward over a speed loop.

    The position is counted from the encoder count of the first period after ``reset``
    (position 0 there), unwrapped across turns as an integer: its resolution is one count at
    any number of turns.

    Parameters
    ----------
    speed_loop : OuterLoop
        The speed loop it commands (speed setpoints).
    counts_per_rev : int
        Encoder counts of a mechanical turn.
    tuning : PositionTuning
        Gain and limits.

    Attributes
    ----------
    count : int
        The unwrapped count since the start, counts.
    error : float
        The last period's following error, reference - position, rad.
    fault : str or None
        Why the loop latched ``FOLLOWING_ERROR``; None while it has not.
    """

    kind = SetpointKind.POSITION

    def __init__(self, speed_loop: OuterLoop, counts_per_rev: int, tuning: PositionTuning) -> None:
        self.speed_loop = speed_loop
        self.tuning = tuning
        self._n = counts_per_rev
        self._half = counts_per_rev // 2
        self._q = TWO_PI / counts_per_rev
        self._inv_q = counts_per_rev / TWO_PI
        self._raw: int | None = None
        self.count = 0
        self.error = 0.0
        self.fault: str | None = None

    @property
    def theta_m(self) -> float:
        """The multi-turn shaft angle from the start, rad."""
        return self.count * self._q

    def reset(self, w_m: float, i_q: float = 0.0) -> None:
        """Start the speed loop bumplessly; the position counts from the next period's count."""
        self.speed_loop.reset(w_m, i_q)
        self._raw = None
        self.count = 0
        self.error = 0.0
        self.fault = None

    def _count(self, theta_m: float) -> tuple[int, int]:
        """The raw count of the encoder's angle within a turn and the unwrapped count."""
        raw = round(theta_m * self._inv_q)  # theta_m is count * 2 pi / N: exact back
        if self._raw is None:
            return raw, 0
        # The shortest way from the last count: less than half a turn a period.
        step = (raw - self._raw + self._half) % self._n - self._half
        return raw, self.count + step

    def _speed_setpoint(self, setpoint: Setpoint, count: int) -> Setpoint:
        w = setpoint.w_m + self.tuning.k_p * (setpoint.theta_m - count * self._q)
        lim = self.tuning.speed_max
        w = lim if w > lim else -lim if w < -lim else w
        return _new_tuple(Setpoint, (SetpointKind.SPEED, w, setpoint.tau, 0.0, setpoint.a_m))

    def compute(self, setpoint: Setpoint, theta_m: float, w_m: float) -> OuterCommand:
        """The speed loop's i_q reference for the speed this position error asks for."""
        _, count = self._count(theta_m)
        return self.speed_loop.compute(self._speed_setpoint(setpoint, count), theta_m, w_m)

    def update(
        self,
        setpoint: Setpoint,
        theta_m: float,
        w_m: float,
        cmd: OuterCommand,
        i_q_applied: float,
        i_q: float,
    ) -> None:
        """Advance the speed loop and the count; latch a following error beyond the limit."""
        raw, count = self._count(theta_m)
        self.speed_loop.update(
            self._speed_setpoint(setpoint, count), theta_m, w_m, cmd, i_q_applied, i_q
        )
        self._raw = raw
        self.count = count
        e = self.error = setpoint.theta_m - count * self._q
        lim = self.tuning.following_error_max
        if self.fault is None and abs(e) > lim:
            self.fault = (
                f"{FOLLOWING_ERROR}: following error {e / TWO_PI:.4g} turn beyond the limit "
                f"of {lim / TWO_PI:.4g} turn"
            )


def position_controller(
    motor: MotorParams,
    encoder: EncoderParams,
    inverter: InverterParams,
    config: ControllerConfig,
    T_s: float,
    following_error_max: float,
    speed_max: float,
    speed_loop: Callable[[MotorParams, ControllerConfig, float], OuterLoop] = scheme_speed_loop,
) -> DriveController:
    """A controller in position mode: the position loop, its gain from the position rule over
    the scheme's speed loop (as ``config`` tunes it for the motor and the rate), or over
    another ``speed_loop`` built from the motor, the resolved configuration and T_s.

    Raises
    ------
    drive.control.rules.TuningError
        The rate does not resolve the motor, or a bandwidth exceeds what it supports.
    """
    resolved = resolve(config, motor, encoder, T_s)
    # The PI's reference weighting (kr < kp) softens a speed step; under a position loop it
    # only lags the correction the loop asks for: full weight.
    resolved = replace(resolved, pi=replace(resolved.pi, kr=None))
    tuning = PositionTuning(
        k_p=position_gain(speed_bandwidth(resolved, motor)),
        following_error_max=following_error_max,
        speed_max=speed_max,
    )
    loop = PositionLoop(speed_loop(motor, resolved, T_s), encoder.counts_per_rev, tuning)
    return DriveController(motor, encoder, inverter, config, T_s, outer_loop=loop)


def torque_lag_s(controller: DriveController) -> float:
    """How long the torque lags a ramp of its reference, s: d + 1 / g periods of the current
    loop and (1 - alpha) / alpha of the reference filter.

    The loop corrects the share g (``DeadbeatCurrentController.gain``, 1 deadbeat) of the
    predicted error a period, d periods after the sample (i(k+1+d) = (1 - g) i(k+d) +
    g i*(k)), and the filter moves the share alpha (``DriveController.ref_alpha``) to its new
    input; the ramp lags of these discrete systems are half a period each shorter than their
    continuous time constants (d + 1 + 1 / (alpha_c T_s) and 1 / (w_f T_s) periods) say: a
    period in all, 0.5 ms at 2 kHz.

    A drive placement's outer loop (``config.board``): the board's lag, its next period (the
    setpoint applied there) and half the setpoint period (the setpoint held over it).
    """
    board = controller.config.board
    if board is not None:
        return board.torque_lag_s + board.T_s + 0.5 * controller.T_s
    d = controller.config.delay_mode.delay_periods
    alpha = controller.ref_alpha
    return (d + 1.0 / controller.current.gain + (1.0 - alpha) / alpha) * controller.T_s


def estimate_lag_s(controller: DriveController) -> float:
    """How far the speed estimate lags a speed ramp, s: 2 / w_b - 1.5 T_s.

    The estimator's steady ramp error: its angle error settles at e = a / w_b^2 (the speed
    state then rises a T_s a period) and its angle steps T_s (w_hat + 2 w_b e) to the true
    one's T_s w + a T_s^2 / 2, so w_hat lags w by a (2 / w_b - T_s / 2) before the update and
    a (2 / w_b - 1.5 T_s) after it, as ``step`` returns it (``SpeedEstimator``, forward Euler).
    """
    return 2.0 / controller.config.estimator.bandwidth - 1.5 * controller.T_s


def eso_lag_s(controller: DriveController) -> float | None:
    """How far the position loop's ADRC ESO lags a disturbance ramp, s: 2 / w0 (its
    f_hat(s) / f(s) is 1 - 2 s / w0 + ...); None for a speed loop without one."""
    speed = speed_loop_of(controller.outer_loop)
    return 2.0 / speed.tuning.w0 if isinstance(speed, AdrcSpeedController) else None


def position_setpoints(
    trajectory: Trajectory,
    motor: MotorParams,
    start_s: float = 0.0,
    lead_s: float = 0.0,
    estimate_lag_s: float = 0.0,
    observer_lag_s: float | None = None,
) -> Callable[[float], Setpoint]:
    """Position setpoints over time from a trajectory that starts at ``start_s`` (s).

    The reference angle; as speed feedforward, the speed the loop's estimate reads when the
    shaft follows the trajectory (the speed v less ``estimate_lag_s`` times the acceleration:
    the type-2 estimator's lag under a ramp, ``estimate_lag_s``); as torque, J a + B v of the
    controller's motor model ``lead_s`` (s) ahead, so that it arrives when the trajectory
    needs it (``torque_lag_s``).

    With ``observer_lag_s`` (s), a speed loop whose disturbance observer (ADRC's ESO) lags
    by that much (``eso_lag_s``): the observer takes B w for its own, so only what it has not
    yet reached the current with goes forward, its change over the lag and over the torque's
    lead (the estimate goes through the same current loop), B a (observer_lag_s + lead_s);
    and it reads the lagging speed estimate against
    the current that flows, so that it takes the acceleration's change over
    ``estimate_lag_s`` for a disturbance, -(a(t) - a(t - estimate_lag_s)) seen
    ``observer_lag_s`` late, which the torque takes back (docs/control.md, "Position loop").
    """
    at = trajectory.at
    J, B = motor.J, motor.B
    position = SetpointKind.POSITION

    def setpoint(t: float) -> Setpoint:
        p, v, a = at(t - start_s)
        _, v_ahead, a_ahead = at(t - start_s + lead_s)
        if observer_lag_s is None:
            tau = J * a_ahead + B * v_ahead
        else:
            a_seen = at(t - start_s - observer_lag_s).a
            a_late = at(t - start_s - observer_lag_s - estimate_lag_s).a
            tau = J * (a_ahead - a_seen + a_late) + B * (observer_lag_s + lead_s) * a_ahead
        return _new_tuple(Setpoint, (position, v - estimate_lag_s * a, tau, p, a))

    return setpoint


@dataclass(frozen=True)
class PositionMove:
    """A rest-to-rest move of the shaft, planned from its limits.

    Parameters
    ----------
    distance : float
        How far the shaft turns from where the loop starts, rad (signed, multi-turn).
    limits : MotionLimits
        The trajectory's speed, acceleration and jerk limits.
    start_s : float
        When the move begins after the loop starts, s (the shaft held at 0 until then).
    following_error_max : float
        The following-error limit, rad.
    """

    distance: float
    limits: MotionLimits
    start_s: float = 0.0
    following_error_max: float = FOLLOWING_ERROR_DEFAULT

    def trajectory(self) -> Trajectory:
        """The planned reference, from 0 to ``distance``.

        Raises
        ------
        InvalidInput
            A distance that is not finite, or a limit that is not a positive number.
        """
        return plan_move(0.0, self.distance, self.limits)

    @property
    def end_s(self) -> float:
        """When the reference arrives, s after the loop starts."""
        return self.start_s + self.trajectory().duration

    def controller(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
    ) -> DriveController:
        """The controller that makes the move (``position_controller``)."""
        return position_controller(
            motor,
            encoder,
            inverter,
            config,
            T_s,
            self.following_error_max,
            SPEED_HEADROOM * self.limits.v_max,
        )

    def setpoints(self, controller: DriveController) -> Callable[[float], Setpoint]:
        """The move's setpoints over the loop's time for a controller of ``controller``
        (``position_setpoints``, its torque ``torque_lag_s`` ahead)."""
        return position_setpoints(
            self.trajectory(),
            controller.motor,
            self.start_s,
            torque_lag_s(controller),
            estimate_lag_s(controller),
            # ADRC's ESO estimates the friction with the load (eq. 4): fed forward as well,
            # it would be counted twice, a steady speed error of B w / (J kp); only its
            # change over the ESO's lag is not in f_hat yet.
            eso_lag_s(controller),
        )


def check_move(
    move: PositionMove, motor: MotorParams, i_max: float, u_dc: float, speed_max: float
) -> None:
    """Refuse a move the motor cannot make (``check_limits`` of its limits).

    Raises
    ------
    InvalidInput
        One line naming the limit and both numbers.
    """
    check_limits(move.limits, motor, i_max, u_dc, speed_max, "the move")


def check_limits(
    lim: MotionLimits,
    motor: MotorParams,
    i_max: float,
    u_dc: float,
    speed_max: float,
    what: str,
) -> None:
    """Refuse limits the motor cannot keep to: v_max beyond ``speed_max`` (rad/s), the
    current of the feedforward at a_max and v_max, (J a + B v) / k_t, beyond ``i_max`` (A),
    or the voltage at v_max with that current, |(-w_e L_q i, R i + w_e psi_f)|, beyond what
    ``u_dc`` (V) gives (u_dc / sqrt 3); ``what`` names them in the message (a move, a speed
    change).

    Raises
    ------
    InvalidInput
        One line naming the limit and both numbers.
    """
    rpm = RPM_PER_RAD_S
    if lim.v_max > speed_max:
        raise InvalidInput(
            f"{what}'s v_max {lim.v_max * rpm:g} r/min is beyond the motor's "
            f"{speed_max * rpm:g} r/min"
        )
    i = (motor.J * lim.a_max + motor.B * lim.v_max) / motor.k_t
    if i > i_max:
        raise InvalidInput(
            f"{what} needs {i:.4g} A at a_max {lim.a_max * rpm:g} r/min/s (J a + B v over "
            f"k_t), beyond the current limit of {i_max:g} A"
        )
    w_e = motor.p * lim.v_max
    u = math.hypot(w_e * motor.L_q * i, motor.R * i + w_e * motor.psi_f)
    u_max = u_dc / math.sqrt(3.0)
    if u > u_max:
        raise InvalidInput(
            f"{what} needs {u:.4g} V at v_max {lim.v_max * rpm:g} r/min, beyond the "
            f"{u_max:.4g} V the {u_dc:g} V DC link gives"
        )
