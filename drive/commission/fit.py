"""Least-squares fits of the commissioning steps, on NumPy arrays: plain numbers in and out.

Every fit uses many samples, so that the current sensors' noise and the encoder's quantisation
average out, and each is linear in its unknowns (no iteration, no starting guess).
"""

from __future__ import annotations

import itertools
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


def step_time_constant(i: Sequence[float], i_start: float, i_final: float, T_s: float) -> float:
    """Time constant of a sampled first-order step response, s (0 if it is not resolved).

    Parameters
    ----------
    i : sequence of float
        Samples from the instant the new voltage starts to act (that sample still carries the
        old steady state) until the response has settled, A.
    i_start, i_final : float
        Steady states before and after the step, A.
    T_s : float
        Sample spacing, s.

    Notes
    -----
    A voltage held constant over whole periods drives ``L di/dt = u - R i - u_drop`` exactly
    to ``e(k+1) = a e(k)`` with ``e = i_final - i`` and ``a = exp(-T_s / tau)``, whatever the
    drop (as long as it is the same at both ends). The sum of the errors is then
    ``(i_final - i_start) / (1 - a)``, so ``a = 1 - (i_final - i_start) / sum(e)``: exact at
    any ratio of tau to T_s (the area under the sampled exponential, the classic flux-linkage
    test, is off by 9 % at tau = T_s), and the sum averages the sensors' noise. A response
    that settles within a period (``a <= 0``) gives 0.
    """
    delta = i_final - i_start
    total = float(np.sum(i_final - np.asarray(i, dtype=float)))
    if delta == 0.0 or total / delta <= 0.0:
        return 0.0
    a = 1.0 - delta / total
    if not 0.0 < a < 1.0:
        return 0.0
    return -T_s / math.log(a)


