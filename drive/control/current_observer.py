"""The current disturbance observer of section 5 (eqs. 19-31), as corrected in docs/control.md.

Per axis, in discrete time, fed the voltage really applied after the inverter's limit, with the
adaptive bandwidth w_c0 = w_e sqrt(psi_f / (L e_max)) on a low-pass-filtered w_e, clipped to
[w_c0_min, w_c0_max]. The equations, and what they correct, are in docs/control.md
("The current disturbance observer"). Where the rotor turns far in a period, the observer's
one-step model is the exact one of ``drive.control.discretisation``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from drive.control.discretisation import EXACT_ROTATION, exact_period
from drive.control.params import MotorParams
from drive.control.tuning import BandwidthMode, CurrentObserverTuning

_new_tuple = tuple.__new__


class ObserverState(NamedTuple):
    """One-step-ahead estimate of the observer (a NamedTuple: built every period).

    Attributes
    ----------
    z1_d, z1_q : float
        Predicted dq currents at t_(k+1), A.
    z2_d, z2_q : float
        Estimated disturbances g_d, g_q of eq. 17 at t_(k+1), A/s.
    w_c0 : float
        Bandwidth used for this step, rad/s.
    """

    z1_d: float
    z1_q: float
    z2_d: float
    z2_q: float
    w_c0: float


class CurrentDisturbanceObserver:
    """Both axes of the adaptive-bandwidth current ESO.

    Parameters
    ----------
    motor : MotorParams
        The controller's estimate of the motor (R, L, psi_f, p).
    tuning : CurrentObserverTuning
        Bandwidth law and its limits.
    T_s : float
        Sampling period, s.
    """

    def __init__(self, motor: MotorParams, tuning: CurrentObserverTuning, T_s: float) -> None:
        self.motor = motor
        self.tuning = tuning
        self.T_s = T_s
        self._a = 1.0 - motor.R * T_s / motor.L
        self._b = T_s / motor.L
        self._psi_over_l = motor.psi_f / motor.L
        self._psi_f = motor.psi_f
        self._exact_w = EXACT_ROTATION / T_s
        self._r_over_l = motor.R / motor.L
        self._adaptive_k = math.sqrt(motor.psi_f / (motor.L * tuning.e_max))
        # Exact discretisation of the first-order w_e filter.
        self._alpha = 1.0 - math.exp(-T_s / tuning.tau_w_e)
        self._w_c0_fixed = tuning.w_c0_fixed if tuning.mode is BandwidthMode.FIXED else None
        self._w_c0_min = tuning.w_c0_min
        self._w_c0_max = tuning.w_c0_max
        self.w_e_filtered = 0.0
        self.state = ObserverState(0.0, 0.0, 0.0, 0.0, self.bandwidth(0.0))

    def set_flux(self, psi_f: float) -> None:
        """Take an estimate of psi_f (Wb) for the back-EMF of the model (not the bandwidth)."""
        self._psi_over_l = psi_f / self.motor.L
        self._psi_f = psi_f

    def set_model(self, R: float, psi_f: float) -> None:
        """Take estimates of R (ohm) and psi_f (Wb) for the model (not the bandwidth)."""
        self._a = 1.0 - R * self.T_s / self.motor.L
        self._r_over_l = R / self.motor.L
        self.set_flux(psi_f)

    def reset(self, i_d: float, i_q: float, w_e: float = 0.0) -> None:
        """Start with the estimate on the measured currents (A) and no disturbance."""
        self.w_e_filtered = w_e
        self.state = ObserverState(i_d, i_q, 0.0, 0.0, self.bandwidth(w_e))

    def bandwidth(self, w_e_filtered: float) -> float:
        """The observer bandwidth w_c0 for a filtered electrical speed, rad/s (eq. 29)."""
        if self._w_c0_fixed is not None:
            return self._w_c0_fixed
        w = abs(w_e_filtered) * self._adaptive_k
        lo = self._w_c0_min
        hi = self._w_c0_max
        return lo if w < lo else hi if w > hi else w

    def step(
        self, i_d: float, i_q: float, w_e: float, u_d: float, u_q: float
    ) -> tuple[ObserverState, float]:
        """Predict t_(k+1) from the sample at t_k and the voltage applied over [t_k, t_(k+1)).

        Changes nothing; ``commit`` stores the result. Returns the new estimate and the new
        filtered w_e.

        Parameters
        ----------
        i_d, i_q : float
            Measured currents at t_k, A.
        w_e : float
            Electrical speed, rad/s.
        u_d, u_q : float
            Voltage applied over [t_k, t_(k+1)) (the previous period's limited command), V.
        """
        # The state unpacked once, ts * w_e computed once, ObserverState via tuple.__new__:
        # the same operations with fewer lookups (10 kHz).
        z1_d0, z1_q0, z2_d0, z2_q0, _ = self.state
        w_e_f0 = self.w_e_filtered
        w_e_f = w_e_f0 + self._alpha * (w_e - w_e_f0)
        w_c0 = self.bandwidth(w_e_f)
        ts = self.T_s
        a = self._a
        b = self._b
        beta1_ts = (2.0 * w_c0 - self._r_over_l) * ts
        beta2_ts = w_c0 * w_c0 * ts
        e_d = z1_d0 - i_d
        e_q = z1_q0 - i_q
        if abs(w_e) > self._exact_w:
            # Eq. 19's step written as the model's from the sample plus (a - beta1 T_s) e (the
            # error's own dynamics unchanged), with the exact model of the period for eq. 12's.
            m = self.motor
            p_d, p_q = exact_period(m.R, m.L_d, m.L_q, self._psi_f, w_e, ts).predict(
                i_d, i_q, u_d, u_q
            )
            z1_d = p_d + ts * z2_d0 + (a - beta1_ts) * e_d
            z1_q = p_q + ts * z2_q0 + (a - beta1_ts) * e_q
        else:
            ts_w_e = ts * w_e
            z1_d = a * z1_d0 + b * u_d + ts_w_e * i_q + ts * z2_d0 - beta1_ts * e_d
            z1_q = (
                a * z1_q0
                + b * u_q
                - ts_w_e * (i_d + self._psi_over_l)
                + ts * z2_q0
                - beta1_ts * e_q
            )
        state = _new_tuple(
            ObserverState, (z1_d, z1_q, z2_d0 - beta2_ts * e_d, z2_q0 - beta2_ts * e_q, w_c0)
        )
        return state, w_e_f

    def commit(self, state: ObserverState, w_e_filtered: float) -> None:
        """Store the estimate returned by ``step``."""
        self.state = state
        self.w_e_filtered = w_e_filtered
