"""The simulated two-level inverter: SVM hexagon limit and dead-time voltage error.

The inverter turns the commanded stationary-frame voltage into the voltage the motor really sees,
held constant over one period (zero-order hold: the plant integrates it as such).
"""

from __future__ import annotations

import math

from drive.control import (
    SQRT3,
    InverterParams,
    MotorParams,
    dead_time_error,
    hexagon_limit,
    inverse_clarke,
)
from sim_backend.plant import PmsmPlant


class Inverter:
    """Voltage-source inverter with space-vector modulation.

    Parameters
    ----------
    params : InverterParams
        DC link ``u_dc`` (V) and dead time ``t_dead`` (s).
    current_band : float
        Phase current below which the dead-time error fades out linearly, A. Physically the
        snubber and device capacitances make the error shrink near zero current; numerically a
        hard sign would chatter around zero crossings. 0.1 A by default (a few percent of the
        rated 14.3 A of Table 1's motor, a typical width of the real effect).
    motor : MotorParams, optional
        The motor the inverter drives: the band then widens where the period-held error
        would otherwise throw a small current through zero (Notes).

    Notes
    -----
    Per phase x in {a, b, c}, the dead time shifts the mean pole voltage by
    ``-sgn(i_x) u_dc t_dead / T_s`` (the current, not the gate signal, decides which diode
    conducts during the blanking interval), with ``sgn`` the smoothed sign above. The zero-sequence
    part of the three errors does not reach the motor; the amplitude-invariant Clarke transform of
    the three drops it. A phase whose modulator saturates does not switch and so has no dead-time
    error; that case is ignored (the error is added after the hexagon limit).

    Near zero current the real error acts on the instantaneous current: a phase current
    smaller than the change the dead interval's voltage makes (about ``u_dc t_dead / L``)
    reaches zero inside the interval and stays there while the diodes block, so the dead time
    damps a small current towards zero and never throws it through (zero-current clamping).
    Here the error is decided by the current at the start of the period and held over it;
    inside the band it is a resistance ``R_dt = (u_dc t_dead / T_s) / band`` in series, and
    held over a period it takes ``(1 - a) R_dt / R`` of the current away besides the decay
    ``a = exp(-R T_s / L)``. When that exceeds ``a + 1/2`` the held error throws the current
    through zero by more than half of it, every period: on a low-inductance motor it grows
    into an oscillation at half the sampling rate that no inverter makes (the 24 V outrunner
    with 2 us: about 0.5 A at any rate, with a 0.1 A band). With ``motor`` the band is
    therefore at least ``(u_dc t_dead / T_s) (1 - a) / ((a + 1/2) R)``, of the order of
    ``u_dc t_dead / L`` (0.68 A for the outrunner at 2 kHz), where the held error halves an
    in-band current and the current decays as it does with the real error. Where the 0.1 A
    band is wider already nothing changes (Table 1's motor: 0.064 A at 10 kHz, 0.067 A at
    1 kHz, both with 1.5 us).
    """

    def __init__(
        self,
        params: InverterParams,
        *,
        current_band: float = 0.1,
        motor: MotorParams | None = None,
    ) -> None:
        if not current_band > 0.0:
            raise ValueError(f"current_band must be positive, got {current_band!r}")
        self.params = params
        self.current_band = current_band
        self._r2 = params.u_dc * params.u_dc / 3.0
        self._u_dc = params.u_dc
        self._t_dead = params.t_dead
        self._motor = motor
        self._band_T_s = math.nan  # the period the cached band and dead-time error are for
        self._band = current_band
        self._du = 0.0

    def set_motor(self, motor: MotorParams) -> None:
        """The motor driven from now on (its R and L size the band near zero current)."""
        self._motor = motor
        self._band_T_s = math.nan

    def band(self, T_s: float) -> float:
        """Phase current below which the dead-time error fades out, A, at period ``T_s`` (s)."""
        if T_s != self._band_T_s:
            self._retime(T_s)
        return self._band

    def _retime(self, T_s: float) -> None:
        # The band and the dead-time error |u| = u_dc t_dead / T_s depend on the period only.
        self._band_T_s = T_s
        self._band = self.current_band
        self._du = 0.0
        t_dead = self.params.t_dead
        if t_dead > 0.0:
            du = self._du = self.params.u_dc * t_dead / T_s
            m = self._motor
            if m is not None:
                a = math.exp(-m.R * T_s / min(m.L_d, m.L_q))
                self._band = max(self.current_band, du * (1.0 - a) / ((a + 0.5) * m.R))

    def apply(
        self, u_ab_cmd: tuple[float, float], i_ab: tuple[float, float], T_s: float
    ) -> tuple[float, float]:
        """Voltage the inverter really applies over the coming period.

        Parameters
        ----------
        u_ab_cmd : tuple of float
            Commanded (u_alpha, u_beta), V.
        i_ab : tuple of float
            Stator current (i_alpha, i_beta) at the start of the period, A (decides the sign of
            the dead-time error).
        T_s : float
            Switching (= sampling) period, s: the dead time is a fraction t_dead / T_s of it.

        Returns
        -------
        tuple of float
            Applied (u_alpha, u_beta), V: the command limited to the hexagon of ``u_dc``, plus
            the dead-time error when ``t_dead > 0``.
        """
        u_alpha, u_beta = u_ab_cmd
        # Inside the inscribed circle (radius u_dc / sqrt 3) a vector is surely realisable: three
        # multiplications spare the hexagon test in the usual case.
        if u_alpha * u_alpha + u_beta * u_beta > self._r2:
            u_alpha, u_beta = hexagon_limit(u_alpha, u_beta, self._u_dc)
        if self._t_dead == 0.0:
            return u_alpha, u_beta
        if T_s != self._band_T_s:
            if not T_s > 0.0:
                raise ValueError(f"T_s must be positive, got {T_s!r}")
            self._retime(T_s)
        i_alpha, i_beta = i_ab
        e_alpha, e_beta = dead_time_error(i_alpha, i_beta, self._du, self._band)
        return u_alpha + e_alpha, u_beta + e_beta

    def dead_time_phase_errors(
        self, i_ab: tuple[float, float], T_s: float
    ) -> tuple[float, float, float]:
        """Dead-time error of each pole voltage, V (phases a, b, c), for a current i_ab (A)."""
        if not T_s > 0.0:
            raise ValueError(f"T_s must be positive, got {T_s!r}")
        du = self.params.u_dc * self.params.t_dead / T_s
        k = 1.0 / self.band(T_s)
        i_a, i_b, i_c = inverse_clarke(i_ab[0], i_ab[1])
        return (
            -du * max(-1.0, min(1.0, i_a * k)),
            -du * max(-1.0, min(1.0, i_b * k)),
            -du * max(-1.0, min(1.0, i_c * k)),
        )


