"""Tuning of the controllers and observers: gains, bandwidths and limits.

The defaults are the paper's (section 6): PI kp = 0.14, ki = 6.4 with the speed error in r/min and
the output in A (the only reading that reproduces the reported dip, docs/control.md); ADRC
kp = 300 1/s and ESO bandwidth 300 rad/s; current-observer bandwidth 1500 rad/s. What the paper
leaves open (current limit, speed estimator, adaptive-bandwidth floor and ceiling) is chosen here
and explained beside each field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import Enum, StrEnum

from can_protocol.errors import InvalidInput


def _check_positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (math.isfinite(value) and value > 0):
            raise InvalidInput(f"{name} must be a positive finite number, got {value!r}")


class DelayMode(StrEnum):
    """How the deadbeat law treats the one period of computation delay.

    NONE
        Eq. 3 as printed, for a plant that applies the voltage at once (simulation only: a real
        drive always has the delay).
    LITERAL
        Eq. 3 as printed on a plant with the real delay: the error poles are z^2 - z + r = 0,
        a sustained oscillation at f_s/6 even with exact parameters (docs/control.md).
    TWO_STEP
        Predict i(k+1) from i(k) and the voltage being applied now, then solve for the voltage
        that reaches the reference at k+2: error poles z^2 = 1 - r, deadbeat at r = 1.
    """

    NONE = "none"
    LITERAL = "literal"
    TWO_STEP = "two_step"

    @property
    def delay_periods(self) -> int:
        """Periods between sampling and the start of the voltage's application."""
        return 0 if self is DelayMode.NONE else 1

    @property
    def angle_advance(self) -> float:
        """Rotor-angle advance, in units of w_e * T_s, to the middle of the voltage's period."""
        return 1.5 if self is DelayMode.TWO_STEP else 0.5


class SpeedObserverKind(StrEnum):
    """Disturbance observer of the ADRC speed loop."""

    DUAL = "dual"
    """The paper's pair: observer 1 (eq. 6) feeding observer 2 (eq. 7) through h(t)."""
    LESO = "leso"
    """A conventional linear ESO (the transfer function of eq. 10)."""


class BandwidthMode(StrEnum):
    """Bandwidth law of the current disturbance observer."""

    ADAPTIVE = "adaptive"
    """w_c0 = w_e sqrt(psi_f / (L e_max)) (eq. 29 with the 1/L the units need), clipped."""
    FIXED = "fixed"
    """w_c0 held at ``w_c0_fixed``."""


@dataclass(frozen=True)
class CurrentLimits:
    """Limits shared by both schemes.

    Parameters
    ----------
    i_q_max : float
        Radius of the current-vector limit, A: |i_dq| <= i_q_max, the d axis (field
        weakening) first, i_q within what is left. The name stays from when it limited i_q
        alone. The paper gives none, yet a 200 r/min step under ADRC with kp = 300 asks about
        18 A; 20 A (1.4x the rated 14.3 A) lets that step through unclipped. A motor file's
        ``[limits] i_max`` replaces it.
    """

    i_q_max: float = 20.0

    def __post_init__(self) -> None:
        _check_positive(self, "i_q_max")


@dataclass(frozen=True)
class PiSpeedTuning:
    """Baseline PI speed controller (section 6).

    Parameters
    ----------
    kp : float
        Proportional gain, A per r/min.
    ki : float
        Integral gain, A per (r/min s).
    kr : float or None
        Proportional gain on the reference, A per r/min (a 2DOF PI: i_q = kr w* - kp w +
        integral). None is kp, the paper's 1DOF PI, whose zero at ki/kp overshoots a step.
    """

    kp: float = 0.14
    ki: float = 6.4
    kr: float | None = None

    def __post_init__(self) -> None:
        _check_positive(self, "kp", "ki")
        if self.kr is not None:
            _check_positive(self, "kr")


@dataclass(frozen=True)
class AdrcSpeedTuning:
    """Simplified linear ADRC speed controller, eqs. 5-8.

    Parameters
    ----------
    kp : float
        Proportional gain of eq. 8, 1/s (the closed-loop speed bandwidth with an exact b0).
    w0 : float
        ESO bandwidth, rad/s.
    weight : float
        Weight of observer 1's z_s2 in h(t) = weight z_s2 + (1 - weight) z_2 (eq. 7: 0.5).
    observer : SpeedObserverKind
        The paper's dual ESO or a conventional LESO.
    """

    kp: float = 300.0
    w0: float = 300.0
    weight: float = 0.5
    observer: SpeedObserverKind = SpeedObserverKind.DUAL

    def __post_init__(self) -> None:
        _check_positive(self, "kp", "w0")
        if not 0.0 <= self.weight <= 1.0:
            raise InvalidInput(f"weight must lie in [0, 1], got {self.weight!r}")


