"""Tuning rules: every gain of both schemes from the motor, the encoder and the control rate.

Each loop is parametrised by one bandwidth (motulator's and Harnefors' bandwidth design), the
gains follow from the bandwidth and the model, and the bandwidths from one another, fastest
inside. The rules, their equations and the reason for every ratio are in docs/tuning.md
("The rules"); the names of the constants below are the rules' names there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from can_protocol.errors import InvalidInput
from drive.control.params import RPM_PER_RAD_S, EncoderParams, InverterParams, MotorParams
from drive.control.speed_design import Chain, robust_pi
from drive.control.tuning import (
    AdrcSpeedTuning,
    Bandwidths,
    CurrentLoopTuning,
    CurrentObserverTuning,
    PiSpeedTuning,
    SpeedEstimatorTuning,
)

RESOLVE_RT_OVER_L = 0.5
"""Largest R T_s / L the rules accept (resolve rule)."""
COUPLING_DAMPING = 0.3
"""Smallest damping ratio of the electromechanical mode the coupling rule accepts."""
CURRENT_PER_RATE = 0.3
"""alpha_c T_s of the current rule."""
CURRENT_MAX_PER_RATE = 1.0
"""Largest alpha_c T_s accepted (error pole exp(-1) = 0.37; plant L down to 0.39x the model's)."""
OBSERVER_FLOOR_PER_RATE = 0.12
"""Floor of the current observer's w_c0, times 1 / T_s."""
OBSERVER_CEILING_PER_RATE = 0.25
"""Ceiling of w_c0, times 1 / T_s: the Euler double pole 1 - w_c0 T_s stays >= 0.75."""
ESTIMATOR_COUNT_BUDGET = 0.77
"""w_b q of the estimator rule, rad/s: its answer to one count of angle error (7.4 r/min)."""
ESTIMATOR_MAX_PER_RATE = 0.5
"""Largest w_b T_s accepted (Euler double pole 1 - w_b T_s >= 0.5)."""
SPEED_PER_CURRENT = 1.0 / 9.0
"""alpha_s / alpha_c: the speed loop sees the current loop as a gain of one."""
SPEED_PER_ESTIMATOR = 1.0 / 6.0
"""alpha_s / w_b_max: the speed loop sees the estimator's lag as small."""
ESTIMATOR_PER_SPEED = 9.0
"""Smallest w_b / alpha_s the noise budget may bring the estimator down to (an ESO at 5 kp
stays below 0.75 w_b with a margin of 1.35)."""
NOISE_BUDGET_PER_I_MAX = 0.05
"""Current the proportional path may answer one count of angle error with, times i_max."""
SPEED_MAX_PER_CURRENT = 0.25
"""Largest alpha_s / alpha_c accepted."""
ADRC_KP_PER_SPEED = 1.0
"""ADRC kp / alpha_s: the closed-loop pole of eq. 8 with an exact b0 at alpha_s."""
ESO_PER_KP = 5.0
"""w0 / kp of the ADRC rule."""
ESO_MAX_PER_ESTIMATOR = 0.75
"""Largest w0 / w_b accepted: an ESO faster than its speed measurement is unstable."""
FIELD_WEAKENING_PER_CURRENT = 1.0 / 15.0
"""Field-weakening loop bandwidth / alpha_c (200 rad/s at 10 kHz)."""
FILTER_PER_SPEED_LOOP = 2.0
"""Reference filter w_f over the fastest pole the speed loop places (w0, or 2 alpha_s for PI)."""
SPEED_PER_DELAY = 1.0 / 6.0
"""alpha_s T_d of the outer-loop rule: the speed loop's bandwidth times the delay it sees. The
host placement's rules give 0.16 at 10 kHz (alpha_c / 9 over a deadbeat loop's 1 / alpha_c +
1.5 T_s); a PI's crossover near 2 alpha_s then keeps a phase margin of 57 degrees against the
delay alone. The estimator and the reference filter lag on top of it (in the host placement at
10 kHz 21 and 10 degrees at the 430 rad/s crossover: 33 degrees measured, docs/control.md
"Stability margins")."""
SPEED_MAX_PER_DELAY = 0.4
"""Largest alpha_s T_d accepted (a PI's phase margin 30 degrees)."""
ESO_PER_DELAY = 0.8
"""Largest w0 T_d of the outer-loop rule: the ESO's bandwidth times the delay it sees (the
host placement's rules give 0.72-0.8 at 10 kHz)."""
BOARD_DELAY_PERIODS = 1.5
"""The board's computation delay, in its periods T_s: a sample's voltage is applied over the
next period but one, centred 1.5 T_s after it."""
SETPOINT_DELAY_PERIODS = 1.5
"""The setpoint's delay, in host periods T_o: the Feedback is sampled, the host computes and
the board applies the setpoint at its next period (up to T_o on a real bus), and holds it for
T_o (half of it on average)."""
POSITION_PER_SPEED = 0.5
"""k_p / alpha_s of the position rule: over a speed loop seen as a lag 1 / alpha_s, the P loop's
error poles s^2 + alpha_s s + alpha_s k_p = 0 at a damping ratio of 1 / sqrt 2 (0.25 would be
critical damping, twice as slow to take back what the feedforward leaves)."""


J_BAND_REFERENCE_PER_KP = 0.9
"""kr / kp of the J-band rule's PI. Its integral is slow (its zero far below the crossover), so
the share of a step the reference's proportional path leaves to it is small: 0.5 (the bandwidth
rule's) settles a 200 r/min step in 0.19 s at 10 kHz, 0.9 in 0.066 s, 1.0 overshoots 12 r/min
(the zero)."""


DEAD_TIME_BAND_MIN = 0.1
"""Narrowest dead-time band of the dead-time rule, A: the simulated inverter's own fade near zero
current (snubber and device capacitances), where the rule's band is narrower (Table 1's motor)."""
DEAD_TIME_BAND_PER_STEP = 1.0
"""Dead-time band over the current one period of the whole dead-time error moves (dead-time
rule): where the error's sign is uncertain and where its compensation's gain stays at most the
deadbeat loop's L / T_s."""


def dead_time_band(motor: MotorParams, inverter: InverterParams, T_s: float) -> float:
    """The dead-time rule: the phase current below which the compensation fades out, A.

    ``max(DEAD_TIME_BAND_MIN, DEAD_TIME_BAND_PER_STEP du b)`` with du = u_dc t_dead / T_s the
    error's mean voltage and b = (1 - exp(-R T_s / L)) / R the zero-order-hold gain of the
    winding: du b, about u_dc t_dead / L, is the current one dead interval per period moves
    (docs/control.md, "Dead-time compensation"). 0.1 A without dead time.
    """
    lmin = min(motor.L_d, motor.L_q)
    b = -math.expm1(-motor.R * T_s / lmin) / motor.R
    du = inverter.u_dc * inverter.t_dead / T_s
    return max(DEAD_TIME_BAND_MIN, DEAD_TIME_BAND_PER_STEP * du * b)


@dataclass(frozen=True)
class BoardLoop:
    """The board's current loop an outer loop runs over in the drive placement.

    Attributes
    ----------
    bandwidth : float or None
        Its closed-loop bandwidth alpha_c, rad/s (a first-order lag); None: deadbeat, a
        period's delay (alpha_c = 1 / T_s).
    T_s : float
        Its period, s.
    torque_lag_s : float
        How long its torque lags a ramp of its reference, s (``torque_lag_s`` of the board's
        controller), for the outer loop's torque feedforward.
    """

    bandwidth: float | None
    T_s: float
    torque_lag_s: float = 0.0

    @property
    def alpha_c(self) -> float:
        """The bandwidth, rad/s (1 / T_s for a deadbeat loop)."""
        return 1.0 / self.T_s if self.bandwidth is None else self.bandwidth


def outer_delay(board: BoardLoop, T_o: float) -> float:
    """T_d, s: the delay a drive placement's outer loop at period ``T_o`` sees, from its
    setpoint to the current: the board's current loop as a lag of its bandwidth, the board's
    computation delay and the setpoint's transport and hold (docs/control.md, "The outer loop
    at its own rate")."""
    return 1.0 / board.alpha_c + BOARD_DELAY_PERIODS * board.T_s + SETPOINT_DELAY_PERIODS * T_o


class TuningError(InvalidInput):
    """A bandwidth or a motor the rules cannot accept; the message is one line."""


@dataclass(frozen=True)
class Design:
    """Every tuning the rules produce, with the bandwidths they started from.

    Attributes
    ----------
    bandwidths : Bandwidths
        Every bandwidth, rad/s, none left to choose.
    pi, adrc, current_observer, estimator, current
        The controllers' tunings.
    """

    bandwidths: Bandwidths
    pi: PiSpeedTuning
    adrc: AdrcSpeedTuning
    current_observer: CurrentObserverTuning
    estimator: SpeedEstimatorTuning
    current: CurrentLoopTuning


def min_rate_hz(motor: MotorParams) -> float:
    """The lowest control rate the resolve rule accepts for a motor, Hz."""
    return motor.R / (RESOLVE_RT_OVER_L * min(motor.L_d, motor.L_q))


def check_rate(motor: MotorParams, T_s: float) -> None:
    """Refuse a rate that does not resolve the motor's electrical time constant.

    Raises
    ------
    TuningError
        One line with the rule and the lowest rate that would do.
    """
    lmin = min(motor.L_d, motor.L_q)
    if motor.R * T_s / lmin > RESOLVE_RT_OVER_L:
        tau_ms = 1e3 * lmin / motor.R
        raise TuningError(
            f"a control rate of {1.0 / T_s:.0f} Hz does not resolve the motor's electrical time "
            f"constant L/R = {tau_ms:.3g} ms: the rules need T_s <= L/(2 R), a rate of at least "
            f"{math.ceil(min_rate_hz(motor))} Hz"
        )


def current_stiffness(motor: MotorParams, T_s: float, alpha_c: float) -> float:
    """R_v = g / b, V/A: the voltage the rule-based current loop answers a current error with.

    g = 1 - exp(-alpha_c T_s) is the share of the error corrected per period and
    b = (1 - exp(-R T_s / L)) / R the exact zero-order-hold gain of the R-L circuit; a
    voltage disturbance d leaves a steady current error d / R_v (docs/tuning.md).
    """
    lmin = min(motor.L_d, motor.L_q)
    b = -math.expm1(-motor.R * T_s / lmin) / motor.R
    return -math.expm1(-alpha_c * T_s) / b


def coupling_damping(motor: MotorParams, T_s: float, alpha_c: float) -> float:
    """Damping ratio of the electromechanical mode under the current loop (coupling rule).

    Where the speed estimate is too slow to follow the mode, the back-EMF k_e w acts on a
    current loop that looks like a resistance R_v: s^2 + (R_v / L) s + k_t k_e / (J L) = 0.
    """
    k_e = motor.p * motor.psi_f
    return current_stiffness(motor, T_s, alpha_c) / (
        2.0 * math.sqrt(motor.k_t * k_e * min(motor.L_d, motor.L_q) / motor.J)
    )


def check_coupling(motor: MotorParams, T_s: float, alpha_c: float) -> None:
    """Refuse a rate whose current loop cannot damp the motor's electromechanical mode.

    Raises
    ------
    TuningError
        One line with the damping, the rule and the lowest rate at the rule's alpha_c.
    """
    zeta = coupling_damping(motor, T_s, alpha_c)
    if zeta >= COUPLING_DAMPING:
        return
    # The rule's R_v at T_s: g R / (1 - exp(-R T_s / L)) >= R_min, solved for T_s.
    lmin = min(motor.L_d, motor.L_q)
    r_min = current_stiffness(motor, T_s, alpha_c) * COUPLING_DAMPING / zeta
    g = -math.expm1(-CURRENT_PER_RATE)
    t_max = -lmin / motor.R * math.log1p(-g * motor.R / r_min)
    w_em = math.sqrt(motor.k_t * motor.p * motor.psi_f / (motor.J * lmin))
    raise TuningError(
        f"a control rate of {1.0 / T_s:.0f} Hz cannot damp the motor's electromechanical mode "
        f"(sqrt(k_t k_e / (J L)) = {w_em:.4g} rad/s): the current loop's stiffness "
        f"{current_stiffness(motor, T_s, alpha_c):.3g} V/A gives it a damping ratio of "
        f"{zeta:.2f}; the rules need at least {COUPLING_DAMPING:g}, a rate of at least "
        f"{math.ceil(1.0 / t_max)} Hz"
    )


PAPER_MOTOR_TOLERANCE = 2.0
"""How far (a ratio) a motor may be from Table 1's for the paper's printed gains to be used."""


def check_paper_motor(motor: MotorParams) -> None:
    """Refuse the paper's printed gains on a motor far from Table 1's.

    Raises
    ------
    TuningError
        One line naming the parameter furthest off.
    """
    ref = MotorParams()
    pairs = {
        "R": (motor.R, ref.R),
        "L": (motor.L, ref.L),
        "psi_f": (motor.psi_f, ref.psi_f),
        "J": (motor.J, ref.J),
        "pole pairs": (motor.p, ref.p),
    }
    name, ratio = max(((k, max(a / b, b / a)) for k, (a, b) in pairs.items()), key=lambda kv: kv[1])
    if ratio > PAPER_MOTOR_TOLERANCE:
        raise TuningError(
            f"the paper's printed gains are for Table 1's motor; this one's {name} is "
            f"{ratio:.3g}x off (at most {PAPER_MOTOR_TOLERANCE:g}x): use baseline or improved, "
            "whose gains follow the motor"
        )


def position_gain(alpha_s: float) -> float:
    """k_p of the position rule, 1/s: the speed reference per rad of position error, from the
    speed loop's bandwidth alpha_s (rad/s)."""
    return POSITION_PER_SPEED * alpha_s


def _pick(name: str, given: float | None, rule: float, ceiling: float, what: str) -> float:
    if given is None:
        return min(rule, ceiling)
    if given > ceiling:
        raise TuningError(
            f"tuning {name} = {given:g} rad/s exceeds what {what} supports: at most {ceiling:.4g}"
        )
    return given


def _j_band_pi(
    bw: Bandwidths,
    motor: MotorParams,
    T_s: float,
    alpha_c: float,
    w_b: float,
    w_f: float,
    board: BoardLoop | None,
) -> tuple[float, float, float]:
    """(kp, ki, alpha_s) of the PI by the J-band rule (``robust_pi``) over the chain the other
    rules built: the reference filter w_f, the current loop alpha_c, the estimator w_b. alpha_s
    is half the crossover, the PI's alpha_s by the bandwidth rule at the same crossover.

    Raises
    ------
    TuningError
        A bandwidth given for the speed loop, the drive placement, or no PI holds the margins.
    """
    if bw.speed is not None or board is not None:
        raise TuningError(
            "j_ratio_max designs the speed loop on the host's chain: give no speed bandwidth "
            "with it, and use it in the host placement"
        )
    j_max = bw.j_ratio_max or 1.0
    chain = Chain(T_s, -math.expm1(-w_f * T_s), -math.expm1(-alpha_c * T_s), w_b, emf_path=True)
    k_p, k_i, w_x = robust_pi(chain, motor, j_max, 2.0 * SPEED_MAX_PER_CURRENT * alpha_c)
    if w_x == 0.0:
        raise TuningError(
            f"no PI speed loop keeps its margins for J up to {j_max:g} times the model's at "
            f"a {1.0 / T_s:.0f} Hz rate: a narrower j_ratio_max"
        )
    return k_p, k_i, 0.5 * w_x


def design(
    bw: Bandwidths,
    motor: MotorParams,
    encoder: EncoderParams,
    T_s: float,
    i_max: float,
    base: AdrcSpeedTuning,
    observer_base: CurrentObserverTuning,
    base_current: CurrentLoopTuning,
    board: BoardLoop | None = None,
) -> Design:
    """Apply the rules; the ``base`` tunings give the fields no rule sets.

    Parameters
    ----------
    bw : Bandwidths
        Bandwidths given by the user (None: the rule's), rad/s.
    motor, encoder
        The controller's motor model and the encoder.
    T_s : float
        Sampling period, s.
    i_max : float
        Current limit, A (sets the noise budget).
    board : BoardLoop or None
        The drive placement: the loops at ``T_s`` are the host's outer loops over this
        current loop; the rate is not checked against the motor's electrical time constant
        (the board's loop is, at its own rate) and the speed loop's bandwidth is bounded by
        the delay it sees (``outer_delay``). The current tunings returned are then for ``T_s``
        and not used.

    Raises
    ------
    TuningError
        The rate does not resolve the motor or cannot damp its electromechanical mode, or a
        bandwidth exceeds what the rate supports.
    """
    rate = f"a {1.0 / T_s:.0f} Hz rate"
    if board is None:
        check_rate(motor, T_s)
    alpha_c = _pick("current", bw.current, CURRENT_PER_RATE / T_s, CURRENT_MAX_PER_RATE / T_s, rate)
    if board is None:
        check_coupling(motor, T_s, alpha_c)
        alpha_o, delay_rule, delay_max, eso_max, what = alpha_c, math.inf, math.inf, math.inf, ""
    else:
        T_d = outer_delay(board, T_s)
        alpha_o = board.alpha_c
        delay_rule, delay_max = SPEED_PER_DELAY / T_d, SPEED_MAX_PER_DELAY / T_d
        eso_max = ESO_PER_DELAY / T_d
        what = f" and a {1.0 / T_s:.0f} Hz outer loop's delay of {1e3 * T_d:.3g} ms"
    q = 2.0 * math.pi / encoder.counts_per_rev
    w_b_max = _pick(
        "estimator", bw.estimator, ESTIMATOR_COUNT_BUDGET / q, ESTIMATOR_MAX_PER_RATE / T_s, rate
    )
    w_c0_cap = OBSERVER_CEILING_PER_RATE / T_s
    w_c0_min = _pick(
        "current_observer", bw.current_observer, OBSERVER_FLOOR_PER_RATE / T_s, w_c0_cap, rate
    )
    # The noise budget alpha_s w_b <= N, shared by the speed loop and the estimator.
    budget = NOISE_BUDGET_PER_I_MAX * i_max * motor.k_t / (2.0 * motor.J * q)
    if budget >= w_b_max**2 / ESTIMATOR_PER_SPEED:
        noise_bound = budget / w_b_max
    else:
        noise_bound = math.sqrt(budget / ESTIMATOR_PER_SPEED)
    alpha_s = _pick(
        "speed",
        bw.speed,
        min(SPEED_PER_CURRENT * alpha_o, SPEED_PER_ESTIMATOR * w_b_max, noise_bound, delay_rule),
        min(SPEED_MAX_PER_CURRENT * alpha_o, delay_max),
        f"a current loop of {alpha_o:.4g} rad/s{what}",
    )
    if bw.estimator is None:
        w_b = min(w_b_max, max(budget / alpha_s, ESTIMATOR_PER_SPEED * alpha_s))
    else:
        w_b = w_b_max
    kp = ADRC_KP_PER_SPEED * alpha_s
    w0 = _pick(
        "eso",
        bw.eso,
        ESO_PER_KP * kp,
        min(ESO_MAX_PER_ESTIMATOR * w_b, eso_max),
        f"a speed estimator of {w_b:.4g} rad/s{what}",
    )
    w_f = bw.reference_filter or FILTER_PER_SPEED_LOOP * max(w0, kp)
    # The PI's gains act on r/min (the paper's units): A per (rad/s) divided by RPM_PER_RAD_S.
    k_p = 2.0 * alpha_s * motor.J / motor.k_t / RPM_PER_RAD_S
    k_i = alpha_s**2 * motor.J / motor.k_t / RPM_PER_RAD_S
    pi_speed, k_r = alpha_s, 0.5 * k_p
    if bw.j_ratio_max is not None:
        k_p, k_i, pi_speed = _j_band_pi(bw, motor, T_s, alpha_c, w_b, w_f, board)
        k_r = J_BAND_REFERENCE_PER_KP * k_p
    return Design(
        bandwidths=Bandwidths(
            current=alpha_c,
            current_observer=w_c0_min,
            speed=pi_speed,
            eso=w0,
            estimator=w_b,
            reference_filter=w_f,
            j_ratio_max=bw.j_ratio_max,
        ),
        pi=PiSpeedTuning(kp=k_p, ki=k_i, kr=k_r),
        adrc=AdrcSpeedTuning(kp=kp, w0=w0, weight=base.weight, observer=base.observer),
        current_observer=CurrentObserverTuning(
            mode=observer_base.mode,
            w_c0_fixed=w_c0_min,
            e_max=observer_base.e_max,
            w_c0_min=w_c0_min,
            w_c0_max=max(w_c0_min, w_c0_cap),
            tau_w_e=observer_base.tau_w_e,
        ),
        estimator=SpeedEstimatorTuning(bandwidth=w_b),
        current=CurrentLoopTuning(
            bandwidth=alpha_c,
            reference_filter=w_f,
            field_weakening=FIELD_WEAKENING_PER_CURRENT * alpha_c,
            dead_time_band=base_current.dead_time_band,
            integral=base_current.integral,
        ),
    )
