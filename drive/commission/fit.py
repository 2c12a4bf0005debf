"""Least-squares fits of the commissioning steps, on NumPy arrays: plain numbers in and out.

Every fit uses many samples, so that the current sensors' noise and the encoder's quantisation
average out, and each is linear in its unknowns (no iteration, no starting guess).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def line_fit(x: Sequence[float], y: Sequence[float]) -> tuple[float, float]:
    """Slope and intercept of the least-squares line ``y = slope x + intercept``.

    Raises
    ------
    ValueError
        With fewer than two distinct x values (no slope to speak of).
    """
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    if xa.size < 2 or float(np.ptp(xa)) == 0.0:
        raise ValueError("a line needs at least two distinct x values")
    slope, intercept = np.polyfit(xa, ya, 1)
    return float(slope), float(intercept)


def cumulative_trapezoid(y: FloatArray, dt: float) -> FloatArray:
    """Running integral of samples ``y`` spaced ``dt`` apart, starting at 0."""
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * dt * (y[1:] + y[:-1]))
    return out


def step_area(i: Sequence[float], i_final: float, T_s: float) -> float:
    """Area between a step response and its final value, A s.

    Parameters
    ----------
    i : sequence of float
        Samples from the first instant the new voltage acts (the first sample still carries
        the old steady state) to the end of the hold, A.
    i_final : float
        Steady state after the step, A.
    T_s : float
        Sample spacing, s.

    Notes
    -----
    For ``L di/dt = u - R i - u_drop`` after a voltage step the area ``int (i_final - i) dt``
    equals ``L (i_final - i_0) / R`` whatever the drop, as long as it is the same at both ends:
    the classic voltage-step (flux-linkage) test. The trapezoid rule on an exponential sampled
    30 times per time constant is exact to 1e-4.
    """
    e = i_final - np.asarray(i, dtype=float)
    return float(T_s * (np.sum(e) - 0.5 * (e[0] + e[-1])))


def mechanical_fit(
    theta_m: Sequence[float], i_q: Sequence[float], T_s: float, k_t: float
) -> tuple[float, float]:
    """Inertia and viscous friction from a record of angle and torque current.

    Parameters
    ----------
    theta_m : sequence of float
        Unwrapped mechanical angle at each sample, rad.
    i_q : sequence of float
        Measured q-axis current at each sample, A.
    T_s : float
        Sample spacing, s.
    k_t : float
        Torque constant ``1.5 p psi_f``, N m/A.

    Returns
    -------
    J, B : float
        Inertia (kg m^2) and viscous friction (N m s).

    Notes
    -----
    ``J dw/dt + B w = k_t i_q`` integrated twice from the first sample reads

        J (theta(t) - theta_0 - w_0 t) + B int_0^t (theta - theta_0) = k_t int_0^t int_0 i_q,

    linear in (J, J w_0, B) with regressors made of the measured angle only: no speed has to
    be differentiated out of a quantised encoder, and the current noise enters integrated.
    An acceleration at constant current fixes J, a coast-down at zero current fixes B/J, and
    a steady speed fixes B/k_t: the record should hold all three.
    """
    th = np.asarray(theta_m, dtype=float)
    iq = np.asarray(i_q, dtype=float)
    if th.size != iq.size or th.size < 10:
        raise ValueError("mechanical_fit needs matching records of at least 10 samples")
    t = np.arange(th.size) * T_s
    dth = th - th[0]
    y = k_t * cumulative_trapezoid(cumulative_trapezoid(iq, T_s), T_s)
    a = np.column_stack([dth, -t, cumulative_trapezoid(dth, T_s)])
    # Columns differ by orders of magnitude (rad, s, rad s): scale them for a well-posed solve.
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0.0] = 1.0
    coef, *_ = np.linalg.lstsq(a / scale, y, rcond=None)
    J, _, B = coef / scale
    return float(J), float(B)


def circular_mean(angles: Sequence[float]) -> float:
    """Mean direction of angles (rad), in [-pi, pi)."""
    s = sum(math.sin(a) for a in angles)
    c = sum(math.cos(a) for a in angles)
    return (math.atan2(s, c) + math.pi) % (2.0 * math.pi) - math.pi