@dataclass(frozen=True)
class CurrentObserverTuning:
    """Current disturbance observer, eqs. 19-31 as corrected in docs/control.md.

    Parameters
    ----------
    mode : BandwidthMode
        Adaptive (eq. 29, corrected) or fixed bandwidth.
    w_c0_fixed : float
        Bandwidth of the fixed mode, rad/s (the paper's 1500).
    e_max : float
        Allowed current-estimation error of eq. 29, A. 1.6 A gives the paper's 1500 rad/s at
        1000 r/min.
    w_c0_min : float
        Floor of the adaptive bandwidth, rad/s. Eq. 29 goes to 0 at standstill; 1200 rad/s is 4x
        the speed loop's bandwidth.
    w_c0_max : float
        Ceiling, rad/s: 0.25 / T_s at 10 kHz keeps the Euler-discretised double pole 1 - w_c0 T_s
        well inside the unit circle.
    tau_w_e : float
        Time constant of the low-pass filter on w_e that drives the adaptive law, s.
    """

    mode: BandwidthMode = BandwidthMode.ADAPTIVE
    w_c0_fixed: float = 1500.0
    e_max: float = 1.6
    w_c0_min: float = 1200.0
    w_c0_max: float = 2500.0
    tau_w_e: float = 5e-3

    def __post_init__(self) -> None:
        _check_positive(self, "w_c0_fixed", "e_max", "w_c0_min", "w_c0_max", "tau_w_e")
        if self.w_c0_min > self.w_c0_max:
            raise InvalidInput("w_c0_min must not exceed w_c0_max")


@dataclass(frozen=True)
class CurrentLoopTuning:
    """Bandwidth of the deadbeat current loop and the filter on its reference.

    Parameters
    ----------
    bandwidth : float or None
        Closed-loop bandwidth alpha_c of the current loop, rad/s. With exact parameters the
        two-step law then places the error pole at exp(-alpha_c T_s) instead of 0: the voltage
        corrects a fraction g = 1 - exp(-alpha_c T_s) of the predicted error each period. None
        is the paper's deadbeat (g = 1), which tolerates a plant L only down to half the
        model's (error poles z^2 + (g - 1) z + g (r - 1) = 0, r = L_model / L_true, stable
        for r < 1 + 1/g) and passes every step of the reference to the voltage with the gain
        L / T_s.
    reference_filter : float or None
        Bandwidth of a first-order low-pass on the i_q reference, rad/s (None: no filter).
        It keeps the speed estimate's quantisation noise out of the voltage.
    field_weakening : float or None
        Bandwidth of the field-weakening loop, rad/s (None: no field weakening). Where the
        commanded voltage exceeds ``FW_VOLTAGE_MARGIN`` of the modulation limit u_dc / sqrt 3,
        an integrator drives i_d negative, with its gain scheduled by the plant's
        d|u|/d(i_d) = sqrt(R^2 + (w_e L)^2) so that the loop's bandwidth is this value at any
        speed.
    dead_time_band : float or None
        Phase current below which the dead-time compensation fades out linearly, A. None is
        the dead-time rule's (``drive.control.rules.dead_time_band``: about u_dc t_dead / L,
        at least 0.1 A), which the controller fills in for its motor, inverter and rate.
    integral : bool
        Integral action in the baseline's current loop (the improved scheme's observer is its
        own): the disturbance of eq. 17 estimated from what the two-step prediction missed, at
        the loop's bandwidth, so a model error (plant R 2x) leaves no steady current error.
        Off by default: the paper's baseline, PI + deadbeat, has none (docs/control.md,
        "Integral action of the baseline's current loop"). A drive placement's board runs
        without it (the configuration table has no index for it).
    """

    bandwidth: float | None = None
    reference_filter: float | None = None
    field_weakening: float | None = 200.0
    dead_time_band: float | None = None
    integral: bool = False

    def __post_init__(self) -> None:
        for name in ("bandwidth", "reference_filter", "field_weakening", "dead_time_band"):
            if getattr(self, name) is not None:
                _check_positive(self, name)


@dataclass(frozen=True)
class SpeedEstimatorTuning:
    """Tracking observer that turns encoder counts into speed.

    Parameters
    ----------
    bandwidth : float
        Bandwidth of the critically damped type-2 tracking loop, rad/s. 2000 rad/s, about 7x the
        speed loop, keeps its lag out of the speed loop while filtering the count quantisation.
    """

    bandwidth: float = 2000.0

    def __post_init__(self) -> None:
        _check_positive(self, "bandwidth")


@dataclass(frozen=True)
class Bandwidths:
    """The bandwidths the tuning rules start from, rad/s; None lets the rule choose.

    ``drive.control.rules`` turns them into every gain of a scheme (docs/tuning.md). A value given
    here overrides its rule and is checked against what the control rate supports.

    Parameters
    ----------
    current : float or None
        Current-loop bandwidth alpha_c.
    current_observer : float or None
        Floor of the current observer's adaptive bandwidth w_c0.
    speed : float or None
        Speed-loop bandwidth alpha_s (the PI's double closed-loop pole, ADRC's kp).
    eso : float or None
        Speed ESO bandwidth w0.
    estimator : float or None
        Encoder speed estimator bandwidth w_b.
    reference_filter : float or None
        Bandwidth of the low-pass on the i_q reference.
    j_ratio_max : float or None
        Not a bandwidth: the J band, the largest plant J over the model's the PI speed loop is
        designed for (from 0.5), by the J-band rule on the chain's model
        (``drive.control.speed_design.robust_pi``); None: the bandwidth rule, which treats the
        chain's lags as small.
    """

    current: float | None = None
    current_observer: float | None = None
    speed: float | None = None
    eso: float | None = None
    estimator: float | None = None
    reference_filter: float | None = None
    j_ratio_max: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            if getattr(self, f.name) is not None:
                _check_positive(self, f.name)
        if self.j_ratio_max is not None and self.j_ratio_max < 1.0:
            raise InvalidInput(f"j_ratio_max must be at least 1, got {self.j_ratio_max!r}")


def describe(obj: object) -> dict[str, object]:
    """The fields of a tuning dataclass as JSON-ready plain values."""
    out: dict[str, object] = {}
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        out[f.name] = value.value if isinstance(value, Enum) else value
    return out
