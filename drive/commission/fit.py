"""Least-squares fits of the commissioning steps, on NumPy arrays: plain numbers in and out.

Every fit uses many samples, so that the current sensors' noise and the encoder's quantisation
average out, and each is linear in its unknowns (no iteration, no starting guess).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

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
    J: float | None = None,
) -> tuple[float, float]:
    """Inertia and viscous friction from a record of angle and torque current.

    Parameters
    ----------
    theta_m : sequence of float
        Unwrapped mechanical angle at each sample, rad.
    i_q : sequence of float
        q-axis current at each sample, A (zeros for a coast-down with the bridge open).
    T_s : float
        Sample spacing, s.
    k_t : float
        Torque constant ``1.5 p psi_f``, N m/A.
    J : float, optional
        The inertia if it is known already (kg m^2): then only B (and the initial speed) are
        fitted, and J is returned as given. A coast-down without current fixes only B/J.

    Returns
    -------
    J, B : float
        Inertia (kg m^2) and viscous friction (N m s).

    Notes
    -----
    ``J dw/dt + B w = k_t i_q`` integrated twice from the first sample reads

        J (theta(t) - theta_0 - w_0 t) + B int_0^t (theta - theta_0) = k_t int_0^t int_0 i_q,

    linear in (J, B, J w_0) with regressors made of the measured angle only: no speed has to
    be differentiated out of a quantised encoder. An acceleration at constant current fixes
    J, a coast-down without current fixes B/J, and a steady speed fixes B/k_t.
    """
    th = np.asarray(theta_m, dtype=float)
    iq = np.asarray(i_q, dtype=float)
    if th.size != iq.size or th.size < 10:
        raise ValueError("mechanical_fit needs matching records of at least 10 samples")
    dth = th - th[0]
    y = k_t * cumulative_trapezoid(cumulative_trapezoid(iq, T_s), T_s)
    a = np.column_stack([dth, cumulative_trapezoid(dth, T_s), -np.arange(th.size) * T_s])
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


def held_voltage_ratio(
    J: float, B: float, electrical: tuple[float, float, float], k_t: float, T_s: float, w_o: float
) -> complex:
    """How far ``k_t I / Theta`` of the samples is from ``-J w_o^2 + j B w_o`` when a voltage
    held over each period drives the motor (``oscillation_fit``'s correction).

    Parameters
    ----------
    J, B : float
        Inertia (kg m^2) and viscous friction (N m s).
    electrical : (R, L, k_e)
        Resistance (ohm), inductance (H) and back-EMF constant ``p psi_f`` (V s/rad).
    k_t : float
        Torque constant, N m/A.
    T_s, w_o : float
        Sampling period (s) and the oscillation's angular frequency (rad/s).

    Returns
    -------
    complex
        ``(k_t I_s / Theta_s) / (-J w_o^2 + j B w_o)`` for the amplitudes ``I_s`` and
        ``Theta_s`` of the sampled current and angle.

    Notes
    -----
    Within a period the voltage is constant, and the current follows the q-axis equations
    ``L di/dt = u - R i - k_e w``, ``J dw/dt = k_t i - B w``, ``dtheta/dt = w``: when the
    electrical and electromechanical time constants are near the period, it changes shape
    between the samples, and the torque (the current's mean over the period) is not the
    sampled current (5 % more at 40 samples a cycle on the 48 V servo at 1 kHz, whose
    ``J R / (k_e k_t)`` is 1.2 ms). The exact discrete model, ``x_(k+1) = Phi x_k + Gamma u_k``
    with ``[Phi Gamma] = expm([A b; 0 0] T_s)``, gives the sampled amplitudes at ``z =
    exp(j w_o T_s)``: ``X = (z - Phi)^-1 Gamma U``.
    """
    R, L, k_e = electrical
    a = np.array(
        [
            [-R / L, -k_e / L, 0.0, 1.0 / L],
            [k_t / J, -B / J, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0],
        ]
    )
    e = expm(a * T_s)
    z = complex(math.cos(w_o * T_s), math.sin(w_o * T_s))
    x = np.linalg.solve(z * np.eye(3) - e[:3, :3], e[:3, 3].astype(complex))
    return complex(k_t * x[0] / x[2]) / complex(-J * w_o**2, B * w_o)


def oscillation_fit(
    theta_m: Sequence[float],
    i_q: Sequence[float],
    T_s: float,
    w_o: float,
    k_t: float,
    electrical: tuple[float, float, float] | None = None,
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
    electrical : (R, L, k_e), optional
        Resistance (ohm), inductance (H) and ``p psi_f`` (V s/rad) of a motor driven by a
        voltage held over each period: the fit then corrects for the current's shape between
        the samples (``held_voltage_ratio``, three fixed-point passes from the plain fit).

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
    J, B = -z.real / w_o**2, z.imag / w_o
    if electrical is not None and J > 0:
        for _ in range(3):
            # B is a small share of the response: a negative one would only be noise.
            zc = z / held_voltage_ratio(J, max(B, 0.0), electrical, k_t, T_s, w_o)
            J, B = -zc.real / w_o**2, zc.imag / w_o
    return float(J), float(B)


def circular_mean(angles: Sequence[float]) -> float:
    """Mean direction of angles (rad), in [-pi, pi)."""
    s = sum(math.sin(a) for a in angles)
    c = sum(math.cos(a) for a in angles)
    return (math.atan2(s, c) + math.pi) % (2.0 * math.pi) - math.pi
