"""The exact zero-order-hold model of one period of the dq currents, for a rotor that turns far
in a period.

Eq. 12 takes the rotor frame's turn over a period to first order in w_e T_s. Where the control
rate is less than ``EXACT_RATE_RATIO`` times the electrical frequency, the current law and its
observer take this model instead: the currents' closed form over a period whose voltage the
inverter holds in the stationary frame, its rotor-frame value at the middle of the period
(docs/control.md, "The exact discretisation").
"""

from __future__ import annotations

import cmath
import math
from typing import NamedTuple

EXACT_RATE_RATIO = 20.0
"""f_s / f_e below which the exact model replaces eq. 12: there the rotor turns more than
2 pi / 20 = 0.31 rad a period, and eq. 12's cross-coupling is (w_e T_s)^2 / 2 = 5 % off."""
EXACT_ROTATION = 2.0 * math.pi / EXACT_RATE_RATIO
"""|w_e| T_s above which the exact model is used, rad."""


class PeriodModel(NamedTuple):
    """i(k+1) = P i(k) + Q u - s over one period, real 2x2 in (d, q), row by row.

    ``u`` is the voltage's rotor-frame value at the middle of the period (the stationary-frame
    voltage held over it, turned back by the angle there), ``s`` the back-EMF's share.
    """

    p_dd: float
    p_dq: float
    p_qd: float
    p_qq: float
    q_dd: float
    q_dq: float
    q_qd: float
    q_qq: float
    s_d: float
    s_q: float

    def predict(self, i_d: float, i_q: float, u_d: float, u_q: float) -> tuple[float, float]:
        """The currents at the end of the period from those at its start (A) and the voltage
        (V)."""
        return (
            self.p_dd * i_d + self.p_dq * i_q + self.q_dd * u_d + self.q_dq * u_q - self.s_d,
            self.p_qd * i_d + self.p_qq * i_q + self.q_qd * u_d + self.q_qq * u_q - self.s_q,
        )

    def solve(self, i_d1: float, i_q1: float, i_d0: float, i_q0: float) -> tuple[float, float]:
        """The voltage (V) that takes the currents from i_0 to i_1 (A) over the period."""
        r_d = i_d1 - self.p_dd * i_d0 - self.p_dq * i_q0 + self.s_d
        r_q = i_q1 - self.p_qd * i_d0 - self.p_qq * i_q0 + self.s_q
        det = self.q_dd * self.q_qq - self.q_dq * self.q_qd
        return (
            (self.q_qq * r_d - self.q_dq * r_q) / det,
            (self.q_dd * r_q - self.q_qd * r_d) / det,
        )


def _of_complex(p: complex, q: complex, s: complex) -> PeriodModel:
    # x + j y acting on (d, q) is the matrix [[x, -y], [y, x]].
    return PeriodModel(
        p.real, -p.imag, p.imag, p.real, q.real, -q.imag, q.imag, q.real, s.real, s.imag
    )


def exact_period(
    R: float, L_d: float, L_q: float, psi_f: float, w_e: float, T_s: float
) -> PeriodModel:
    """The exact model of a period at a constant electrical speed ``w_e`` (rad/s).

    Surface motor, in complex form (x = x_d + j x_q), a = exp(-R T_s / L), b = (1 - a) / R,
    r = exp(-j w_e T_s / 2): P = r^2 a, Q = r b, s = j w_e psi_f (1 - r^2 a) / (R + j w_e L).
    Interior motor (L_d != L_q): exp(M T_s) of the currents' model in closed form, the held
    voltage's share from a Sylvester equation, the EMF's from M^-1 (exp(M T_s) - I).
    """
    if L_d == L_q:
        a = math.exp(-R * T_s / L_d)
        r = cmath.exp(-0.5j * w_e * T_s)
        p = r * r * a
        b = -math.expm1(-R * T_s / L_d) / R
        return _of_complex(p, r * b, 1j * w_e * psi_f * (1.0 - p) / complex(R, w_e * L_d))
    # L di/dt = u - R i - w_e J L i - j w_e psi_f in real form: di/dt = M i + N v - c, with
    # the held voltage v(t) = Rot(-w_e t) v(0) in the rotor frame, v(0) = Rot(w_e T_s / 2) u.
    m11, m12, m21, m22 = -R / L_d, w_e * L_q / L_d, -w_e * L_d / L_q, -R / L_q
    # exp(M T) by Cayley-Hamilton: exp(sig T) (cosh(d T) I + sinh(d T) / d (M - sig I)).
    sig = 0.5 * (m11 + m22)
    d = cmath.sqrt((0.5 * (m11 - m22)) ** 2 + m12 * m21)
    ch = cmath.cosh(d * T_s).real
    sh = T_s if d == 0 else (cmath.sinh(d * T_s) / d).real
    e = math.exp(sig * T_s)
    p11, p12 = e * (ch + sh * (m11 - sig)), e * sh * m12
    p21, p22 = e * sh * m21, e * (ch + sh * (m22 - sig))
    # The voltage's share X = int_0^T exp(M (T - t)) N Rot(-w_e t) dt solves the Sylvester
    # equation M X - X K = exp(M T) N - N Rot(-w_e T), K = -w_e J; with z = x_0 + j x_1 (its
    # columns) that is (M - j w_e) z = c_0 + j c_1.
    n1, n2 = 1.0 / L_d, 1.0 / L_q
    c, s = math.cos(w_e * T_s), math.sin(w_e * T_s)
    r1 = complex(n1 * (p11 - c), p12 * n2 - n1 * s)
    r2 = complex(p21 * n1 + n2 * s, n2 * (p22 - c))
    a11, a22 = complex(m11, -w_e), complex(m22, -w_e)
    det = a11 * a22 - m12 * m21
    z1 = (a22 * r1 - m12 * r2) / det
    z2 = (a11 * r2 - m21 * r1) / det
    c, s = math.cos(0.5 * w_e * T_s), math.sin(0.5 * w_e * T_s)
    # The EMF's share int_0^T exp(M t) dt (0, w_e psi_f / L_q) = M^-1 (exp(M T) - I) (...).
    g = w_e * psi_f / L_q
    det_m = m11 * m22 - m12 * m21
    e1, e2 = p12 * g, (p22 - 1.0) * g
    return PeriodModel(
        p11, p12, p21, p22,
        z1.real * c + z1.imag * s, z1.imag * c - z1.real * s,
        z2.real * c + z2.imag * s, z2.imag * c - z2.real * s,
        (m22 * e1 - m12 * e2) / det_m, (m11 * e2 - m21 * e1) / det_m,
    )  # fmt: skip
