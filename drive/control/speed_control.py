"""Speed controllers: the baseline PI and the simplified linear ADRC with its dual ESO.

Both are outer loops (``drive.control.outer_loop.OuterLoop``) on speed setpoints, the
setpoint's torque a feedforward. ``compute`` returns the i_q reference (limited) and changes
nothing; ``update`` moves the state with what really happened: the PI's integrator tracks the
limited reference (no windup at the current limit), and the ADRC observers take the current
that flows, measured, not the reference. A current loop is never ideal (a plant whose L is
2.5-4x the model's lags its reference by several periods); an ESO fed the reference takes that
lag for a disturbance and, at a high w0, goes unstable. Fed the flowing current it estimates
only what really acts on the shaft.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from drive.control.outer_loop import OuterCommand
from drive.control.params import RPM_PER_RAD_S, MotorParams
from drive.control.setpoint import Setpoint, SetpointKind
from drive.control.tuning import AdrcSpeedTuning, CurrentLimits, PiSpeedTuning, SpeedObserverKind

_new_tuple = tuple.__new__


class PiSpeedController:
    """Baseline PI speed controller with an i_q limit and tracking anti-windup.

    The paper's gains act on the speed error in r/min and give amperes (docs/control.md).

    Parameters
    ----------
    motor : MotorParams
        The controller's estimate of the motor (k_t of the torque feedforward).
    tuning : PiSpeedTuning
        kp (A per r/min) and ki (A per r/min s).
    limits : CurrentLimits
        The i_q limit.
    T_s : float
        Sampling period, s.
    """

    kind = SetpointKind.SPEED

    def __init__(
        self, motor: MotorParams, tuning: PiSpeedTuning, limits: CurrentLimits, T_s: float
    ) -> None:
        self.tuning = tuning
        self.limits = limits
        self.T_s = T_s
        self._kr = tuning.kp if tuning.kr is None else tuning.kr
        self._i_q_max = limits.i_q_max
        self._inv_k_t = 1.0 / motor.k_t
        self.integral = 0.0

    def reset(self, w_m: float, i_q: float = 0.0) -> None:
        """Start bumplessly from the present current (A) at the present speed (rad/s)."""
        self.integral = i_q - (self._kr - self.tuning.kp) * w_m * RPM_PER_RAD_S

    def compute(self, setpoint: Setpoint, theta_m: float, w_m: float) -> OuterCommand:
        """The i_q reference for a speed setpoint and a measured speed, rad/s."""
        del theta_m
        i_q = (
            (self._kr * setpoint.w_m - self.tuning.kp * w_m) * RPM_PER_RAD_S
            + self.integral
            + setpoint.tau * self._inv_k_t
        )
        # The limit as a conditional expression, and tuple.__new__ instead of NamedTuple's
        # __new__: no calls (built every period).
        lim = self._i_q_max
        i_q_ref = lim if i_q > lim else -lim if i_q < -lim else i_q
        return _new_tuple(OuterCommand, (i_q_ref, i_q, 0.0))

    def update(
        self,
        setpoint: Setpoint,
        theta_m: float,
        w_m: float,
        cmd: OuterCommand,
        i_q_applied: float,
        i_q: float,
    ) -> None:
        """Integrate, and track the applied reference (A) when the output was limited.

        ``i_q``, the measured current, is not used: the PI has no model of the current loop.
        """
        del theta_m, i_q
        e_rpm = (setpoint.w_m - w_m) * RPM_PER_RAD_S
        # Tracking with full gain: at the limit the integrator holds exactly what keeps the output
        # at the limit, so it resumes without windup when the error changes sign.
        self.integral += self.tuning.ki * self.T_s * e_rpm + (i_q_applied - cmd.i_q_unlimited)


class AdrcSpeedController:
    """Simplified linear ADRC of eqs. 5-8 with the dual ESO of eqs. 6-7.

    Observer 1 (eq. 6) is implemented without a numerical derivative: with
    z_s2 = zeta + 2 w0 e_s1 and d(zeta)/dt = w0^2 e_s1 it is the same system
    (docs/control.md), with poles at -0.27 w0 and -3.73 w0. Observer 2 (eq. 7) uses
    h = weight z_s2 + (1 - weight) z_2; the conventional LESO (eq. 10) is observer 2 alone
    with weight 0. Eq. 8: i_q = (kp (w* - w) - h) / b0.

    The four observer states x = [z_s1, zeta, z_1, z_2] form one linear system driven by the
    measured speed and the applied i_q; it is discretised exactly once at construction. The
    speed is a sampled continuous signal, so it gets a first-order (triangle) hold: with a
    zero-order hold the state lags the sample by half a period, and observer 1's
    2 w0 (w - z_s1) feed-through turns that lag into a 3 % gain error at 30 rad/s. The i_q
    reference really is held, so it gets a zero-order hold.

    Parameters
    ----------
    motor : MotorParams
        The controller's estimate of the motor (b0 = 1.5 p psi_f / J).
    tuning : AdrcSpeedTuning
        kp, w0, weight, observer kind.
    limits : CurrentLimits
        The i_q limit.
    T_s : float
        Sampling period, s.
    """

    kind = SetpointKind.SPEED

    def __init__(
        self, motor: MotorParams, tuning: AdrcSpeedTuning, limits: CurrentLimits, T_s: float
    ) -> None:
        self.tuning = tuning
        self.limits = limits
        self.T_s = T_s
        self.b0 = motor.b0
        self._inv_k_t = 1.0 / motor.k_t
        a_c, b_c, c_h, d_h = continuous_observer(self.b0, tuning)
        ad, gamma1, gamma2 = discretise_foh(a_c, b_c, T_s)
        # Causal form of the triangle hold on w (input 0): xi = x - Gamma2_w w.
        g2w = gamma2[:, 0]
        b_w = gamma1[:, 0] + ad @ g2w - g2w
        b_u = gamma1[:, 1]
        self._g2w = tuple(float(v) for v in g2w)
        # Plain tuples: the per-period update is 24 multiply-adds on floats.
        self._ad = tuple(tuple(float(v) for v in row) for row in ad)
        self._bd = tuple((float(bw), float(bu)) for bw, bu in zip(b_w, b_u, strict=True))
        self._c_h = c_h
        self._d_h = d_h + float(np.dot(c_h, g2w))
        self._i_q_max = limits.i_q_max
        self.x = [0.0] * 4

    def reset(self, w_m: float, i_q: float = 0.0) -> None:
        """Start with the observers at rest on the measured speed (rad/s)."""
        del i_q
        g = self._g2w
        self.x = [w_m - g[0] * w_m, -g[1] * w_m, w_m - g[2] * w_m, -g[3] * w_m]

    def balance(self, i_q: float) -> None:
        """Take for the disturbance the one the present current (A) balances, -b0 i_q, in
        both observers: at zero speed error eq. 8 then gives i_q again. A switch from another
        mode does it after ``reset`` (``DriveController.switch_outer_loop``); a start from
        the power stage off does not (no current flows)."""
        x = self.x
        f = -self.b0 * i_q
        # zeta and z_2 are the observers' disturbance states (h weighs them to one sum).
        x[1] += f
        x[3] += f

    def h(self, w_m: float) -> float:
        """The disturbance estimate h(t) used by the control law, rad/s^2."""
        c = self._c_h
        x = self.x
        return c[0] * x[0] + c[1] * x[1] + c[2] * x[2] + c[3] * x[3] + self._d_h * w_m

    def compute(self, setpoint: Setpoint, theta_m: float, w_m: float) -> OuterCommand:
        """The i_q reference of eq. 8 for a speed setpoint and a measured speed, rad/s."""
        del theta_m
        # h inline (the same sum), the limit as a conditional expression, and tuple.__new__
        # instead of NamedTuple's __new__.
        c = self._c_h
        x0, x1, x2, x3 = self.x
        f_hat = c[0] * x0 + c[1] * x1 + c[2] * x2 + c[3] * x3 + self._d_h * w_m
        i_q = (self.tuning.kp * (setpoint.w_m - w_m) - f_hat) / self.b0 + (
            setpoint.tau * self._inv_k_t
        )
        lim = self._i_q_max
        i_q_ref = lim if i_q > lim else -lim if i_q < -lim else i_q
        return _new_tuple(OuterCommand, (i_q_ref, i_q, f_hat))

    def update(
        self,
        setpoint: Setpoint,
        theta_m: float,
        w_m: float,
        cmd: OuterCommand,
        i_q_applied: float,
        i_q: float,
    ) -> None:
        """Advance the observers one period with the measured speed and current (A).

        ``i_q_applied`` (the limited reference) is not used: the observers take the current
        that flows, ``i_q``, so that a slow or saturated current loop is not mistaken for a
        load, and the reference's limit needs no anti-windup of its own.
        """
        del setpoint, theta_m, cmd, i_q_applied
        x0, x1, x2, x3 = self.x
        # Unrolled: a loop over rows costs twice as much in CPython.
        a0, a1, a2, a3 = self._ad
        b0, b1, b2, b3 = self._bd
        w, u = w_m, i_q
        self.x = [
            a0[0] * x0 + a0[1] * x1 + a0[2] * x2 + a0[3] * x3 + b0[0] * w + b0[1] * u,
            a1[0] * x0 + a1[1] * x1 + a1[2] * x2 + a1[3] * x3 + b1[0] * w + b1[1] * u,
            a2[0] * x0 + a2[1] * x1 + a2[2] * x2 + a2[3] * x3 + b2[0] * w + b2[1] * u,
            a3[0] * x0 + a3[1] * x1 + a3[2] * x2 + a3[3] * x3 + b3[0] * w + b3[1] * u,
        ]


def discretise_foh(
    a: np.ndarray, b: np.ndarray, T_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation of x' = A x + B u for a piecewise-linear u.

    x(k+1) = Phi x(k) + Gamma1 u(k) + Gamma2 (u(k+1) - u(k)); for a held u the last term is
    zero (zero-order hold). One matrix exponential of the block matrix
    [[A T, B T, 0], [0, 0, I], [0, 0, 0]] gives all three.

    Returns
    -------
    Phi, Gamma1, Gamma2
    """
    n, m = b.shape
    blk = np.zeros((n + 2 * m, n + 2 * m))
    blk[:n, :n] = a * T_s
    blk[:n, n : n + m] = b * T_s
    blk[n : n + m, n + m :] = np.eye(m)
    e = expm(blk)
    return e[:n, :n], e[:n, n : n + m], e[:n, n + m :]