TWO_THIRDS = 2.0 / 3.0
INV_SQRT3 = 1.0 / SQRT3
HIGH, LOW, DEAD = 0, 1, 2
"""A leg's state over a stretch of the period: upper switch on, lower switch on, both off."""


def _pole_voltages(
    states: list[int],
    clamped: list[bool],
    i_abc: tuple[float, ...],
    e_abc: tuple[float, ...],
    u_dc: float,
) -> list[float]:
    """Each leg's pole voltage above the negative rail, V, over a stretch in which no gate moves.

    A dead leg's diode follows its current (lower for i > 0, upper for i < 0); a dead leg whose
    current has reached zero floats at the voltage that keeps it there, ``1.5 e_x + (v_y + v_z)
    / 2`` (the phase voltage equal to its back-EMF), within the rails.
    """
    v = [0.0, 0.0, 0.0]
    for x in range(3):
        if states[x] == HIGH:
            v[x] = u_dc
        elif states[x] == DEAD and not clamped[x]:
            v[x] = 0.0 if i_abc[x] > 0.0 else u_dc
    for x in range(3):
        if states[x] == DEAD and clamped[x]:
            y, z = (x + 1) % 3, (x + 2) % 3
            v[x] = min(u_dc, max(0.0, 1.5 * e_abc[x] + 0.5 * (v[y] + v[z])))
    return v


