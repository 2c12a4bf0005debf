"""The winding and magnet temperatures from the motor file's thermal network and the tracker.

A complementary observer: the network (``ThermalParams``) driven by the copper loss
1.5 R(T_w) |i|^2 predicts both temperatures every block; the tracker's R and psi_f, seen
through their own memory, correct them where they are excited. It carries the temperatures
through lost excitation and fast heating. docs/thermal.md, "Thermal-model observer".
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from drive.control.params import ThermalParams


def network_matrices(params: ThermalParams) -> tuple[np.ndarray, np.ndarray]:
    """``dx/dt = A x + B (P_w, P_r)`` of the network, x the winding's and the rotor's rise
    above ambient (K), P their losses (W): A in 1/s, B in K/J."""
    g_w = 1.0 / params.r_th_winding
    g_c = 1.0 / params.r_th_coupling
    g_r = 1.0 / params.r_th_rotor
    c_w, c_r = params.c_th_winding, params.c_th_rotor
    a = np.array([[-(g_w + g_c) / c_w, g_c / c_w], [g_c / c_r, -(g_r + g_c) / c_r]])
    return a, np.diag([1.0 / c_w, 1.0 / c_r])


def zero_order_hold(
    a: np.ndarray, b: np.ndarray, T_s: float
) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float]]:
    """The exact step over ``T_s`` (s) of losses held constant, ``Phi`` and ``Gamma`` row by
    row: ``expm([[A, B], [0, 0]] T) = [[Phi, Gamma], [0, I]]``."""
    if not T_s > 0.0:
        raise ValueError(f"T_s must be positive, got {T_s!r}")
    m = np.zeros((4, 4))
    m[:2, :2] = a
    m[:2, 2:] = b
    e = expm(m * T_s)
    phi = (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]))
    gamma = (float(e[0, 2]), float(e[0, 3]), float(e[1, 2]), float(e[1, 3]))
    return phi, gamma


class ThermalObserver:
    """Winding and rotor temperatures predicted by the network, corrected by the tracker.

    The tracker's estimates follow the truth through a memory (an exponential forgetting of
    time constant ``r_tau``, ``psi_tau``); the observer compares them with its own temperatures
    passed through the same memory, so that a heating winding's lag is no error to correct.

    Parameters
    ----------
    network : ThermalParams
        The motor's network, coefficients and ambient (the host's model of it).
    R_ref : float
        Resistance at ``network.t_ref_c``, ohm.
    t_block : float
        The tracker's block length, s: the observer's step.
    r_tau, psi_tau : float
        The memory of the tracker's R and psi_f, s.
    winding_tau, magnet_tau : float
        Time constant of the correction toward the tracker's winding and magnet temperature
        while each is excited, s: the longer, the less of the tracker's noise passes.

    Attributes
    ----------
    t_winding_c, t_magnet_c : float
        The observer's temperatures, deg C; they start at ``t_ref_c``.
    """

    def __init__(
        self,
        network: ThermalParams,
        R_ref: float,
        t_block: float,
        r_tau: float,
        psi_tau: float,
        winding_tau: float,
        magnet_tau: float,
    ) -> None:
        self.network = network
        self._R_ref = R_ref
        self._phi, self._gamma = zero_order_hold(*network_matrices(network), t_block)
        self._lam_r = math.exp(-t_block / r_tau)
        self._lam_psi = math.exp(-t_block / psi_tau)
        self._k_w = -math.expm1(-t_block / winding_tau)
        self._k_r = -math.expm1(-t_block / magnet_tau)
        self.t_winding_c = self.t_magnet_c = network.t_ref_c
        # The temperatures through the tracker's memory: what its estimates should read.
        self._seen_w = self._seen_r = network.t_ref_c

    @property
    def R(self) -> float:
        """Resistance at the winding temperature, ohm."""
        return self.network.resistance(self._R_ref, self.t_winding_c)

    def predict(self, i2: float) -> None:
        """One block of the network under the copper loss of ``i2`` = |i_dq|^2 (A^2)."""
        t_amb = self.network.t_ambient_c
        x_w = self.t_winding_c - t_amb
        x_r = self.t_magnet_c - t_amb
        p_w = 1.5 * self.R * i2
        f00, f01, f10, f11 = self._phi
        g00, _, g10, _ = self._gamma
        self.t_winding_c = t_amb + f00 * x_w + f01 * x_r + g00 * p_w
        self.t_magnet_c = t_amb + f10 * x_w + f11 * x_r + g10 * p_w

    def correct_winding(self, t_tracked_c: float) -> None:
        """The tracker's winding temperature of an excited block, deg C."""
        self._seen_w += (1.0 - self._lam_r) * (self.t_winding_c - self._seen_w)
        step = self._k_w * (t_tracked_c - self._seen_w)
        self.t_winding_c += step
        self._seen_w += step

    def correct_magnet(self, t_tracked_c: float) -> None:
        """The tracker's magnet temperature of an excited block, deg C."""
        self._seen_r += (1.0 - self._lam_psi) * (self.t_magnet_c - self._seen_r)
        step = self._k_r * (t_tracked_c - self._seen_r)
        self.t_magnet_c += step
        self._seen_r += step
