"""What any linear speed loop can reach on Table 1's motor with a 16384-count encoder (a
benchmark, not a test): the LQG front of load dip against i_q_ref noise, beside the baseline's.

A linear model at 10 kHz: the shaft (J, k_t, a load acceleration as a state), the current loop as
a period's delay and a first-order lag at alpha_c, the angle measured with white quantisation
noise of variance q^2 / 12. LQG controllers swept over their two weights trace the front; the
baseline (the tracking loop, the PI and the reference filter of the rules) is run in the same
model. Why: docs/control.md ("Load stiffness at equal noise").

    .venv/bin/python benchmarks/stiffness_bound.py
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

T_S = 1e-4
J = 0.003
K_T = 1.05
B0 = K_T / J
Q_RAD = 2.0 * math.pi / 16384
NOISE_VAR = Q_RAD**2 / 12.0
ALPHA_C = 3000.0
LOAD_NM = 5.0
RPM = 60.0 / (2.0 * math.pi)
STEPS = 3000
"""Periods the load step is followed for (0.3 s)."""


@dataclass(frozen=True)
class Point:
    """One controller in the linear model: the true-speed dip (r/min) under the load step and
    the rms of its i_q reference under the measurement noise alone (A)."""

    dip_rpm: float
    noise_a: float


def plant() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B, C of the states [theta, w, load acceleration, i_q, i_q reference in flight]."""
    g = -math.expm1(-ALPHA_C * T_S)
    T = T_S
    a = np.array(
        [
            [1.0, T, -0.5 * T * T, 0.5 * B0 * T * T, 0.0],
            [0.0, 1.0, -T, B0 * T, 0.0],
            [0.0, 0.0, 1.0 - 1e-6, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0 - g, g],
            [0.0, 0.0, 0.0, 0.0, 0.0],
        ]
    )
    return a, np.array([[0.0], [0.0], [0.0], [0.0], [1.0]]), np.array([[1.0, 0.0, 0.0, 0.0, 0.0]])


def lqg(q_w: float, sigma_load: float) -> Point | None:
    """The LQG controller with speed weight ``q_w`` (per unit i_q weight) and load-acceleration
    process noise ``sigma_load`` (rad/s^2 per period), in closed loop; None if unstable."""
    a, b, c = plant()
    n = a.shape[0]
    p = solve_discrete_are(a, b, np.diag([0.0, q_w, 0.0, 0.0, 0.0]) + 1e-12 * np.eye(n), np.eye(1))
    k = np.linalg.solve(np.eye(1) + b.T @ p @ b, b.T @ p @ a)
    w = np.diag([1e-14, 1e-14, sigma_load**2, 1e-14, 1e-14])
    s = solve_discrete_are(a.T, c.T, w, np.array([[NOISE_VAR]]))
    ell = s @ c.T / (c @ s @ c.T + NOISE_VAR)
    # Closed loop over [x, x_hat]: x_post = (I - L C) x_hat + L (C x + v), u = -K x_post.
    post_h = np.eye(n) - ell @ c
    u_x, u_h, u_v = -k @ ell @ c, -k @ post_h, -k @ ell
    a_cl = np.block([[a + b @ u_x, b @ u_h], [a @ ell @ c + b @ u_x, a @ post_h + b @ u_h]])
    if max(abs(np.linalg.eigvals(a_cl))) >= 1.0:
        return None
    b_v = np.vstack([b @ u_v, a @ ell + b @ u_v])
    c_u = np.hstack([u_x, u_h])
    var = float((c_u @ solve_discrete_lyapunov(a_cl, NOISE_VAR * b_v @ b_v.T) @ c_u.T).item())
    var += float((u_v @ u_v.T).item()) * NOISE_VAR
    z = np.zeros(2 * n)
    z[2] = LOAD_NM / J
    w_min = 0.0
    for _ in range(STEPS):
        w_min = min(w_min, float(z[1]))
        z = a_cl @ z
    return Point(-w_min * RPM, math.sqrt(var)) if var > 0.0 else None


def baseline(alpha_s: float, w_b: float, w_f: float) -> Point:
    """The rules' PI (double pole at ``alpha_s``) over the type-2 tracking loop (``w_b``) and
    the reference filter (``w_f``), in the same model: the dip without noise, the noise
    (uniform quantisation, 10 s) without load."""

    def run(noise: bool, load_nm: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        kp, ki = 2.0 * alpha_s * J / K_T, alpha_s**2 * J / K_T
        k1, k2 = 2.0 * w_b * T_S, w_b * w_b * T_S
        a_f, g = -math.expm1(-w_f * T_S), -math.expm1(-ALPHA_C * T_S)
        v = np.random.default_rng(0).uniform(-0.5, 0.5, n) * Q_RAD if noise else np.zeros(n)
        th = w = i = u1 = th_h = w_h = integral = f = 0.0
        speeds, refs = np.empty(n), np.empty(n)
        for k in range(n):
            e = th + v[k] - th_h
            th_h, w_h = th_h + T_S * w_h + k1 * e, w_h + k2 * e
            ref = -kp * w_h + integral
            integral -= ki * T_S * w_h
            f += a_f * (ref - f)
            speeds[k], refs[k] = w, f
            acc = B0 * i - load_nm / J
            th, w = th + T_S * w + 0.5 * T_S * T_S * acc, w + T_S * acc
            i, u1 = i + g * (u1 - i), f
        return speeds, refs

    speeds, _ = run(False, LOAD_NM, STEPS)
    _, refs = run(True, 0.0, 100_000)
    return Point(-float(speeds.min()) * RPM, float(refs[5000:].std()))


def front() -> list[Point]:
    """The LQG points no other beats on both dip and noise, quietest first."""
    pts = [
        p
        for q_w in np.logspace(-7, 1, 33)
        for sigma in np.logspace(-1, 3, 17)
        if (p := lqg(float(q_w), float(sigma))) is not None
    ]
    pts.sort(key=lambda p: p.noise_a)
    out: list[Point] = []
    for p in pts:
        if not out or p.dip_rpm < out[-1].dip_rpm:
            out.append(p)
    return out


def main() -> None:
    # The Riccati solver perturbs the delay state's zero eigenvalue and says so at every point.
    warnings.filterwarnings("ignore", category=RuntimeWarning, module="scipy")
    lq = front()
    print("| controller | dip (r/min) | i_q_ref noise, white model (mA) | LQG dip at that noise |")
    print("|---|---|---|---|")
    for alpha_s in (227.0, 300.0):
        b = baseline(alpha_s, 2008.0, 10.0 * alpha_s)
        best = min((p.dip_rpm for p in lq if p.noise_a <= b.noise_a), default=math.nan)
        cells = f"{b.dip_rpm:.1f} | {1e3 * b.noise_a:.1f} | {best:.1f}"
        print(f"| baseline alpha_s {alpha_s:g} | {cells} |")
    for noise in (0.025, 0.05, 0.1, 0.2):
        best = min((p.dip_rpm for p in lq if p.noise_a <= noise), default=math.nan)
        print(f"| LQG | {best:.1f} | {1e3 * noise:.0f} | |")


if __name__ == "__main__":
    main()