class PwmInverter:
    """Center-aligned PWM switched within the period, with the dead time at every edge.

    An inverter model independent of the dead-time compensation's (``Inverter``): it steps the
    plant through the period from edge to edge, and the voltage during each blanking interval
    follows the phase current's actual trajectory (a current that reaches zero there stays
    clamped at zero). See docs/control.md, "The switched inverter".

    Parameters
    ----------
    params : InverterParams
        DC link ``u_dc`` (V) and dead time ``t_dead`` (s).

    Notes
    -----
    Duties from the min-max zero sequence (space-vector modulation) of the command limited to
    the hexagon; phase x is high over ``[T_s (1 - d_x) / 2, T_s (1 + d_x) / 2]`` of a carrier
    whose trough is the sampling instant, and each edge turns the incoming switch on ``t_dead``
    after the outgoing one turns off (a pulse shorter than ``t_dead`` never turns on; a leg at
    duty 0 or 1 does not switch). The floating leg's voltage is that of a surface motor (its
    back-EMF only; an interior motor's saliency is ignored there).
    """

    def __init__(self, params: InverterParams) -> None:
        self.params = params
        self._r2 = params.u_dc * params.u_dc / 3.0

    def set_motor(self, motor: MotorParams) -> None:
        """Nothing to do: the plant stepped through the period is the motor (same interface
        as ``Inverter``)."""

    def step(
        self, plant: PmsmPlant, u_ab_cmd: tuple[float, float], tau_load: float, T_s: float
    ) -> tuple[float, float]:
        """Switch over one period, stepping ``plant`` edge to edge.

        Returns
        -------
        tuple of float
            The period's mean applied (u_alpha, u_beta), V.
        """
        if not T_s > 0.0:
            raise ValueError(f"T_s must be positive, got {T_s!r}")
        u_dc = self.params.u_dc
        t_d = self.params.t_dead
        u_alpha, u_beta = u_ab_cmd
        if u_alpha * u_alpha + u_beta * u_beta > self._r2:
            u_alpha, u_beta = hexagon_limit(u_alpha, u_beta, u_dc)
        u_abc = inverse_clarke(u_alpha, u_beta)
        shift = 0.5 * u_dc - 0.5 * (max(u_abc) + min(u_abc))
        # Per leg: the times its gates change, and its state after each.
        edges: list[tuple[float, int, int]] = []
        start = [LOW, LOW, LOW]
        for x in range(3):
            d = min(1.0, max(0.0, (u_abc[x] + shift) / u_dc))
            if d >= 1.0 - 1e-12:
                start[x] = HIGH
                continue
            if d <= 1e-12:
                continue
            rise, fall = 0.5 * T_s * (1.0 - d), 0.5 * T_s * (1.0 + d)
            if t_d > 0.0:  # each edge opens a blanking interval of t_d
                edges.append((rise, x, DEAD))
                edges.append((fall, x, DEAD))
            if fall > rise + t_d:
                edges.append((rise + t_d, x, HIGH))
            if fall + t_d < T_s:
                edges.append((fall + t_d, x, LOW))
        edges.sort()
        states = start
        clamped = [False, False, False]
        t = 0.0
        sum_a = sum_b = 0.0
        for t_next, x, new in [*edges, (T_s, -1, LOW)]:
            while t_next - t > 1e-15:
                v, dt, crossed = self._stretch(plant, states, clamped, t_next - t)
                # Clarke of the pole voltages: the zero sequence does not reach the motor.
                ua = TWO_THIRDS * (v[0] - 0.5 * (v[1] + v[2]))
                ub = INV_SQRT3 * (v[1] - v[2])
                plant.step((ua, ub), tau_load, dt)
                sum_a += ua * dt
                sum_b += ub * dt
                t += dt
                if crossed >= 0:
                    clamped[crossed] = True
            if x >= 0:
                states[x] = new
                clamped[x] = False
        return sum_a / T_s, sum_b / T_s

    def _stretch(
        self, plant: PmsmPlant, states: list[int], clamped: list[bool], span: float
    ) -> tuple[list[float], float, int]:
        """The pole voltages from now on (V), how long they hold (s: up to ``span``, or until a
        dead leg's current reaches zero) and that leg (-1: none)."""
        st = plant.state
        m = plant.motor
        i_abc = inverse_clarke(st.i_alpha, st.i_beta)
        th = m.p * st.theta_m
        w_e = m.p * st.w_m
        e_abc = inverse_clarke(-w_e * m.psi_f * math.sin(th), w_e * m.psi_f * math.cos(th))
        v = _pole_voltages(states, clamped, i_abc, e_abc, self.params.u_dc)
        v_n = (v[0] + v[1] + v[2]) / 3.0
        dt, leg = span, -1
        for x in range(3):
            if states[x] != DEAD or clamped[x]:
                continue
            di = (v[x] - v_n - m.R * i_abc[x] - e_abc[x]) / m.L_d
            if di * i_abc[x] < 0.0 and -i_abc[x] / di < dt:
                dt, leg = -i_abc[x] / di, x
        return v, dt, leg
