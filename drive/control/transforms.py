"""Clarke and Park transforms and the space-vector hexagon limit, on plain floats.

Plain floats rather than NumPy 2-vectors: the per-period path runs at 10 kHz, where NumPy's
call overhead on 2-element arrays costs about ten times the arithmetic.
"""

from __future__ import annotations

import math

SQRT3 = math.sqrt(3.0)
INV_SQRT3 = 1.0 / SQRT3
HALF_SQRT3 = 0.5 * SQRT3
TWO_THIRDS = 2.0 / 3.0


def clarke(i_a: float, i_b: float) -> tuple[float, float]:
    """Phase currents a and b (with i_c = -i_a - i_b) to alpha-beta, amplitude invariant."""
    return i_a, (i_a + 2.0 * i_b) * INV_SQRT3


def inverse_clarke(x_alpha: float, x_beta: float) -> tuple[float, float, float]:
    """Alpha-beta to the three phase quantities a, b, c, amplitude invariant."""
    half_sqrt3_beta = HALF_SQRT3 * x_beta
    return x_alpha, -0.5 * x_alpha + half_sqrt3_beta, -0.5 * x_alpha - half_sqrt3_beta


def park(x_alpha: float, x_beta: float, theta_e: float) -> tuple[float, float]:
    """Stationary alpha-beta to rotor dq at electrical angle theta_e (rad)."""
    c = math.cos(theta_e)
    s = math.sin(theta_e)
    return c * x_alpha + s * x_beta, -s * x_alpha + c * x_beta


def inverse_park(x_d: float, x_q: float, theta_e: float) -> tuple[float, float]:
    """Rotor dq at electrical angle theta_e (rad) to stationary alpha-beta."""
    c = math.cos(theta_e)
    s = math.sin(theta_e)
    return c * x_d - s * x_q, s * x_d + c * x_q


def hexagon_limit(u_alpha: float, u_beta: float, u_dc: float) -> tuple[float, float]:
    """Scale a voltage vector back onto the SVM hexagon, keeping its direction.

    The hexagon of a two-level inverter with DC link ``u_dc`` has vertices of length 2/3 u_dc
    and an inscribed circle of radius u_dc / sqrt(3). A vector inside is returned unchanged; a
    vector outside is shortened along its own direction (minimum phase error).

    Returns
    -------
    tuple of float
        The realisable (u_alpha, u_beta), V.
    """
    # In the phase frame the hexagon is max(u_x) - min(u_x) <= u_dc over the three phases.
    # inverse_clarke and max/min of three, inline (the same operations, in the same order): two
    # calls and a tuple cost more than the arithmetic.
    half_sqrt3_beta = HALF_SQRT3 * u_beta
    half_alpha = -0.5 * u_alpha
    hi = lo = u_alpha
    u_b = half_alpha + half_sqrt3_beta
    if u_b > hi:
        hi = u_b
    elif u_b < lo:
        lo = u_b
    u_c = half_alpha - half_sqrt3_beta
    if u_c > hi:
        hi = u_c
    elif u_c < lo:
        lo = u_c
    span = hi - lo
    if span <= u_dc:
        return u_alpha, u_beta
    k = u_dc / span
    return u_alpha * k, u_beta * k


def dead_time_error(i_alpha: float, i_beta: float, du: float, band: float) -> tuple[float, float]:
    """Mean voltage error of an inverter's dead time, alpha-beta, V.

    Per phase x the dead time shifts the mean pole voltage by -sgn(i_x) du, du = u_dc t_dead /
    T_s (the current, not the gate signal, decides which diode conducts while both switches are
    off); sgn fades out linearly below ``band`` amperes. The zero sequence of the three errors
    does not reach the motor and the amplitude-invariant Clarke transform drops it.
    """
    k = 1.0 / band
    half_sqrt3_beta = HALF_SQRT3 * i_beta  # inverse_clarke, inline
    half_alpha = -0.5 * i_alpha
    s_a = i_alpha * k
    s_b = (half_alpha + half_sqrt3_beta) * k
    s_c = (half_alpha - half_sqrt3_beta) * k
    s_a = 1.0 if s_a > 1.0 else (-1.0 if s_a < -1.0 else s_a)
    s_b = 1.0 if s_b > 1.0 else (-1.0 if s_b < -1.0 else s_b)
    s_c = 1.0 if s_c > 1.0 else (-1.0 if s_c < -1.0 else s_c)
    neg_du = -du
    return neg_du * TWO_THIRDS * (s_a - 0.5 * (s_b + s_c)), neg_du * INV_SQRT3 * (s_b - s_c)


def wrap_angle(x: float) -> float:
    """Wrap an angle to [-pi, pi), rad."""
    return (x + math.pi) % (2.0 * math.pi) - math.pi
