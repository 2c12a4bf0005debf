"""The host's per-period control: encoder and currents in, the next period's voltage out.

One sans-I/O object composes the speed estimator, an outer loop (the scheme's speed controller,
another ``OuterLoop``, or none: torque mode), the current controller and the modulation limit
for either scheme of the paper (baseline: PI + deadbeat MPCC; improved: ADRC with the dual ESO
+ deadbeat MPCC with the current disturbance observer; docs/control.md). ``step`` takes the
samples of t_k and a ``Setpoint`` and returns the alpha-beta voltage for [t_(k+1), t_(k+2)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import StrEnum
from math import cos, hypot, sin, sqrt
from typing import Literal, NamedTuple

from drive.control.current_control import DeadbeatCurrentController
from drive.control.current_observer import CurrentDisturbanceObserver
from drive.control.flux_estimator import FluxEstimator, FluxObserver, flux_observer
from drive.control.outer_loop import OuterLoop, speed_loop_of, torque_feedthrough
from drive.control.params import RPM_PER_RAD_S, EncoderParams, InverterParams, MotorParams
from drive.control.rules import (
    DEAD_TIME_BAND_MIN,
    BoardLoop,
    check_paper_motor,
    check_rate,
    dead_time_band,
    design,
)
from drive.control.setpoint import Setpoint
from drive.control.speed_control import AdrcSpeedController, PiSpeedController
from drive.control.speed_estimator import EstimateLag, SpeedEstimator
from drive.control.thermal_estimator import ThermalTracker, ThermalTracking
from drive.control.transforms import (
    INV_SQRT3,
    TWO_THIRDS,
    clarke,
    dead_time_error,
    hexagon_limit,
    inverse_clarke,
    park,
)
from drive.control.tuning import (
    AdrcSpeedTuning,
    Bandwidths,
    CurrentLimits,
    CurrentLoopTuning,
    CurrentObserverTuning,
    DelayMode,
    PiSpeedTuning,
    SpeedEstimatorTuning,
)

TWO_PI = 2.0 * math.pi
_new_tuple = tuple.__new__


class Scheme(StrEnum):
    """The two control schemes compared by the paper."""

    BASELINE = "baseline"
    IMPROVED = "improved"


@dataclass(frozen=True)
class ControllerConfig:
    """Everything that tunes the host's control law.

    Parameters
    ----------
    scheme : Scheme
        Baseline (PI + deadbeat) or improved (ADRC + observer-compensated deadbeat).
    delay_mode : DelayMode
        Computation-delay handling of the deadbeat law; the improved scheme needs ``TWO_STEP``.
    rule : Bandwidths or None
        If given, the gains below are not used as they stand: ``drive.control.rules.design``
        computes them from the motor, the encoder and the control rate when the controller is built,
        starting from these bandwidths (None in a field: the rule's). None keeps the gains as
        written (the paper's presets), capped to the rate by ``rate_limited``.
    board : BoardLoop or None
        The drive placement's outer loop: the board's current loop it runs over (the rules'
        ``board``); None: the host's own current loop at ``T_s``.
    thermal : ThermalTracking or None
        The host's sensorless temperature (R and psi_f tracked, the current limit derated;
        docs/thermal.md); None: off.
    """

    scheme: Scheme = Scheme.IMPROVED
    delay_mode: DelayMode = DelayMode.TWO_STEP
    rule: Bandwidths | None = None
    current: CurrentLoopTuning = field(default_factory=CurrentLoopTuning)
    pi: PiSpeedTuning = field(default_factory=PiSpeedTuning)
    adrc: AdrcSpeedTuning = field(default_factory=AdrcSpeedTuning)
    current_observer: CurrentObserverTuning = field(default_factory=CurrentObserverTuning)
    estimator: SpeedEstimatorTuning = field(default_factory=SpeedEstimatorTuning)
    limits: CurrentLimits = field(default_factory=CurrentLimits)
    board: BoardLoop | None = None
    thermal: ThermalTracking | None = None


class Measurement(NamedTuple):
    """What the ECU samples at t_k (the ``Feedback`` frame).

    Per-period records are NamedTuples: immutable and typed like a frozen dataclass, at half
    its construction cost, which counts at 10 kHz.

    Attributes
    ----------
    i_a, i_b : float
        Phase currents, A.
    encoder_count : int
        Raw encoder count of a mechanical turn.
    """

    i_a: float
    i_b: float
    encoder_count: int


class ControlOutput(NamedTuple):
    """The voltage to apply and the controller's internals for one period.

    Attributes
    ----------
    u_alpha, u_beta : float
        Voltage to apply over [t_(k+1), t_(k+2)), limited to the SVM hexagon, V.
    speed_rpm, speed_ref_rpm : float
        Estimated mechanical speed and the setpoint's speed (``Setpoint.w_m``), r/min.
    i_d, i_q : float
        Measured dq currents, A.
    i_q_ref : float
        Limited q-axis reference, A.
    u_d, u_q : float
        Applied dq voltage (after the limit), V.
    g_d_hat, g_q_hat : float
        Current-observer disturbances, A/s.
    w_c0 : float
        Current-observer bandwidth, rad/s.
    f_hat : float
        Speed-loop disturbance estimate h(t), rad/s^2.
    theta_e : float
        Measured electrical angle, rad.
    """

    u_alpha: float
    u_beta: float
    speed_rpm: float
    speed_ref_rpm: float
    i_d: float
    i_q: float
    i_q_ref: float
    u_d: float
    u_q: float
    g_d_hat: float
    g_q_hat: float
    w_c0: float
    f_hat: float
    theta_e: float


FW_VOLTAGE_MARGIN = 0.95
"""Field weakening starts where the commanded voltage exceeds this share of u_dc / sqrt 3:
the rest is the current loop's headroom."""
FW_I_D_FRACTION = 0.9
"""Deepest field-weakening current, times the current limit (i_q keeps the rest), unless the
motor's characteristic current psi_f / L_d (MTPV) is less."""

INSIDE_HEXAGON = 1.0 - 1e-6
"""A voltage whose squared magnitude is below this share of (u_dc / sqrt 3)^2 lies inside the
SVM hexagon whatever the rounding: ``step`` skips the hexagon test for it."""


def _edge_sign(i: float, a: float, k: float) -> float:
    """The mean of a phase's sign at its two edges, ``i + a`` and ``i - a`` (A), each fading
    linearly within 1 / ``k`` amperes."""
    lo = (i - a) * k
    hi = (i + a) * k
    lo = 1.0 if lo > 1.0 else (-1.0 if lo < -1.0 else lo)
    hi = 1.0 if hi > 1.0 else (-1.0 if hi < -1.0 else hi)
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class EdgeRipple:
    """The dead-time error from the phase currents at each leg's edges, PWM ripple included.

    Center-aligned PWM sampled at the carrier's trough: over a period the ripple of phase x is
    antisymmetric about the centre, ``+a_x`` at its rising edge and ``-a_x`` at its falling one,
    with ``a_x = -(u_x t_x + u_dc / 3 sum_y max(0, t_x - t_y)) / L``, t_x = T_s (1 - d_x) / 2
    its rising time (min-max duties of the command), the back-EMF taken as the mean command.
    Each edge's blanking interval errs by half the error of the current's sign there, fading
    linearly within ``band`` (the dead interval's zero-current clamp): per phase
    ``(sgn(i_x + a_x) + sgn(i_x - a_x)) / 2``, the reference's sign where the ripple is small.

    Parameters
    ----------
    u_dc : float
        DC link, V.
    T_s : float
        PWM period, s.
    L : float
        Phase inductance, H.
    """

    u_dc: float
    T_s: float
    L: float

    def __call__(
        self, u_alpha: float, u_beta: float, i_alpha: float, i_beta: float, du: float, band: float
    ) -> tuple[float, float]:
        """Mean voltage error, alpha-beta (V), of the command ``u_alpha, u_beta`` (V) with the
        current ``i_alpha, i_beta`` (A) over the period, ``du`` = u_dc t_dead / T_s (V)."""
        u_dc = self.u_dc
        u_a, u_b, u_c = inverse_clarke(u_alpha, u_beta)
        i_a, i_b, i_c = inverse_clarke(i_alpha, i_beta)
        # Rising times T_s (1 - d_x) / 2 of the min-max duties d_x = 1/2 + (u_x - mid) / u_dc.
        mid = 0.5 * (max(u_a, u_b, u_c) + min(u_a, u_b, u_c))
        half = 0.5 * self.T_s
        t_a = half * (1.0 - min(1.0, max(0.0, 0.5 + (u_a - mid) / u_dc)))
        t_b = half * (1.0 - min(1.0, max(0.0, 0.5 + (u_b - mid) / u_dc)))
        t_c = half * (1.0 - min(1.0, max(0.0, 0.5 + (u_c - mid) / u_dc)))
        third = u_dc / 3.0
        inv_L = 1.0 / self.L
        a_a = -(u_a * t_a + third * (max(0.0, t_a - t_b) + max(0.0, t_a - t_c))) * inv_L
        a_b = -(u_b * t_b + third * (max(0.0, t_b - t_a) + max(0.0, t_b - t_c))) * inv_L
        a_c = -(u_c * t_c + third * (max(0.0, t_c - t_a) + max(0.0, t_c - t_b))) * inv_L
        k = 1.0 / band
        s_a = _edge_sign(i_a, a_a, k)
        s_b = _edge_sign(i_b, a_b, k)
        s_c = _edge_sign(i_c, a_c, k)
        return -du * TWO_THIRDS * (s_a - 0.5 * (s_b + s_c)), -du * INV_SQRT3 * (s_b - s_c)


RATE_REFERENCE_HZ = 10_000.0
"""The rate the paper's gains are for; below it the bandwidths are capped (``rate_limited``)."""


def rate_limited(config: ControllerConfig, T_s: float) -> ControllerConfig:
    """The configuration with every bandwidth capped to what the sampling period supports.

    The paper's gains are for 10 kHz, where none of the caps bites. A bus that carries only
    2-3.7 kHz (classic CAN, docs/design.md) needs slower loops, in a fixed order of bandwidths:

    - the encoder speed estimator at most 0.5 / T_s (its Euler double pole at 1 - w_b T_s stays
      at or above 0.5);
    - the speed loop at most 0.15 of the estimator's bandwidth (ADRC kp; the PI's kp scaled
      by the same factor and its ki by the square, which keeps the PI's zero below the
      crossover), and the speed ESO at most 0.75 of it: a speed loop faster than its speed
      measurement is unstable;
    - the current observer's bandwidth at most 0.25 / T_s (its double pole 1 - w_c0 T_s).

    At 10 kHz the result equals ``config``.
    """
    est_bw = min(config.estimator.bandwidth, 0.5 / T_s)
    ratio = est_bw / config.estimator.bandwidth
    w_c0_cap = 0.25 / T_s
    obs = config.current_observer
    return replace(
        config,
        estimator=replace(config.estimator, bandwidth=est_bw),
        adrc=replace(
            config.adrc,
            kp=min(config.adrc.kp, 0.15 * est_bw),
            w0=min(config.adrc.w0, 0.75 * est_bw),
        ),
        pi=replace(config.pi, kp=config.pi.kp * ratio, ki=config.pi.ki * ratio * ratio),
        current_observer=replace(
            obs,
            w_c0_fixed=min(obs.w_c0_fixed, w_c0_cap),
            w_c0_min=min(obs.w_c0_min, w_c0_cap),
            w_c0_max=min(obs.w_c0_max, w_c0_cap),
        ),
    )


def resolve(
    config: ControllerConfig, motor: MotorParams, encoder: EncoderParams, T_s: float
) -> ControllerConfig:
    """The configuration with every gain fixed for a motor and a rate.

    A rule-based configuration (``rule`` set) gets its gains from ``drive.control.rules.design``;
    one with written gains is capped to the rate (``rate_limited``).

    Raises
    ------
    drive.control.rules.TuningError
        The rate does not resolve the motor, or a bandwidth exceeds what the rate supports.
    """
    if config.board is None:
        check_rate(motor, T_s)
    if config.rule is None:
        check_paper_motor(motor)
        return rate_limited(config, T_s)
    d = design(
        config.rule,
        motor,
        encoder,
        T_s,
        config.limits.i_q_max,
        config.adrc,
        config.current_observer,
        config.current,
        config.board,
    )
    return replace(
        config,
        pi=d.pi,
        adrc=d.adrc,
        current_observer=d.current_observer,
        estimator=d.estimator,
        current=d.current,
        rule=d.bandwidths,
    )


def scheme_speed_loop(motor: MotorParams, config: ControllerConfig, T_s: float) -> OuterLoop:
    """The speed controller of a resolved configuration's scheme: ADRC (improved) or PI."""
    if config.scheme is Scheme.IMPROVED:
        return AdrcSpeedController(motor, config.adrc, config.limits, T_s)
    return PiSpeedController(motor, config.pi, config.limits, T_s)


class DriveController:
    """Outer-loop and current control of one axis for one scheme.

    Parameters
    ----------
    motor : MotorParams
        The controller's estimate of the motor (from the motor file).
    encoder : EncoderParams
        Encoder resolution and offset.
    inverter : InverterParams
        DC link of the modulation limit.
    config : ControllerConfig
        Scheme and tuning.
    T_s : float
        Sampling period, s.
    outer_loop : OuterLoop, None or "scheme"
        The loop ahead of the current loop: ``"scheme"`` the scheme's speed controller (PI or
        ADRC, tuned by ``config``); None torque mode (``TorqueFeedthrough``); or any object of
        the ``OuterLoop`` protocol. ``step``'s setpoints must be of its ``kind``.
    resolved : bool
        ``config`` holds every gain for this motor and rate already (a drive-placement board's,
        from the host's table): used as given, not resolved again.

    Attributes
    ----------
    plan_lag : EstimateLag
        The speed estimate's lag behind a shaft that follows the setpoints' planned
        acceleration, which the current law's speed makes up (docs/control.md, "Back-EMF of
        an accelerating shaft").
    ref_alpha : float
        The share of the step to its input the i_q reference filter takes a period (1: no
        filter).
    """

    def __init__(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
        outer_loop: OuterLoop | Literal["scheme"] | None = "scheme",
        resolved: bool = False,
    ) -> None:
        self.motor = motor
        self.encoder = encoder
        self.inverter = inverter
        self.requested = config
        config = self.config = config if resolved else resolve(config, motor, encoder, T_s)
        band = config.current.dead_time_band
        if band is None:  # the dead-time rule's, for this motor, inverter and rate
            band = dead_time_band(motor, inverter, T_s)
            config = self.config = replace(
                config, current=replace(config.current, dead_time_band=band)
            )
        self.T_s = T_s
        self.estimator = SpeedEstimator(config.estimator, T_s)
        self._outer_loop_arg = outer_loop
        observer = None
        # Torque mode gives either scheme the observer: without a speed loop's integrator, it
        # is what holds i_q against the model's errors (docs/control.md, "Torque mode accuracy").
        torque_mode = outer_loop is None and config.delay_mode is DelayMode.TWO_STEP
        if config.scheme is Scheme.IMPROVED or torque_mode:
            observer = CurrentDisturbanceObserver(motor, config.current_observer, T_s)
        self.flux: FluxEstimator | None = None
        """Torque mode's flux estimate (None in the other modes)."""
        if outer_loop == "scheme":
            outer_loop = scheme_speed_loop(motor, config, T_s)
        elif outer_loop is None:
            self.flux = FluxEstimator(
                motor,
                T_s,
                inverter.u_dc,
                config.delay_mode.delay_periods,
                config.limits.i_q_max,
            )
            outer_loop = torque_feedthrough(
                motor, config.current, config.limits.i_q_max, T_s, self.flux
            )
        self.outer_loop: OuterLoop = outer_loop
        integral = config.current.integral and observer is None
        self.current = DeadbeatCurrentController(
            motor, config.delay_mode, T_s, observer, config.current.bandwidth, integral
        )
        self.u_dc = inverter.u_dc
        self._i_max = config.limits.i_q_max
        self._i_max2 = config.limits.i_q_max**2
        # MTPV: past the characteristic current -psi_f / L_d the d axis's flux L_d i_d + psi_f
        # changes sign and grows again, the voltage with it: field weakening stops there, and
        # the voltage, not the circle, bounds i_q (docs/control.md, "Field weakening and MTPV").
        self._i_char = motor.psi_f / motor.L_d
        self._field_weakening_depth(config.limits.i_q_max)
        self._L_q = motor.L_q
        self.thermal: ThermalTracker | None = None
        """The sensorless temperature (``config.thermal``; None: off)."""
        if config.thermal is not None:
            self.thermal = ThermalTracker(
                motor,
                config.thermal,
                T_s,
                inverter.u_dc,
                config.delay_mode.delay_periods,
                config.limits.i_q_max,
            )
            if config.thermal.follow:
                self.thermal.follow(self.current.set_model)
        # The tracker's binary sequence, added to the i_d reference the current law follows.
        self._i_d_injection = 0.0
        self._observe = self._observer()
        fw = config.current.field_weakening
        self._fw_k = 0.0 if fw is None else fw * T_s
        self._dead_time = inverter.t_dead / T_s
        self.i_d_ref = 0.0
        self.saturated = False
        w_f = config.current.reference_filter
        # Exact discretisation of the first-order reference filter (1: no filter).
        self.ref_alpha = 1.0 if w_f is None else 1.0 - math.exp(-w_f * T_s)
        self.i_q_ref_filtered = 0.0
        self._advance = config.delay_mode.angle_advance * T_s
        self._count_to_rad = TWO_PI / encoder.counts_per_rev
        # EncoderParams.theta_e's operands, fixed per controller: step computes the same
        # expression without the call (p * 2.0 * pi is its first product, left to right).
        self._p_2pi = motor.p * 2.0 * math.pi
        self._counts_per_rev = encoder.counts_per_rev
        self._offset = encoder.offset
        self._dead_time_band = band
        # Where the band is above the rule's floor (a low-inductance winding), the PWM ripple
        # decides the current's sign at each edge (docs/control.md, "Dead-time compensation").
        self._edge_ripple = (
            EdgeRipple(u_dc=inverter.u_dc, T_s=T_s, L=min(motor.L_d, motor.L_q))
            if band > DEAD_TIME_BAND_MIN
            else None
        )
        self._p = motor.p
        # The back-EMF of the current law is that of the period its voltage is applied over,
        # centred 1.5 T_s after the sample, and its prediction's that of the period in flight,
        # centred 0.5 T_s after it; the estimate lags the shaft by ``plan_lag``: all made up
        # along the planned acceleration, so a shaft that follows a trajectory gets its own
        # EMF in both.
        self.plan_lag = EstimateLag(config.estimator, T_s)
        self._advance_now = 0.5 * T_s
        self._advance_applied = 1.5 * T_s
        self._R = motor.R
        self._L_d = motor.L_d

    def with_config(self, config: ControllerConfig) -> DriveController:
        """A new controller for the same axis and outer loop (as given) with another
        configuration."""
        return DriveController(
            self.motor, self.encoder, self.inverter, config, self.T_s, self._outer_loop_arg
        )

    def set_u_dc(self, u_dc: float) -> None:
        """Take the DC-link voltage the ECU measured (``Status.u_dc``), V.

        Every voltage decision uses it: the modulation limit, d-axis priority, field
        weakening and the dead-time compensation. A non-positive reading is ignored.
        """
        if u_dc > 0.0:
            self.u_dc = u_dc

    def theta_m(self, encoder_count: int) -> float:
        """Mechanical angle of an encoder count, rad (the encoder's own zero)."""
        return encoder_count * self._count_to_rad

    def reset(self, meas: Measurement, w_m: float | None = None) -> None:
        """Initialise the loops on the present measurement (a flying start is allowed).

        Parameters
        ----------
        meas : Measurement
            The samples of the period the loops start in.
        w_m : float or None
            Speed to start from, rad/s; None keeps the estimator's own (``track`` it first).
        """
        theta_e = self.encoder.theta_e(meas.encoder_count, self.motor.p)
        i_d, i_q = park(*clarke(meas.i_a, meas.i_b), theta_e)
        if w_m is not None:
            self.estimator.reset(self.theta_m(meas.encoder_count), w_m)
        w_m = self.estimator.w_m
        self.outer_loop.reset(w_m, i_q)
        self.i_q_ref_filtered = i_q
        self.i_d_ref = 0.0
        self.saturated = False
        self.plan_lag.reset()
        self.current.reset(i_d, i_q, self.motor.p * w_m)

    def switch_outer_loop(self, loop: OuterLoop, running: bool, tau_ff: float = 0.0) -> None:
        """Put ``loop`` ahead of the current loop in place of the present one (a mode switch).

        Running, the new loop starts from the running state, ``reset`` with the estimated
        speed and the q-axis reference the current loop follows now less what the new
        setpoint's torque feedforward ``tau_ff`` (N m) gives: a speed loop's integrator (or
        ESO's disturbance) takes the rest, a position loop counts from the present angle. The
        estimator, the current loop and its observer run on untouched, so the current does
        not step. Stopped, ``reset`` comes with the enable.
        """
        if running:
            i_q = self.i_q_ref_filtered - tau_ff / self.motor.k_t
            loop.reset(self.estimator.w_m, i_q)
            # ADRC's observers start at rest on no disturbance (right at a start from the
            # power stage off); here they take the present current's, alone or wrapped.
            speed = speed_loop_of(loop)
            if isinstance(speed, AdrcSpeedController):
                speed.balance(i_q)
        self.outer_loop = loop
        # Torque mode's loop brings its flux estimate, which the current law follows from now
        # on (the other modes' loops none: the law keeps the psi_f it has).
        self.flux = getattr(loop, "flux", None)
        self._observe = self._observer()

    def _field_weakening_depth(self, i_max: float) -> None:
        """The deepest i_d under the current limit ``i_max``, A: the limit's share, or the
        characteristic current where that is shallower (then MTPV)."""
        i_d_deepest = FW_I_D_FRACTION * i_max
        self._mtpv = self._i_char < i_d_deepest
        self._i_d_min = -min(i_d_deepest, self._i_char)

    def _observer(self) -> FluxObserver:
        """The period's call after its voltage: torque mode's flux estimate, then the tracker
        (the next period's injection, the derated limit and field weakening's depth in it)."""
        observe_flux = flux_observer(self.flux, self.current)
        thermal = self.thermal
        if thermal is None:
            return observe_flux
        i_max = self._i_max

        def observe(i_d: float, i_q: float, theta_e: float, u_d: float, u_q: float) -> None:
            observe_flux(i_d, i_q, theta_e, u_d, u_q)
            thermal.update(i_d, i_q, theta_e, u_d, u_q)
            self._i_d_injection = thermal.injection(self.i_d_ref, self.i_q_ref_filtered)
            limit = thermal.share * i_max
            self._i_max2 = limit * limit
            self._field_weakening_depth(limit)

        return observe

    def track(self, meas: Measurement) -> float:
        """Follow the encoder while the power stage is off; returns the speed, rad/s."""
        return self.estimator.update(self.theta_m(meas.encoder_count))

    def coast(self) -> None:
        """Advance over one period whose ``Feedback`` never arrived (lost, corrupted).

        No sample and no command this period: the ECU's fallback held the last voltage. The
        states move on with what was applied, so that the next
        ``step`` sees a consistent past: the speed estimator predicts the angle; the current
        observer predicts one step with no innovation (its own estimate stands in for the
        missing sample); the voltage in flight, which the two-step prediction and the observer
        use, stays what it was in the rotor frame, as the ECU's fallback holds it there (turned
        with the encoder's angle). The speed loop keeps its state: one period is far below its
        time constants. ``step`` and ``track`` are unchanged.
        """
        w_e = self.motor.p * self.estimator.w_m
        self.estimator.predict()
        if self.flux is not None:
            self.flux.reset()  # no sample: the flux estimate pairs consecutive ones
        cur = self.current
        cur.coast()
        obs = cur.observer
        if obs is not None:
            s = obs.state
            state, w_e_f = obs.step(s.z1_d, s.z1_q, w_e, cur.u_d_prev, cur.u_q_prev)
            obs.commit(state, w_e_f)

    def _i_q_room(self, i_d_ref: float, w_e: float) -> float:
        """The largest |i_q| reference beside ``i_d_ref`` (A) at ``w_e`` (rad/s): the current
        circle's rest, and on the MTPV line, where L_d i_d + psi_f = 0 and |u| = R |i_d| +
        |w_e| L_q |i_q| (to R i_q), what the field-weakening margin of the voltage leaves."""
        room2 = self._i_max2 - i_d_ref * i_d_ref
        i_q_room = sqrt(0.0 if room2 < 0.0 else room2)
        if self._mtpv and i_d_ref <= self._i_d_min and w_e:
            u_fw = FW_VOLTAGE_MARGIN * self.u_dc * INV_SQRT3 + self._R * i_d_ref
            i_q_v = max(0.0, u_fw / (abs(w_e) * self._L_q))
            i_q_room = min(i_q_room, i_q_v)
        return i_q_room

    def step(self, meas: Measurement, setpoint: Setpoint) -> ControlOutput:
        """One control period: the samples of t_k and the setpoint (the outer loop's kind) in."""
        # Attributes read once into locals and EncoderParams.theta_e, theta_m, clarke, park
        # and inverse_park inline: the same operations, without the calls and lookups (10 kHz).
        i_alpha, i_b, count = meas
        theta_e = (self._p_2pi * count / self._counts_per_rev + self._offset) % TWO_PI
        i_beta = (i_alpha + 2.0 * i_b) * INV_SQRT3
        c = cos(theta_e)
        s = sin(theta_e)
        i_d = c * i_alpha + s * i_beta
        i_q = -s * i_alpha + c * i_beta
        theta_m = count * self._count_to_rad
        w_m = self.estimator.update(theta_m)
        a_m = setpoint.a_m
        w_plan = w_m + self.plan_lag.step(a_m)
        w_e = self._p * (w_plan + self._advance_applied * a_m)

        outer = self.outer_loop
        i_d_ref = self.i_d_ref
        speed_cmd = outer.compute(setpoint, theta_m, w_m)
        # The current-vector limit: the d axis first, i_q within the rest of the circle (and,
        # on the MTPV line, of the voltage). The clamps below are max(lo, min(hi, x)) written
        # out: the same choice (builtin min keeps its first argument unless the second is
        # smaller), without two calls each.
        i_q_room = self._i_q_room(i_d_ref, w_e)
        i_q_ref = speed_cmd[0]
        i_q_ref = i_q_ref if i_q_ref < i_q_room else i_q_room
        i_q_ref = i_q_ref if i_q_ref > -i_q_room else -i_q_room
        # Under voltage saturation the current does not follow its reference: the outer loop
        # is told what flows instead (the PI's tracking anti-windup; the ESO takes i_q always).
        outer.update(setpoint, theta_m, w_m, speed_cmd, i_q if self.saturated else i_q_ref, i_q)
        i_q_ref_filtered = self.i_q_ref_filtered
        i_q_ref = self.i_q_ref_filtered = i_q_ref_filtered + self.ref_alpha * (
            i_q_ref - i_q_ref_filtered
        )

        current = self.current
        w_e_now = self._p * (w_plan + self._advance_now * a_m)
        # The tracker's binary sequence (0 without it), on the reference the current law follows.
        i_d_cmd = i_d_ref + self._i_d_injection
        cur = current.compute(i_d, i_q, w_e, i_d_cmd, i_q_ref, w_e_now)
        cur_u_d, cur_u_q, g_d_hat, g_q_hat, w_c0, _, _ = cur
        u_dc = self.u_dc
        u_max = u_dc * INV_SQRT3
        u_max2 = u_max * u_max
        # d-axis priority on the circle the modulator realises in every direction: u_d holds
        # the flux (and field weakening), u_q gets what is left.
        u_d = cur_u_d if cur_u_d < u_max else u_max
        u_d = u_d if u_d > -u_max else -u_max
        u_q_room = sqrt(u_max2 - u_d * u_d)
        u_q = cur_u_q if cur_u_q < u_q_room else u_q_room
        u_q = u_q if u_q > -u_q_room else -u_q_room
        self.saturated = u_q != cur_u_q or u_d != cur_u_d
        fw_k = self._fw_k
        if fw_k:
            # Field weakening: integrate i_d down while the command exceeds the margin, within
            # [i_d_min, 0] (max(i_d_min, min(0.0, x)) written out as above).
            err = hypot(cur_u_d, cur_u_q) - FW_VOLTAGE_MARGIN * u_max
            gain = fw_k / hypot(self._R, w_e * self._L_d)
            i_d_new = i_d_ref - gain * err
            i_d_new = i_d_new if i_d_new < 0.0 else 0.0
            i_d_min = self._i_d_min
            self.i_d_ref = i_d_new if i_d_new > i_d_min else i_d_min
        # The voltage is held in the stationary frame while the rotor turns: rotating it by the
        # angle at the middle of its application period makes its mean in the rotor frame right.
        theta_u = theta_e + self._advance * w_e
        c = cos(theta_u)
        s = sin(theta_u)
        u_alpha = c * u_d - s * u_q
        u_beta = s * u_d + c * u_q
        if self._dead_time:
            # Dead-time compensation: add the inverter's expected error back, with the sign of
            # the current expected over the application period (the reference's).
            i_alpha_ref = c * i_d_cmd - s * i_q_ref
            i_beta_ref = s * i_d_cmd + c * i_q_ref
            du = u_dc * self._dead_time
            if self._edge_ripple:
                e_alpha, e_beta = self._edge_ripple(
                    u_alpha, u_beta, i_alpha_ref, i_beta_ref, du, self._dead_time_band
                )
            else:
                e_alpha, e_beta = dead_time_error(i_alpha_ref, i_beta_ref, du, self._dead_time_band)
            u_alpha -= e_alpha
            u_beta -= e_beta
            # Well inside the circle the hexagon is drawn around, hexagon_limit returns the
            # vector unchanged (the margin is far above rounding): the test spares the call.
            if u_alpha * u_alpha + u_beta * u_beta > INSIDE_HEXAGON * u_max2:
                u_alpha, u_beta = hexagon_limit(u_alpha, u_beta, u_dc)
        # The motor sees the limited voltage (the compensation only cancels the dead time).
        current.update(cur, u_d, u_q)
        # Torque mode's flux estimate and the tracker take the period (a no-op without them).
        self._observe(i_d, i_q, theta_e, u_d, u_q)

        # tuple.__new__ skips NamedTuple's Python-level __new__; the order is ControlOutput's.
        return _new_tuple(
            ControlOutput,
            (
                u_alpha,
                u_beta,
                w_m * RPM_PER_RAD_S,
                setpoint.w_m * RPM_PER_RAD_S,
                i_d,
                i_q,
                i_q_ref,
                u_d,
                u_q,
                g_d_hat,
                g_q_hat,
                w_c0,
                speed_cmd[2],
                theta_e,
            ),
        )
