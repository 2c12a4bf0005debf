"""The speed loop's chain in the z domain, its margins, and the PI rule that designs on it.

``chain_response`` is the path from the i_q reference to the speed estimate (reference filter,
current loop, mechanics, encoder observer); ``margins_of`` reads phase and gain margins off a
loop gain. ``robust_pi`` picks the PI's gains for a phase and gain margin over a band of J
(docs/control.md, "The speed rule over a J band").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import cont2discrete

from drive.control.params import RPM_PER_RAD_S, MotorParams

J_RATIO_MIN = 0.5
"""Smallest plant J / model J the J-band rule designs for (the issue's grid)."""
ROBUST_PHASE_DEG = 50.0
"""Phase margin the J-band rule designs for, degrees: 45 and what the L and R band and the
injection's 2 degrees against the model take."""
ROBUST_GAIN_DB = 7.0
"""Gain margin the J-band rule designs for, dB (6 and the same allowance)."""
ROBUST_J_POINTS = 5
"""J ratios the J-band rule checks, geometric from ``J_RATIO_MIN`` to ``j_ratio_max``."""
ROBUST_ZERO_RATIOS = (2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0)
"""w_c / (ki / kp) the J-band rule tries: the PI's zero below the nominal crossover."""
ROBUST_SPEED_SHARE = 0.9
"""The J-band rule's trade of crossover for integral: the smallest zero ratio whose crossover
is within this share of the fastest one's."""
_POINTS = 600


@dataclass(frozen=True)
class Margins:
    """Phase and gain margins of a loop gain, each the smallest over its crossovers.

    Attributes
    ----------
    phase_deg : float
        180 degrees plus the phase of L where |L| = 1, degrees (inf: no gain crossover).
    gain_db : float
        |20 log10 |L|| where the phase of L is -180 degrees (mod 360), dB (inf: none): the gain
        change, up or down, that brings the loop to instability.
    w_c : float
        The gain crossover of ``phase_deg``, rad/s (nan: none).
    w_180 : float
        The phase crossover of ``gain_db``, rad/s (nan: none).
    """

    phase_deg: float
    gain_db: float
    w_c: float
    w_180: float

    def json(self) -> dict[str, float | None]:
        """The margins as JSON values (null where there is no crossover)."""

        def num(v: float) -> float | None:
            return None if not math.isfinite(v) else round(v, 3)

        return {
            "phase_deg": num(self.phase_deg),
            "gain_db": num(self.gain_db),
            "w_c_rad_s": num(self.w_c),
            "w_180_rad_s": num(self.w_180),
        }


def margins_of(w: np.ndarray, loop: np.ndarray) -> Margins:
    """The margins of a loop gain ``loop`` sampled at increasing frequencies ``w`` (rad/s).

    Between samples log |L| and the unwrapped phase are interpolated linearly in log w, so a
    few lines that bracket the crossovers suffice (a measurement), as does a dense grid (the
    model).
    """
    log_w = np.log(w)
    with np.errstate(divide="ignore", invalid="ignore"):  # a run that blew up: no crossover
        mag = np.log(np.abs(loop))
    phase = np.degrees(np.unwrap(np.angle(loop)))
    pm, w_c = math.inf, math.nan
    for i in np.flatnonzero(np.sign(mag[:-1]) != np.sign(mag[1:])):
        t = mag[i] / (mag[i] - mag[i + 1])
        p = (180.0 + phase[i] + t * (phase[i + 1] - phase[i]) + 180.0) % 360.0 - 180.0
        if p < pm:
            pm, w_c = p, float(math.exp(log_w[i] + t * (log_w[i + 1] - log_w[i])))
    gm, w_180 = math.inf, math.nan
    # The phase relative to the nearest -180 + 360 n below it: a crossing is a step of it
    # through 0 between neighbours, not a jump from 360 back to 0.
    rel = (phase + 180.0) % 360.0
    rel = np.where(rel > 180.0, rel - 360.0, rel)
    for i in np.flatnonzero((np.sign(rel[:-1]) != np.sign(rel[1:])) & (np.abs(np.diff(rel)) < 180)):
        t = rel[i] / (rel[i] - rel[i + 1])
        g = abs(20.0 / math.log(10.0) * (mag[i] + t * (mag[i + 1] - mag[i])))
        if g < gm:
            gm, w_180 = g, float(math.exp(log_w[i] + t * (log_w[i + 1] - log_w[i])))
    return Margins(float(pm), float(gm), w_c, w_180)


@dataclass(frozen=True)
class Chain:
    """What of the controller the chain's model needs.

    Attributes
    ----------
    T_s : float
        Period, s.
    ref_alpha : float
        The reference filter's share per period (``DriveController.ref_alpha``).
    current_gain : float
        The current loop's g (``CurrentController.gain``).
    w_b : float
        The speed estimator's bandwidth, rad/s.
    emf_path : bool
        The current loop takes the back-EMF from the speed estimate (the baseline; the
        observer's scheme rejects the difference).
    """

    T_s: float
    ref_alpha: float
    current_gain: float
    w_b: float
    emf_path: bool


def chain_response(chain: Chain, plant: MotorParams, w: np.ndarray) -> np.ndarray:
    """(current, w_hat): the true i_q and the speed estimate per unit of the i_q reference sent.

    x -> the reference filter alpha z / (z - 1 + alpha) -> the current loop as the two-step law
    gives it with an exact model, a period's delay and a first order, g / (z (z - 1 + g)) ->
    the true current between samples, linear from one to the next (first-order hold) -> the
    true mechanics k_t / (J s + B) and the angle -> the encoder's tracking observer (its speed
    after the update). The voltage computed at t_k applied over [t_(k+1), t_(k+2)) is the
    current loop's z^-1; the hold of the current the half period after it. Rows: current,
    w_hat; columns: ``w`` (rad/s, below pi / T_s).
    """
    T_s = chain.T_s
    z = np.exp(1j * w * T_s)
    alpha, g = chain.ref_alpha, chain.current_gain
    a_c = np.array([[-plant.B / plant.J, 0.0], [1.0, 0.0]])
    b_c = np.array([[plant.k_t / plant.J], [0.0]])
    a_d, b_d, c_d, d_d, _ = cont2discrete((a_c, b_c, np.eye(2), np.zeros((2, 1))), T_s, "foh")
    shift = z[:, None, None] * np.eye(2) - a_d
    mech = (c_d @ np.linalg.solve(shift, np.broadcast_to(b_d, (len(z), 2, 1))) + d_d)[:, :, 0]
    w_b = chain.w_b
    zm1 = z - 1.0
    estimator = w_b**2 * T_s * z * zm1 / (zm1**2 + 2.0 * w_b * T_s * zm1 + (w_b * T_s) ** 2)
    w_hat = estimator * mech[:, 1]
    emf: np.ndarray | float = 0.0
    if chain.emf_path:
        # The law's back-EMF is the estimate's, the plant's that of the true speed over the
        # period: the difference, a voltage d, leaves the current
        # -b ((z + a - 1 + g) d) / (z (z - 1 + g)).
        a = math.exp(-plant.R * T_s / plant.L_q)
        b = (1.0 - a) / plant.R
        w_mean = 0.5 * (1.0 + z) * mech[:, 0]
        emf = b * plant.p * plant.psi_f * ((z + a - 1.0 + g) * w_mean - (a + g) * w_hat)
    current = alpha * z / (z - 1.0 + alpha) * g / (z * (z - 1.0 + g) + emf)
    return np.vstack([current, current * w_hat])


def pi_response(kp: float, ki: float, T_s: float, w: np.ndarray) -> np.ndarray:
    """C_w: the PI's output per rad/s of speed estimate, kp + ki T_s / (z - 1) (the gains in
    the paper's r/min units, as ``PiSpeedTuning``)."""
    z = np.exp(1j * w * T_s)
    return RPM_PER_RAD_S * (kp + ki * T_s / (z - 1.0))


def robust_pi(
    chain: Chain, motor: MotorParams, j_ratio_max: float, w_max: float
) -> tuple[float, float, float]:
    """The J-band rule: the fastest PI that keeps its margins over plant J from
    ``J_RATIO_MIN`` to ``j_ratio_max`` times the model's.

    kp = w_x J / k_t puts the nominal crossover near w_x and ki = kp w_x / n its zero n times
    below. For each n of ``ROBUST_ZERO_RATIOS`` a bisection finds the largest w_x up to
    ``w_max`` whose chain (``chain_response``) keeps ``ROBUST_PHASE_DEG`` and
    ``ROBUST_GAIN_DB`` at every J checked; of the n within ``ROBUST_SPEED_SHARE`` of the
    fastest w_x, the smallest wins (the largest ki: the integral sets how fast a load step's
    error is taken back, the crossover how deep it dips).

    Returns
    -------
    (kp, ki, w_x) : tuple of float
        Gains in A per r/min and A per (r/min s), and the crossover, rad/s (0: none holds).
    """
    w = np.geomspace(1.0, 0.999 * math.pi / chain.T_s, _POINTS)
    ratios = np.geomspace(J_RATIO_MIN, j_ratio_max, ROBUST_J_POINTS)
    paths = [chain_response(chain, replace(motor, J=motor.J * r), w)[1] for r in ratios]
    unit = motor.J / motor.k_t / RPM_PER_RAD_S

    def holds(w_x: float, n: float) -> bool:
        c = pi_response(w_x * unit, w_x**2 / n * unit, chain.T_s, w)
        for path in paths:
            m = margins_of(w, path * c)
            if not (m.phase_deg >= ROBUST_PHASE_DEG and m.gain_db >= ROBUST_GAIN_DB):
                return False
        return True

    fastest = {}
    for n in ROBUST_ZERO_RATIOS:
        lo, hi = 1e-3 * w_max, w_max
        if not holds(lo, n):
            continue
        for _ in range(24):
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if holds(mid, n) else (lo, mid)
        fastest[n] = lo
    if not fastest:
        return 0.0, 0.0, 0.0
    top = max(fastest.values())
    best_n = min(n for n, w_x in fastest.items() if w_x >= ROBUST_SPEED_SHARE * top)
    best = fastest[best_n]
    return best * unit, best**2 / best_n * unit, best
