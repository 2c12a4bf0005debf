"""The simulated PMSM: electrical (eq. 1) and mechanical (eq. 2) dynamics, one period at a time.

The plant holds the motor's *true* parameters (``drive.control.MotorParams``); controllers hold
their own estimates. Its state lives in the stationary frame. A surface motor is integrated in
closed form over the period (with substeps, ``substeps_for``, where the period is long), an
interior one by RK4; the method, its error and its cost are in docs/control.md
("The simulated plant").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drive.control import MotorParams, inverse_park, park

cos = math.cos
sin = math.sin

TWO_PI = 2.0 * math.pi


def _wrap_2pi(x: float) -> float:
    """Wrap to [0, 2 pi); ``%`` alone returns 2 pi for tiny negative x."""
    y = x % TWO_PI
    return 0.0 if y >= TWO_PI else y


# Largest R T / L, electromechanical w_n T (substeps_for) and electrical rotation w_e T, rad,
# that one closed-form step takes.
MAX_DECAY = 0.5
MAX_COUPLING = 0.3
MAX_ROTATION = 0.5


def _friction_terms(b: float, T: float) -> tuple[float, float]:
    """``1 - e^{-bT}`` and ``T - (1 - e^{-bT})/b``: the exact constant-torque mechanics."""
    x = b * T
    k_b = -math.expm1(-x)
    if x < 1e-2:
        # T - (1 - e^{-bT})/b cancels to ~bT^2/2; the series keeps full precision.
        return k_b, T * 0.5 * x * (1.0 - x / 3.0 + x * x / 12.0 - x * x * x / 60.0)
    return k_b, T - k_b / b


def substeps_for(motor: MotorParams, T_s: float) -> int:
    """Number of equal substeps the surface-motor step takes over a period ``T_s``.

    The closed form is exact for the currents at a given mean speed; what it approximates is
    the coupling through the speed within the step (the predictor's Taylor series of i_q and
    the first-order angle-lag corrections). Both stay small while the step is short against
    the electrical time constant (``R T / L <= MAX_DECAY``) and against the electromechanical
    mode, the back-EMF braking the rotor through the winding at
    ``w_n = sqrt(k_t p psi_f / (L J))`` (``w_n T <= MAX_COUPLING``). Table 1's motor at the
    paper's 10 kHz takes one step (``R T / L = 0.034``, ``w_n T = 0.017``).
    """
    L = motor.L_d
    w_n = math.sqrt(motor.k_t * motor.p * motor.psi_f / (L * motor.J))
    need = max(motor.R / L * T_s / MAX_DECAY, w_n * T_s / MAX_COUPLING)
    return max(1, math.ceil(need))


@dataclass(slots=True)
class PlantState:
    """Mutable state of the plant at one instant.

    Parameters
    ----------
    i_alpha, i_beta : float
        Stator current in the stationary frame, A (amplitude invariant: ``i_alpha = i_a``).
    w_m : float
        Mechanical angular speed, rad/s.
    theta_m : float
        Mechanical rotor angle, rad, in [0, 2 pi). Electrical angle is ``p * theta_m``.
    """

    i_alpha: float = 0.0
    i_beta: float = 0.0
    w_m: float = 0.0
    theta_m: float = 0.0


class PmsmPlant:
    """Surface or interior PMSM with rigid mechanics (eqs. 1-2).

    Parameters
    ----------
    motor : MotorParams
        True physical parameters of the simulated motor.
    state : PlantState, optional
        Initial state (copied into the plant's own ``state``); rest at angle zero if omitted.
    substeps : int
        RK4 steps per period for the interior (``L_d != L_q``) case; ignored for ``L_d == L_q``.

    Notes
    -----
    Equations, rotor frame, with ``w_e = p w_m`` and ``theta_e = p theta_m``::

        L_d di_d/dt = u_d - R i_d + w_e L_q i_q                                (eq. 1)
        L_q di_q/dt = u_q - R i_q - w_e L_d i_d - w_e psi_f                    (eq. 1)
        T_e = 1.5 p (psi_f i_q + (L_d - L_q) i_d i_q)                          (eq. 2)
        J dw_m/dt = T_e - tau_load - B w_m,   dtheta_m/dt = w_m                (eq. 2)

    ``tau_load`` is a signed torque subtracted as in eq. 2: positive brakes positive rotation and
    drives negative rotation. It does not follow the sign of the speed; a brake that always opposes
    motion is the caller's ``copysign(tau, w_m)``. With ``L_d == L_q`` the reluctance term vanishes
    and eq. 1 reduces to the paper's form.
    """

    def __init__(
        self, motor: MotorParams, state: PlantState | None = None, *, substeps: int = 4
    ) -> None:
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        self._substeps = int(substeps)
        self._state = PlantState()
        if state is not None:
            self.reset(state)
        self._motor = motor
        self._cached_T_s = math.nan
        self._coef: tuple[float, ...] = ()
        self._n_sub = self._n_min = 1
        self._sub_per_speed = 0.0
        self._k_b_period = self._h_b_period = 0.0
        self._surface = motor.L_d == motor.L_q

    @property
    def state(self) -> PlantState:
        """The live state (mutable in place; the object itself is fixed, see ``reset``)."""
        return self._state

    def reset(self, state: PlantState) -> None:
        """Copy ``state`` into the live state (theta_m wrapped to [0, 2 pi))."""
        st = self._state
        st.i_alpha = float(state.i_alpha)
        st.i_beta = float(state.i_beta)
        st.w_m = float(state.w_m)
        st.theta_m = _wrap_2pi(float(state.theta_m))

    # -- parameters -------------------------------------------------------------------------

    @property
    def motor(self) -> MotorParams:
        """True parameters in force now."""
        return self._motor

    def set_motor(self, motor: MotorParams) -> None:
        """Replace the true parameters from the next step on.

        Currents, speed and angle are kept as they are (currents, not flux linkages, are
        continuous), which is how a parameter profile describes a drifting motor.
        """
        self._motor = motor
        self._cached_T_s = math.nan

    def _period(self, T_s: float) -> None:
        # Per (motor, T_s): the substeps the motor needs at any speed, the speed above which
        # the rotation needs more, the period's friction terms for step_open, and the
        # coefficients of the substep.
        if not T_s > 0.0:
            raise ValueError(f"T_s must be positive, got {T_s!r}")
        m = self._motor
        self._n_min = substeps_for(m, T_s)
        self._sub_per_speed = m.p * T_s / MAX_ROTATION
        self._k_b_period, self._h_b_period = _friction_terms(m.B / m.J, T_s)
        self._coefficients(T_s, self._n_min)

    def _coefficients(self, period: float, n_sub: int) -> tuple[float, ...]:
        # Exponentials that depend only on the parameters and the substep: computed once per
        # (motor, T_s, substeps), not per step.
        m = self._motor
        T_s = period / n_sub
        a = m.R / m.L_d
        b = m.B / m.J
        k_b, h_b = _friction_terms(b, T_s)
        psi_l = m.psi_f / m.L_d
        k_t = 1.5 * m.p * m.psi_f
        aT = a * T_s
        TT = T_s * T_s
        self._coef = (
            a,
            math.exp(-aT),
            1.0 / m.R,
            psi_l,
            k_t,
            float(m.p),
            m.B,
            m.J,
            k_b,
            h_b,
            aT,
            TT,
            TT / (12.0 * m.J),
            # Products of constants that step's expressions start with (left to right), so
            # that step computes each as it always did, only once per (motor, T_s).
            0.5 * T_s,
            TT / 6.0,
            k_t * T_s,
            psi_l * (1.0 - 0.5 * aT),
            aT * psi_l,
            b,
        )
        self._cached_T_s = period
        self._n_sub = n_sub
        self._surface = m.L_d == m.L_q
        return self._coef

    # -- derived quantities -----------------------------------------------------------------

    @property
    def theta_e(self) -> float:
        """Electrical angle ``p * theta_m`` in [0, 2 pi), rad."""
        return _wrap_2pi(self._motor.p * self._state.theta_m)

    @property
    def w_e(self) -> float:
        """Electrical angular speed ``p * w_m``, rad/s."""
        return self._motor.p * self._state.w_m

    @property
    def i_dq(self) -> tuple[float, float]:
        """Stator current in the rotor frame (i_d, i_q), A."""
        s = self._state
        return park(s.i_alpha, s.i_beta, self._motor.p * s.theta_m)

    @property
    def torque(self) -> float:
        """Instantaneous electromagnetic torque T_e, N m (eq. 2 plus reluctance term)."""
        m = self._motor
        i_d, i_q = self.i_dq
        return 1.5 * m.p * (m.psi_f + (m.L_d - m.L_q) * i_d) * i_q

    # -- dynamics ---------------------------------------------------------------------------

    def step(self, u_ab: tuple[float, float], tau_load: float, T_s: float) -> None:
        """Advance the state by one period with the voltage held constant over it.

        Parameters
        ----------
        u_ab : tuple of float
            Stationary-frame voltage (u_alpha, u_beta) actually applied over the period, V
            (zero-order hold of the inverter).
        tau_load : float
            Load torque over the period, N m, signed and subtracted as in eq. 2.
        T_s : float
            Length of the period, s.
        """
        # One function body for the hot surface-motor path, in real arithmetic: at ~30 ns per
        # Python operation a helper call or a complex() is worth avoiding (``drive bench
        # loop`` measures the step). Each complex operation of the closed form is written out
        # as CPython evaluates it (products (a c - b d, a d + b c), quotients by Smith's
        # method, the same operands in the same order), so the floats are the same; only the
        # sign of an exact zero may differ where a float meets a complex.
        if T_s != self._cached_T_s:
            self._period(T_s)
        if not self._surface:
            self._step_rk4(u_ab, tau_load, T_s)
            return
        st = self._state
        # A period longer than one closed-form step resolves (substeps_for, and MAX_ROTATION
        # at the present speed) is taken in equal substeps at the same voltage.
        n_sub = self._n_min
        x = abs(st.w_m) * self._sub_per_speed
        if x > n_sub:
            n_sub = math.ceil(x)
        if n_sub != self._n_sub:
            self._coefficients(T_s, n_sub)
        (
            a,
            e_a,
            inv_r,
            psi_l,
            k_t,
            p,
            B,
            J,
            k_b,
            h_b,
            aT,
            TT,
            shape_j,
            half_T,
            TT_6,
            k_t_T,
            psi_lag,
            aT_psi_l,
            B_J,
        ) = self._coef
        T = T_s / n_sub if n_sub > 1 else T_s
        for _ in range(n_sub):
            w0 = st.w_m
            th0 = p * st.theta_m
            c0 = cos(th0)  # rot0 = e^{j theta_e0}
            s0 = sin(th0)
            # Rotor frame at the start of the period: i0 = i_ab rot0*, u0r = u_ab rot0* / R.
            i_alpha = st.i_alpha
            i_beta = st.i_beta
            id0 = i_alpha * c0 + i_beta * s0
            iq0 = i_beta * c0 - i_alpha * s0
            u_alpha, u_beta = u_ab
            ur = (u_alpha * c0 + u_beta * s0) * inv_r
            ui = (u_beta * c0 - u_alpha * s0) * inv_r
            te0 = k_t * iq0

            # Predictor: second-order Taylor series of i_q(t), only to get the mean speed to about
            # 1e-5 rad/s (the corrector depends on it by psi_f T / L = 2e-3 A per rad/s). From
            # di/dt = -(a + j w_e) i + a (u0/R) e^{-j w_e t} - j w_e psi_f/L, a = R/L.
            w_e = p * w0
            acc_e = p * (te0 - tau_load - B * w0) / J
            aur = a * ur
            d1d = aur - a * id0 + w_e * iq0
            id0_psi = id0 + psi_l
            d1q = a * ui - a * iq0 - w_e * id0_psi
            d2q = -a * d1q - w_e * (d1d + aur) - acc_e * id0_psi
            iq_mean = iq0 + half_T * d1q + TT_6 * d2q
            w_inf = (k_t * iq_mean - tau_load) / B
            dw = w_inf - w0
            # The torque's shape (below) needs only a rough end value: first order.
            w0_T = w0 * T
            dtheta = w0_T + dw * h_b - k_t_T * d1q * shape_j

            # Corrector: with w_e the exact mean speed, theta_e0 + w_e t matches the true angle at
            # both ends of the period and eq. 1 has the closed form of the module docstring.
            wT = p * dtheta
            acc_e = p * dw * k_b / T
            cw = cos(wT)  # e^{-j w_e T} = cw - j sw
            sw = sin(wT)
            Er = e_a * cw  # E = e^{-(a + j w_e) T}
            neg_sw = -sw
            Ei = e_a * neg_sw
            nr = 1.0 - Er  # 1 - E
            ni = 0.0 - Ei
            # Period mean of e^{-(a + j w_e) t}, m1 = (1 - E) / sT with sT = aT + j wT, and the
            # particular solution of the back-EMF forcing c_psi = -j wT psi_l / sT (A); aT > 0.
            c_im = -wT * psi_l
            if aT >= abs(wT):
                ratio = wT / aT
                denom = aT + wT * ratio
                m1r = (nr + ni * ratio) / denom
                m1i = (ni - nr * ratio) / denom
                cpr = c_im * ratio / denom
                cpi = c_im / denom
            else:
                ratio = aT / wT
                denom = aT * ratio + wT
                m1r = (nr * ratio + ni) / denom
                m1i = (ni * ratio - nr) / denom
                cpr = c_im / denom
                cpi = c_im * ratio / denom
            # Period mean of e^{-j w_e t} (series near w_e T = 0).
            if -1e-3 < wT < 1e-3:
                x2 = wT * wT
                m2r = 1.0 - x2 / 6.0 + x2 * x2 / 120.0
                m2i = wT * (x2 / 24.0 - 0.5)
            else:
                m2r = sw / wT
                m2i = (cw - 1.0) / wT
            # i_mean = i0 m1 + u0r (m2 - m1) + c_psi (1 - m1)
            dmr = m2r - m1r
            dmi = m2i - m1i
            omr = 1.0 - m1r
            omi = 0.0 - m1i
            im_r = id0 * m1r - iq0 * m1i + (ur * dmr - ui * dmi) + (cpr * omr - cpi * omi)
            im_i = id0 * m1i + iq0 * m1r + (ur * dmi + ui * dmr) + (cpr * omi + cpi * omr)
            # Under acceleration the true angle lags the linear one by 0.5 acc_e t (T - t), and i_q
            # is psi_f/L = 20 A/rad sensitive to it (4e-4 A at rated torque): first-order correction
            # -lag * (i_d + psi_f/L) from the frame, and the lag's small effect on the flux via R.
            c_lag = acc_e * TT / 12.0
            iq_mean = im_i + c_lag * (im_r + psi_lag)
            c_lag *= aT_psi_l
            # i_end_r = i0 E + u0r (ej - E) + c_psi (1 - E) - c_lag (0.5 wT + j)
            ar = cw - Er
            ai = neg_sw - Ei
            er = (
                id0 * Er
                - iq0 * Ei
                + (ur * ar - ui * ai)
                + (cpr * nr - cpi * ni)
                - c_lag * (0.5 * wT)
            )
            ei = id0 * Ei + iq0 * Er + (ur * ai + ui * ar) + (cpr * ni + cpi * nr) - c_lag
            # Mechanics at the mean torque, exact for a constant torque (w -> w_inf at rate B/J).
            # The angle also depends on the torque's shape: a quadratic torque through its start,
            # mean and end values adds (te0 - te_end) T^2 / 12J, and friction on that extra angle
            # takes B/J of it off the speed.
            w_inf = (k_t * iq_mean - tau_load) / B
            dw = w_inf - w0
            d_shape = (te0 - k_t * ei) * shape_j
            # Back to alpha-beta at the end angle theta_e0 + w_e T: i_end_r rot0 e^{j w_e T}.
            tr = er * c0 - ei * s0
            ti = er * s0 + ei * c0
            st.i_alpha = tr * cw - ti * sw
            st.i_beta = tr * sw + ti * cw
            st.w_m = w0 + dw * k_b - B_J * d_shape
            th = (st.theta_m + w0_T + dw * h_b + d_shape) % TWO_PI
            st.theta_m = 0.0 if th >= TWO_PI else th

    def step_open(self, tau_load: float, T_s: float, *, hold_speed: bool = False) -> None:
        """Advance one period with every inverter switch open (power stage off).

        With the gates off the phases can only conduct through the freewheeling diodes, and
        they do so only while the line back-EMF ``sqrt(3) p w_m psi_f`` exceeds the DC link:
        4250 r/min for Table 1's motor on 540 V, above the ECU's overspeed limit, so in this
        machine's range the currents are zero and no torque is produced. The current present
        when the switches open is taken to vanish at once: through the diodes against the DC
        link it falls at about ``u_dc / L`` = 64 kA/s, a couple of periods, which this model
        does not resolve.

        Parameters
        ----------
        tau_load : float
            Load torque over the period, N m, signed and subtracted as in eq. 2; with
            ``hold_speed`` the dynamometer holds the speed instead and it is not used.
        T_s : float
            Length of the period, s.
        hold_speed : bool
            The dynamometer holds the present speed: ``w_m`` is kept and the angle advances
            at it. Otherwise the rotor coasts under friction and ``tau_load`` (exact solution
            of ``J dw_m/dt = -tau_load - B w_m``).
        """
        if T_s != self._cached_T_s:
            self._period(T_s)
        st = self._state
        st.i_alpha = 0.0
        st.i_beta = 0.0
        w0 = st.w_m
        if hold_speed:
            th = (st.theta_m + w0 * T_s) % TWO_PI
        else:
            B = self._motor.B
            k_b = self._k_b_period
            h_b = self._h_b_period
            # Same exact constant-torque mechanics as step(), with zero electrical torque.
            dw = -tau_load / B - w0
            st.w_m = w0 + dw * k_b
            th = (st.theta_m + w0 * T_s + dw * h_b) % TWO_PI
        st.theta_m = 0.0 if th >= TWO_PI else th

    def _step_rk4(self, u_ab: tuple[float, float], tau_load: float, T_s: float) -> None:
        m = self._motor
        R, L_d, L_q, psi_f, J, B = m.R, m.L_d, m.L_q, m.psi_f, m.J, m.B
        p = float(m.p)
        k_t = 1.5 * p * psi_f
        k_r = 1.5 * p * (L_d - L_q)
        u_a, u_b = u_ab
        cos, sin = math.cos, math.sin

        def f(i_d: float, i_q: float, w: float, th: float) -> tuple[float, float, float, float]:
            c = cos(p * th)
            s = sin(p * th)
            u_d = c * u_a + s * u_b
            u_q = -s * u_a + c * u_b
            w_e = p * w
            return (
                (u_d - R * i_d + w_e * L_q * i_q) / L_d,
                (u_q - R * i_q - w_e * (L_d * i_d + psi_f)) / L_q,
                ((k_t + k_r * i_d) * i_q - tau_load - B * w) / J,
                w,
            )

        st = self._state
        th = st.theta_m
        i_d, i_q = park(st.i_alpha, st.i_beta, p * th)
        w = st.w_m
        h = T_s / self._substeps
        for _ in range(self._substeps):
            k1 = f(i_d, i_q, w, th)
            k2 = f(
                i_d + 0.5 * h * k1[0],
                i_q + 0.5 * h * k1[1],
                w + 0.5 * h * k1[2],
                th + 0.5 * h * k1[3],
            )
            k3 = f(
                i_d + 0.5 * h * k2[0],
                i_q + 0.5 * h * k2[1],
                w + 0.5 * h * k2[2],
                th + 0.5 * h * k2[3],
            )
            k4 = f(i_d + h * k3[0], i_q + h * k3[1], w + h * k3[2], th + h * k3[3])
            g = h / 6.0
            i_d += g * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            i_q += g * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            w += g * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            th += g * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
        st.i_alpha, st.i_beta = inverse_park(i_d, i_q, p * th)
        st.w_m = w
        st.theta_m = _wrap_2pi(th)
