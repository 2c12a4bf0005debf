"""The motor heats: a two-node thermal network, and a plant whose R and psi_f follow it.

``ThermalNetwork`` integrates the winding and rotor temperatures exactly over a period of
constant losses (the network is linear: its zero-order-hold matrices come from one matrix
exponential per period length). ``HeatedPlant`` is ``PmsmPlant`` with the winding's copper loss
fed to the network each period and R(T_winding), psi_f(T_rotor) in force from the next period
on. The topology and the figures are in docs/thermal.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from drive.control import MotorParams, ThermalParams, network_matrices, zero_order_hold
from sim_backend.plant import PlantState, PmsmPlant


@dataclass(slots=True)
class ThermalState:
    """Temperatures of the network's nodes, deg C."""

    t_winding_c: float
    t_rotor_c: float


class ThermalNetwork:
    """Winding and rotor nodes to ambient, coupled across the air gap.

    Parameters
    ----------
    params : ThermalParams
        Resistances, capacities and the ambient.
    state : ThermalState, optional
        Initial temperatures (copied); both at ambient if omitted.

    Notes
    -----
    With ``x = (T_w - T_amb, T_r - T_amb)`` and the losses ``P_w`` (winding), ``P_r`` (rotor)::

        C_w dx_w/dt = P_w - x_w / R_w - (x_w - x_r) / R_c
        C_r dx_r/dt = P_r - x_r / R_r + (x_w - x_r) / R_c

    ``R_w`` is ``r_th_winding``, ``R_c`` ``r_th_coupling``, ``R_r`` ``r_th_rotor``.
    """

    def __init__(self, params: ThermalParams, state: ThermalState | None = None) -> None:
        self.params = params
        t0 = params.t_ambient_c
        self.state = ThermalState(t0, t0) if state is None else replace(state)
        self.a_matrix, self.b_matrix = network_matrices(params)
        """``dx/dt = A x + B (P_w, P_r)``: A in 1/s, B (the losses' input matrix) in K/J."""
        self._T_s = math.nan
        self._phi: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self._gamma: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def steady_rise(self, p_winding: float, p_rotor: float = 0.0) -> tuple[float, float]:
        """Rise above ambient of the winding and the rotor under constant losses, K."""
        x = np.linalg.solve(self.a_matrix, -self.b_matrix @ np.array([p_winding, p_rotor]))
        return float(x[0]), float(x[1])

    def time_constants(self) -> tuple[float, float]:
        """The network's two time constants, fast then slow, s."""
        rates = np.sort(-np.linalg.eigvals(self.a_matrix).real)[::-1]
        return float(1.0 / rates[0]), float(1.0 / rates[1])

    def _period(self, T_s: float) -> None:
        self._phi, self._gamma = zero_order_hold(self.a_matrix, self.b_matrix, T_s)
        self._T_s = T_s

    def step(self, p_winding: float, p_rotor: float, T_s: float) -> None:
        """Advance the temperatures over a period ``T_s`` (s) of constant losses (W), exactly."""
        if T_s != self._T_s:
            self._period(T_s)
        st = self.state
        t_amb = self.params.t_ambient_c
        x_w = st.t_winding_c - t_amb
        x_r = st.t_rotor_c - t_amb
        f00, f01, f10, f11 = self._phi
        g00, g01, g10, g11 = self._gamma
        st.t_winding_c = t_amb + f00 * x_w + f01 * x_r + g00 * p_winding + g01 * p_rotor
        st.t_rotor_c = t_amb + f10 * x_w + f11 * x_r + g10 * p_winding + g11 * p_rotor


class HeatedPlant(PmsmPlant):
    """A ``PmsmPlant`` that heats: its copper loss drives a ``ThermalNetwork``, and the
    resistance and flux linkage in force follow the winding and rotor temperatures.

    Parameters
    ----------
    motor : MotorParams
        True parameters at the reference temperature ``thermal.t_ref_c``.
    thermal : ThermalParams
        The motor's thermal network and coefficients.
    state : PlantState, optional
        Initial electrical and mechanical state, as for ``PmsmPlant``.
    network_state : ThermalState, optional
        Initial temperatures; ambient if omitted.

    Notes
    -----
    The copper loss over a period is ``1.5 R |i|^2`` (amplitude-invariant frame: three phases
    of ``R (|i| / sqrt 2)^2``), ``|i|^2`` the mean of its values at the period's two ends and R the
    one in force over it. The rotor has no loss of its own (no iron or magnet eddy loss): it heats
    through the coupling only. R and psi_f change once per period, between periods, at the
    temperatures of the period's end; the inverter's current band keeps the file's R.
    """

    def __init__(
        self,
        motor: MotorParams,
        thermal: ThermalParams,
        state: PlantState | None = None,
        *,
        substeps: int = 4,
        network_state: ThermalState | None = None,
    ) -> None:
        self.network = ThermalNetwork(thermal, network_state)
        self._reference = motor
        super().__init__(self._at_temperature(), state, substeps=substeps)

    @property
    def reference_motor(self) -> MotorParams:
        """The true parameters at the reference temperature."""
        return self._reference

    def set_motor(self, motor: MotorParams) -> None:
        """Replace the true parameters at the reference temperature from the next step on."""
        self._reference = motor
        PmsmPlant.set_motor(self, self._at_temperature())

    def _at_temperature(self) -> MotorParams:
        th = self.network.params
        st = self.network.state
        m = self._reference
        return replace(
            m,
            R=th.resistance(m.R, st.t_winding_c),
            psi_f=th.flux_linkage(m.psi_f, st.t_rotor_c),
        )

    def step(self, u_ab: tuple[float, float], tau_load: float, T_s: float) -> None:
        """As ``PmsmPlant.step``, then the period's copper loss into the network."""
        st = self.state
        i2_start = st.i_alpha * st.i_alpha + st.i_beta * st.i_beta
        PmsmPlant.step(self, u_ab, tau_load, T_s)
        i2_end = st.i_alpha * st.i_alpha + st.i_beta * st.i_beta
        self._heat(0.75 * self.motor.R * (i2_start + i2_end), T_s)

    def step_open(self, tau_load: float, T_s: float, *, hold_speed: bool = False) -> None:
        """As ``PmsmPlant.step_open``: no current, so the network only cools."""
        PmsmPlant.step_open(self, tau_load, T_s, hold_speed=hold_speed)
        self._heat(0.0, T_s)

    def _heat(self, p_copper: float, T_s: float) -> None:
        self.network.step(p_copper, 0.0, T_s)
        PmsmPlant.set_motor(self, self._at_temperature())