def continuous_observer(
    b0: float, tuning: AdrcSpeedTuning
) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float, float], float]:
    """State-space model of the ADRC observers in continuous time.

    States [z_s1, zeta, z_1, z_2], inputs [w_m, u]; output h = C x + D w_m.

    Returns
    -------
    A, B, C, D
        ``A`` (4x4), ``B`` (4x2), the output row ``C`` and feedthrough ``D`` of h.
    """
    w0 = tuning.w0
    c = 0.0 if tuning.observer is SpeedObserverKind.LESO else tuning.weight
    # Observer 1 (eq. 6): z_s1' = z_s2 + 2 w0 e + b0 u, z_s2 = zeta + 2 w0 e, zeta' = w0^2 e,
    # e = w - z_s1. Observer 2 (eq. 7): z_1' = b0 u + 2 w0 e_1 + h, z_2' = w0^2 e_1,
    # h = c z_s2 + (1 - c) z_2, e_1 = w - z_1.
    a = np.array(
        [
            [-4.0 * w0, 1.0, 0.0, 0.0],
            [-(w0**2), 0.0, 0.0, 0.0],
            [-2.0 * c * w0, c, -2.0 * w0, 1.0 - c],
            [0.0, 0.0, -(w0**2), 0.0],
        ]
    )
    b = np.array(
        [
            [4.0 * w0, b0],
            [w0**2, 0.0],
            [2.0 * w0 + 2.0 * c * w0, b0],
            [w0**2, 0.0],
        ]
    )
    c_h = (-2.0 * c * w0, c, 0.0, 1.0 - c)
    d_h = 2.0 * c * w0
    return a, b, c_h, d_h
