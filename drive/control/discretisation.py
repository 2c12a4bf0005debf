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

import numpy as np
from scipy.linalg import expm

from drive.control.params import MotorParams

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
    Interior motor (L_d != L_q): the same from the exponential of the currents' model with the
    held voltage's rotation as two more states.
    """
    if L_d == L_q:
        a = math.exp(-R * T_s / L_d)
        r = cmath.exp(-0.5j * w_e * T_s)
        p = r * r * a
        b = -math.expm1(-R * T_s / L_d) / R
        return _of_complex(p, r * b, 1j * w_e * psi_f * (1.0 - p) / complex(R, w_e * L_d))
    # States i_d, i_q, v_d, v_q, 1: L di/dt = u - R i - w J L i - j w psi_f, v turns by -w_e.
    x = np.zeros((5, 5))
    x[0, 0], x[0, 1], x[0, 2] = -R / L_d, w_e * L_q / L_d, 1.0 / L_d
    x[1, 0], x[1, 1], x[1, 3], x[1, 4] = -w_e * L_d / L_q, -R / L_q, 1.0 / L_q, -w_e * psi_f / L_q
    x[2, 3], x[3, 2] = w_e, -w_e
    phi = expm(x * T_s)
    c, s = math.cos(0.5 * w_e * T_s), math.sin(0.5 * w_e * T_s)
    q = phi[0:2, 2:4] @ np.array([[c, -s], [s, c]])
    return PeriodModel(
        phi[0, 0], phi[0, 1], phi[1, 0], phi[1, 1],
        q[0, 0], q[0, 1], q[1, 0], q[1, 1],
        -phi[0, 4], -phi[1, 4],
    )  # fmt: skip


def motor_period(motor: MotorParams, psi_f: float, w_e: float, T_s: float) -> PeriodModel:
    """``exact_period`` for a motor model with the flux linkage ``psi_f`` (Wb) taken for its
    own (an estimate)."""
    return exact_period(motor.R, motor.L_d, motor.L_q, psi_f, w_e, T_s)
