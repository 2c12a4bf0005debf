"""Deadbeat model predictive current control (eq. 3), with or without the disturbance observer.

The law solves the discrete current model (eq. 12) for the voltage that brings the current to
its reference in one period. A digital drive applies that voltage one period late (docs/design.md's
timing contract), which eq. 3 ignores; ``DelayMode`` selects how this is handled
(docs/control.md, "Computation delay"). With the observer (eq. 18) the predicted current and the
disturbance come from the observer's one-step-ahead estimate z_1(k+1), z_2(k+1), which is at the
same time the delay compensation. Without it, ``integral`` adds integral action; where the rotor
turns far in a period the law solves the exact model of it (``drive.control.discretisation``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import NamedTuple

from drive.control.current_observer import CurrentDisturbanceObserver, ObserverState
from drive.control.discretisation import EXACT_ROTATION, exact_period
from drive.control.params import MotorParams
from drive.control.tuning import DelayMode

_new_tuple = tuple.__new__


class CurrentCommand(NamedTuple):
    """Output of the current controller for one period (a NamedTuple: built every period).

    Attributes
    ----------
    u_d, u_q : float
        Commanded dq voltage, V (before the inverter limit).
    g_d_hat, g_q_hat : float
        Disturbance estimates of eq. 17 used in eq. 18, A/s: the observer's, or the integral
        action's (0 with neither).
    w_c0 : float
        Current-observer bandwidth, rad/s (0 without the observer).
    observer : ObserverState | None
        The observer's new estimate, or the integral action's (its prediction of the next
        sample and its disturbance), stored by ``update``.
    w_e_filtered : float
        The observer's new filtered electrical speed, rad/s.
    """

    u_d: float
    u_q: float
    g_d_hat: float
    g_q_hat: float
    w_c0: float
    observer: ObserverState | None
    w_e_filtered: float


class DeadbeatCurrentController:
    """Deadbeat current control, baseline (eq. 3) or disturbance-compensated (eq. 18).

    Parameters
    ----------
    motor : MotorParams
        The controller's estimate of the motor.
    delay_mode : DelayMode
        How the computation delay is handled; the observer requires ``TWO_STEP``.
    T_s : float
        Sampling period, s.
    observer : CurrentDisturbanceObserver | None
        The disturbance observer of section 5, or None for the baseline.
    bandwidth : float or None
        Closed-loop bandwidth alpha_c, rad/s (``CurrentLoopTuning``); None is deadbeat.
    integral : bool
        Integral action without the observer (``CurrentLoopTuning.integral``): the disturbance
        g of eq. 17 estimated from the one-period prediction error at the loop's bandwidth;
        needs ``TWO_STEP`` and no observer.
    """

    def __init__(
        self,
        motor: MotorParams,
        delay_mode: DelayMode,
        T_s: float,
        observer: CurrentDisturbanceObserver | None = None,
        bandwidth: float | None = None,
        integral: bool = False,
    ) -> None:
        if observer is not None and delay_mode is not DelayMode.TWO_STEP:
            raise ValueError("the disturbance observer needs the two-step delay compensation")
        if integral and (observer is not None or delay_mode is not DelayMode.TWO_STEP):
            raise ValueError("integral action needs the two-step law and no observer")
        self.motor = motor
        self.delay_mode = delay_mode
        self.T_s = T_s
        self.observer = observer
        self.bandwidth = bandwidth
        # The fraction of the predicted error corrected per period: 1 is deadbeat.
        self.gain = 1.0 if bandwidth is None else 1.0 - math.exp(-bandwidth * T_s)
        if bandwidth is None:
            # Eq. 12 as printed: forward Euler, a = 1 - R T_s / L, b = T_s / L.
            a_d = 1.0 - motor.R * T_s / motor.L_d
            a_q = 1.0 - motor.R * T_s / motor.L_q
            b_d, b_q = T_s / motor.L_d, T_s / motor.L_q
        else:
            # The exact zero-order-hold model, a = exp(-R T_s / L), b = (1 - a) / R: at the
            # low rates a bandwidth is given for (R T_s / L up to 0.5) Euler's a is 18 % off.
            a_d = math.exp(-motor.R * T_s / motor.L_d)
            a_q = math.exp(-motor.R * T_s / motor.L_q)
            b_d = -math.expm1(-motor.R * T_s / motor.L_d) / motor.R
            b_q = -math.expm1(-motor.R * T_s / motor.L_q) / motor.R
        self._a_d, self._a_q = a_d, a_q
        self._b_d, self._b_q = b_d, b_q
        self._k_d = self.gain / b_d
        self._k_q = self.gain / b_q
        # The model's parameters as plain attributes: compute reads each every period.
        self._R = motor.R
        self._L_d = motor.L_d
        self._L_q = motor.L_q
        self._psi_f = motor.psi_f
        self._two_step = delay_mode is DelayMode.TWO_STEP
        self.integral = integral
        # The integral action's state: its prediction of this sample (None: none to compare
        # with, after a start or a lost period) and its disturbance estimate, A/s.
        self._integral: ObserverState | None = None
        self._integral_gain = self.gain / T_s
        self._exact_w = EXACT_ROTATION / T_s
        # The voltage being applied now, over [t_k, t_(k+1)): last period's limited command.
        self.u_d_prev = 0.0
        self.u_q_prev = 0.0

    def set_flux(self, psi_f: float) -> None:
        """Take an estimate of psi_f (Wb) for the back-EMF of the law and of its observer."""
        self._psi_f = psi_f
        if self.observer is not None:
            self.observer.set_flux(psi_f)

    def set_model(self, R: float, psi_f: float) -> None:
        """Take estimates of R (ohm) and psi_f (Wb) for the law's model and its observer's
        (the sensorless temperature's tracking): the discretisation as a law built on them."""
        law = DeadbeatCurrentController(
            replace(self.motor, R=R, psi_f=psi_f), self.delay_mode, self.T_s, None, self.bandwidth
        )
        self._a_d, self._a_q = law._a_d, law._a_q
        self._b_d, self._b_q = law._b_d, law._b_q
        self._k_d, self._k_q = law._k_d, law._k_q
        self._R = R
        self._psi_f = psi_f
        if self.observer is not None:
            self.observer.set_model(R, psi_f)

    def reset(self, i_d: float, i_q: float, w_e: float = 0.0) -> None:
        """Start from rest: no voltage in flight, the observer on the measured currents."""
        self.u_d_prev = 0.0
        self.u_q_prev = 0.0
        self._integral = None
        if self.observer is not None:
            self.observer.reset(i_d, i_q, w_e)

    def coast(self) -> None:
        """A period without a sample: the integral action has no prediction to compare the
        next sample with (its disturbance estimate stands)."""
        if self._integral is not None:
            self._integral = self._integral._replace(z1_d=math.nan)

    def compute(
        self,
        i_d: float,
        i_q: float,
        w_e: float,
        i_d_ref: float,
        i_q_ref: float,
        w_e_now: float | None = None,
    ) -> CurrentCommand:
        """The dq voltage for the currents measured at t_k and the reference, V.

        ``w_e`` is the electrical speed (rad/s) of the period the voltage is applied over,
        ``w_e_now`` that of the period in flight, which the prediction spans (None: ``w_e``).
        Changes nothing; call ``update`` with the voltage really applied.
        """
        w_p = w_e if w_e_now is None else w_e_now
        if abs(w_e) > self._exact_w:
            return self._compute_exact(i_d, i_q, w_e, w_p, i_d_ref, i_q_ref)
        R = self._R
        L_d = self._L_d
        L_q = self._L_q
        psi_f = self._psi_f
        i_d0, i_q0, g_d, g_q, w_c0, obs_state, w_e_f = self._start(i_d, i_q, w_p, False)
        # Eq. 3 (eq. 18 with the observer's g): u = L/T_s i* + (R - L/T_s) i0 + coupling - L g,
        # with the error term scaled by the loop's gain fraction (1: deadbeat) and L/T_s = 1/b.
        u_d = self._k_d * (i_d_ref - i_d0) + R * i_d0 - w_e * L_q * i_q0 - L_d * g_d
        u_q = self._k_q * (i_q_ref - i_q0) + R * i_q0 + w_e * (L_d * i_d0 + psi_f) - L_q * g_q
        # tuple.__new__ skips NamedTuple's Python-level __new__ (built every period).
        return _new_tuple(CurrentCommand, (u_d, u_q, g_d, g_q, w_c0, obs_state, w_e_f))

    def _compute_exact(
        self, i_d: float, i_q: float, w_e: float, w_p: float, i_d_ref: float, i_q_ref: float
    ) -> CurrentCommand:
        """``compute`` on the exact model of each period: the one in flight (``w_p``) for the
        prediction, the next (``w_e``) solved for the voltage that takes the currents a share
        ``gain`` of the way to the reference, less what the observer's disturbance adds."""
        R, L_d, L_q, psi_f, T_s = self._R, self._L_d, self._L_q, self._psi_f, self.T_s
        i_d0, i_q0, g_d, g_q, w_c0, obs_state, w_e_f = self._start(i_d, i_q, w_p, True)
        gain = self.gain
        u_d, u_q = exact_period(R, L_d, L_q, psi_f, w_e, T_s).solve(
            i_d0 + gain * (i_d_ref - i_d0) - T_s * g_d,
            i_q0 + gain * (i_q_ref - i_q0) - T_s * g_q,
            i_d0,
            i_q0,
        )
        return _new_tuple(CurrentCommand, (u_d, u_q, g_d, g_q, w_c0, obs_state, w_e_f))

    def _start(
        self, i_d: float, i_q: float, w_p: float, exact: bool
    ) -> tuple[float, float, float, float, float, ObserverState | None, float]:
        """What the law starts from: the currents the voltage in flight leads to and the
        disturbance (the observer's, the integral action's or none), with the bandwidth, the
        state to store and the observer's filtered w_e (``CurrentCommand``'s fields)."""
        observer = self.observer
        if observer is not None:
            obs_state, w_e_f = observer.step(i_d, i_q, w_p, self.u_d_prev, self.u_q_prev)
            return (*obs_state, obs_state, w_e_f)
        if self.integral:
            state = self._integral_step(i_d, i_q, w_p, exact)
            return (*state, state, 0.0)
        i_d0, i_q0 = self._prediction(i_d, i_q, w_p, exact)
        return i_d0, i_q0, 0.0, 0.0, 0.0, None, 0.0

    def _prediction(self, i_d: float, i_q: float, w_p: float, exact: bool) -> tuple[float, float]:
        """Where the voltage in flight takes the currents (the sample's without the two-step
        law): eq. 12 with the model's parameters, or the exact model of the period."""
        if not self._two_step:
            return i_d, i_q
        if exact:
            flight = exact_period(self._R, self._L_d, self._L_q, self._psi_f, w_p, self.T_s)
            return flight.predict(i_d, i_q, self.u_d_prev, self.u_q_prev)
        L_d, L_q = self._L_d, self._L_q
        return (
            self._a_d * i_d + self._b_d * (self.u_d_prev + w_p * L_q * i_q),
            self._a_q * i_q + self._b_q * (self.u_q_prev - w_p * (L_d * i_d + self._psi_f)),
        )

    def _integral_step(self, i_d: float, i_q: float, w_p: float, exact: bool) -> ObserverState:
        """The integral action's step: the disturbance g (A/s) moved by the share ``gain`` of
        what its prediction of this sample missed, (i - i_predicted) / T_s (held after a
        period without one), and the prediction of the next sample with g's share: T_s g on
        the exact model, b L g on eq. 12's, whose law cancels g with the voltage L g through
        the gain b (with the exact zero-order hold b, 8 % below T_s / L at R T_s / L = 0.17:
        T_s g there left that share of the disturbance to the proportional gain, 0.23 A on
        Table 1's motor under R 2x at 2 kHz)."""
        state = self._integral
        if state is None:
            g_d = g_q = 0.0
        elif math.isnan(state.z1_d):
            g_d, g_q = state.z2_d, state.z2_q
        else:
            k = self._integral_gain
            g_d = state.z2_d + k * (i_d - state.z1_d)
            g_q = state.z2_q + k * (i_q - state.z1_q)
        i_d0, i_q0 = self._prediction(i_d, i_q, w_p, exact)
        if exact:
            s_d = s_q = self.T_s
        else:
            s_d, s_q = self._b_d * self._L_d, self._b_q * self._L_q
        return _new_tuple(ObserverState, (i_d0 + s_d * g_d, i_q0 + s_q * g_q, g_d, g_q, 0.0))

    def update(self, cmd: CurrentCommand, u_d_applied: float, u_q_applied: float) -> None:
        """Store the voltage really applied (after the inverter limit) and the step of the
        observer or of the integral action."""
        self.u_d_prev = u_d_applied
        self.u_q_prev = u_q_applied
        if cmd.observer is None:
            return
        if self.observer is not None:
            self.observer.commit(cmd.observer, cmd.w_e_filtered)
        else:
            self._integral = cmd.observer