def mechanical_fit(
    theta_m: Sequence[float],
    i_q: Sequence[float],
    T_s: float,
    k_t: float,
    starts: Sequence[int] = (0,),
    noise: tuple[float, float, float] | None = None,
    J: float | None = None,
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
    starts : sequence of int
        First sample of each contiguous segment of the record (the first is 0): a segment
        begins where a part of the run was left out.
    noise : (sigma_theta, sigma_i, J_guess), optional
        Angle noise (rad, e.g. the encoder's step), current noise (A rms per sample) and a
        first guess of J (kg m^2): the rows are then weighted by their expected error (below).
    J : float, optional
        The inertia if it is known already (kg m^2): then only B (and the initial speeds) are
        fitted, and J is returned as given. A coast-down at zero current fixes only B/J.

    Returns
    -------
    J, B : float
        Inertia (kg m^2) and viscous friction (N m s).

    Notes
    -----
    ``J dw/dt + B w = k_t i_q`` integrated twice from the first sample of a segment reads

        J (theta(t) - theta_0 - w_0 t) + B int_0^t (theta - theta_0) = k_t int_0^t int_0 i_q,

    linear in (J, B and one J w_0 per segment) with regressors made of the measured angle
    only: no speed has to be differentiated out of a quantised encoder, and the current noise
    enters integrated. An acceleration at constant current fixes J, a coast-down at zero
    current fixes B/J, and a steady speed fixes B/k_t: the record should hold at least the
    first two. White current noise integrated twice grows like ``t^1.5`` from a segment's
    start, so a long coast-down's late rows carry far more noise than a short spin-up's; with
    ``noise`` each row is weighted by ``1 / (J sigma_theta + k_t sigma_i sqrt(T_s / 3)
    t^1.5)``, without it all rows count alike.
    """
    th = np.asarray(theta_m, dtype=float)
    iq = np.asarray(i_q, dtype=float)
    if th.size != iq.size or th.size < 10:
        raise ValueError("mechanical_fit needs matching records of at least 10 samples")
    bounds = [*starts, th.size]
    if bounds[0] != 0 or any(b - a < 2 for a, b in itertools.pairwise(bounds)):
        raise ValueError("mechanical_fit: segments must start at 0 and hold 2 samples or more")
    n_seg = len(bounds) - 1
    y = np.empty(th.size)
    a = np.zeros((th.size, 2 + n_seg))
    for s, (lo, hi) in enumerate(itertools.pairwise(bounds)):
        dth = th[lo:hi] - th[lo]
        y[lo:hi] = k_t * cumulative_trapezoid(cumulative_trapezoid(iq[lo:hi], T_s), T_s)
        a[lo:hi, 0] = dth
        a[lo:hi, 1] = cumulative_trapezoid(dth, T_s)
        a[lo:hi, 2 + s] = -np.arange(hi - lo) * T_s
    if noise is not None:
        sigma_theta, sigma_i, J_guess = noise
        t = np.concatenate([np.arange(b - a_) * T_s for a_, b in itertools.pairwise(bounds)])
        w = 1.0 / (J_guess * sigma_theta + k_t * sigma_i * math.sqrt(T_s / 3.0) * t**1.5)
        a = a * w[:, None]
        y = y * w
    if J is not None:
        y = y - J * a[:, 0]
        a[:, 0] = 0.0
    # Columns differ by orders of magnitude (rad, rad s, s): scale them for a well-posed solve.
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0.0] = 1.0
    coef, *_ = np.linalg.lstsq(a / scale, y, rcond=None)
    J_fit, B = coef[:2] / scale[:2]
    return float(J if J is not None else J_fit), float(B)


POLY_ORDER = 2
"""Order of the polynomial drift of the current that ``oscillation_fit`` allows for."""


def oscillation_fit(
    theta_m: Sequence[float], i_q: Sequence[float], T_s: float, w_o: float, k_t: float
) -> tuple[float, float]:
    """Inertia and viscous friction from a sinusoidal torque current and the angle it causes.

    Parameters
    ----------
    theta_m : sequence of float
        Unwrapped mechanical angle at each sample, rad.
    i_q : sequence of float
        Measured q-axis current at each sample, A.
    T_s : float
        Sample spacing, s.
    w_o : float
        Angular frequency of the torque's oscillation, rad/s.
    k_t : float
        Torque constant ``1.5 p psi_f``, N m/A.

    Returns
    -------
    J, B : float
        Inertia (kg m^2) and viscous friction (N m s); B is poorly determined when
        ``B << J w_o`` (its share of the response is then small).

    Notes
    -----
    ``J theta'' + B theta' = k_t i_q`` at ``w_o`` reads ``(-J w_o^2 + j B w_o) Theta = k_t I``
    for the complex amplitudes ``Theta`` and ``I`` of angle and current there. Each is a
    least-squares fit to a cosine and a sine of ``w_o`` besides a polynomial of order
    ``POLY_ORDER`` for the slow drift: of the current's samples, and of the angle's second
    difference over a quarter cycle ``m`` (``Theta`` is its amplitude over ``2 cos(w_o m T_s)
    - 2``). The difference removes the mean speed and suppresses its drift, which a
    polynomial fit of the angle itself cannot follow and which then leaks into the cosine
    and sine (by 20 % and more on a light rotor as on a heavy one). Only the sensor noise at
    ``w_o`` enters, whereas a double integral of the current accumulates all of it (a random
    walk that soon dwarfs the small double integral of an oscillation).
    """
    th = np.asarray(theta_m, dtype=float)
    iq = np.asarray(i_q, dtype=float)
    if th.size != iq.size or th.size < 10:
        raise ValueError("oscillation_fit needs matching records of at least 10 samples")
    # Second difference over a quarter cycle: the oscillation passes (times 2 cos - 2 = -2),
    # a slow drift of the speed is suppressed by the square of its rate times m T_s.
    m = max(1, round(0.25 * 2.0 * math.pi / (w_o * T_s)))
    if th.size < 2 * m + 10:
        raise ValueError("oscillation_fit needs a record of several cycles")
    t = np.arange(m, th.size - m) * T_s
    x = 2.0 * (t - t[0]) / (t[-1] - t[0]) - 1.0  # the polynomials' variable, -1..1

    def amplitude(y: FloatArray) -> complex:
        a = np.column_stack(
            [np.cos(w_o * t), np.sin(w_o * t), *(x**k for k in range(POLY_ORDER + 1))]
        )
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        return complex(coef[0], -coef[1])

    d2 = th[2 * m :] - 2.0 * th[m:-m] + th[: -2 * m]
    theta = amplitude(d2) / (2.0 * math.cos(w_o * m * T_s) - 2.0)
    current = amplitude(iq[m:-m])
    if theta == 0:
        raise ValueError("oscillation_fit: the angle does not oscillate")
    z = k_t * current / theta
    return float(-z.real / w_o**2), float(z.imag / w_o)


def circular_mean(angles: Sequence[float]) -> float:
    """Mean direction of angles (rad), in [-pi, pi)."""
    s = sum(math.sin(a) for a in angles)
    c = sum(math.cos(a) for a in angles)
    return (math.atan2(s, c) + math.pi) % (2.0 * math.pi) - math.pi
