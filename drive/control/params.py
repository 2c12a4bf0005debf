"""Physical parameters of the motor, the encoder and the inverter.

Table 1 of the paper gives the defaults. The DC link (540 V) is the rectified 380 V mains, which
the paper does not state (docs/control.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from can_protocol.errors import InvalidInput
from drive.control.derating import ThermalLimits

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
"""r/min per rad/s: multiply a mechanical speed in rad/s by this to get r/min."""


def rpm_to_rad_s(speed_rpm: float) -> float:
    """Mechanical speed in r/min to rad/s."""
    return speed_rpm / RPM_PER_RAD_S


def rad_s_to_rpm(w_m: float) -> float:
    """Mechanical speed in rad/s to r/min."""
    return w_m * RPM_PER_RAD_S


@dataclass(frozen=True)
class MotorParams:
    """Physical parameters of a surface (or, with L_d != L_q, interior) PMSM.

    Parameters
    ----------
    R : float
        Phase resistance, ohm.
    L_d, L_q : float
        d- and q-axis inductances, H. The paper's motor has L_d = L_q = L.
    psi_f : float
        Permanent-magnet flux linkage, Wb (peak, amplitude-invariant frame).
    p : int
        Pole pairs.
    J : float
        Rotor inertia, kg m^2.
    B : float
        Viscous friction, N m s.
    """

    R: float = 2.857
    L_d: float = 8.5e-3
    L_q: float = 8.5e-3
    psi_f: float = 0.175
    p: int = 4
    J: float = 0.003
    B: float = 0.008

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InvalidInput(f"{f.name} must be a positive finite number, got {value!r}")
        if int(self.p) != self.p:
            raise InvalidInput(f"p must be an integer number of pole pairs, got {self.p!r}")

    @property
    def L(self) -> float:
        """Inductance of a surface PMSM, H (mean of L_d and L_q)."""
        return 0.5 * (self.L_d + self.L_q)

    @property
    def k_t(self) -> float:
        """Torque constant 1.5 p psi_f, N m/A (eq. 2)."""
        return 1.5 * self.p * self.psi_f

    @property
    def b0(self) -> float:
        """Speed-loop input gain k_t / J, (rad/s^2)/A (eq. 4)."""
        return self.k_t / self.J

    def load_torque(self, f: Any, w_m: Any) -> Any:
        """The load torque that a speed-loop disturbance implies, N m: the ESO's
        f = -(tau_load + B w_m) / J (eq. 4) solved for tau_load.

        Parameters
        ----------
        f : float or numpy.ndarray
            Speed-loop disturbance (the ESO's f_hat), rad/s^2.
        w_m : float or numpy.ndarray
            Mechanical speed, rad/s.
        """
        return -self.J * f - self.B * w_m

    def scaled(
        self,
        *,
        R: float = 1.0,
        L: float = 1.0,
        psi_f: float = 1.0,
        J: float = 1.0,
        B: float = 1.0,
    ) -> MotorParams:
        """The same motor with parameters multiplied by the given ratios (L scales both axes)."""
        return replace(
            self,
            R=self.R * R,
            L_d=self.L_d * L,
            L_q=self.L_q * L,
            psi_f=self.psi_f * psi_f,
            J=self.J * J,
            B=self.B * B,
        )


@dataclass(frozen=True)
class EncoderParams:
    """Incremental/absolute encoder on the rotor shaft.

    Parameters
    ----------
    counts_per_rev : int
        Counts of one mechanical turn.
    offset : float
        Electrical angle of the encoder's zero, rad: ``theta_e = p * 2 pi count / counts_per_rev
        + offset``.
    """

    counts_per_rev: int = 16384
    offset: float = 0.0

    def __post_init__(self) -> None:
        if int(self.counts_per_rev) != self.counts_per_rev or self.counts_per_rev < 4:
            raise InvalidInput(
                f"counts_per_rev must be an integer >= 4, got {self.counts_per_rev!r}"
            )
        if not math.isfinite(self.offset):
            raise InvalidInput(f"offset must be a finite number, got {self.offset!r}")

    def theta_e(self, count: int, p: int) -> float:
        """Electrical angle in [0, 2 pi) of an encoder count, rad."""
        return (p * 2.0 * math.pi * count / self.counts_per_rev + self.offset) % (2.0 * math.pi)


@dataclass(frozen=True)
class InverterParams:
    """Two-level voltage-source inverter with space-vector modulation.

    Parameters
    ----------
    u_dc : float
        DC-link voltage, V. The largest voltage vector is 2/3 u_dc at a hexagon vertex and
        u_dc / sqrt(3) on the inscribed circle.
    t_dead : float
        Dead time, s (0 disables the dead-time voltage error). The controller compensates
        what it is told.
    """

    u_dc: float = 540.0
    t_dead: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.u_dc) and self.u_dc > 0):
            raise InvalidInput(f"u_dc must be a positive finite number, got {self.u_dc!r}")
        if not (math.isfinite(self.t_dead) and self.t_dead >= 0):
            raise InvalidInput(f"t_dead must be a non-negative finite number, got {self.t_dead!r}")


@dataclass(frozen=True)
class RatedLimits:
    """The motor's ratings.

    Parameters
    ----------
    i_max : float
        Peak phase current the motor (and its drive) may carry, A: the radius of the
        current-vector limit.
    speed_max_rpm : float
        Highest mechanical speed, r/min.
    i_rated : float or None
        Rated (continuous) phase current, A, at most ``i_max``: the rated torque is k_t times
        it. None: not stated (``rated_current`` is then ``i_max``).
    """

    i_max: float
    speed_max_rpm: float
    i_rated: float | None = None

    def __post_init__(self) -> None:
        for name in ("i_max", "speed_max_rpm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"{name} must be a positive finite number, got {value!r}")
        i_rated = self.i_rated
        if i_rated is not None and not (math.isfinite(i_rated) and 0 < i_rated <= self.i_max):
            raise InvalidInput(
                f"i_rated must be a positive finite number of A at most i_max = {self.i_max:g} A,"
                f" got {i_rated!r}"
            )

    @property
    def rated_current(self) -> float:
        """The rated phase current, A: ``i_rated``, or ``i_max`` where the motor states none."""
        return self.i_max if self.i_rated is None else self.i_rated


@dataclass(frozen=True)
class ThermalParams:
    """The motor's thermal network and temperature coefficients (docs/thermal.md).

    Two nodes above ambient: the winding, losing heat to ambient (through the housing) and to
    the rotor (across the air gap), and the rotor (magnets), losing heat to ambient (through
    the shaft and bearings). The defaults suit Table 1's motor: at its rated 14.3 A the winding
    settles 94 K above a 25 C ambient (119 C, just below derating's 120 C; the copper loss grows
    from 876 W at 25 C with the resistance) and the rotor 47 K. Another motor states its own.

    Parameters
    ----------
    r_th_winding : float
        Winding to ambient, K/W.
    c_th_winding : float
        Heat capacity of the winding node (copper and the stator teeth next to it), J/K.
    r_th_coupling : float
        Winding to rotor, K/W.
    r_th_rotor : float
        Rotor to ambient, K/W.
    c_th_rotor : float
        Heat capacity of the rotor node (magnets and rotor iron), J/K.
    t_ambient_c : float
        Ambient temperature, deg C; the motor starts at it.
    t_ref_c : float
        Temperature at which the motor file's R and psi_f hold (commissioning's ambient), deg C.
    alpha_cu : float
        Temperature coefficient of the winding's resistance, 1/K (copper: 0.00393).
    alpha_psi : float
        Temperature coefficient of the magnets' flux linkage, 1/K (NdFeB: about -0.001).
    t_warning_c, t_max_c : float
        Winding temperature at which derating starts and beyond which the drive faults, deg C
        (120 and 155: insulation class F).
    """

    r_th_winding: float = 0.085
    c_th_winding: float = 3000.0
    r_th_coupling: float = 0.5
    r_th_rotor: float = 0.5
    c_th_rotor: float = 2000.0
    t_ambient_c: float = 25.0
    t_ref_c: float = 25.0
    alpha_cu: float = 0.00393
    alpha_psi: float = -0.001
    t_warning_c: float = 120.0
    t_max_c: float = 155.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise InvalidInput(f"{f.name} must be a finite number, got {value!r}")
        for name in ("r_th_winding", "c_th_winding", "r_th_coupling", "r_th_rotor", "c_th_rotor"):
            if not getattr(self, name) > 0:
                raise InvalidInput(f"{name} must be positive, got {getattr(self, name)!r}")
        if not self.alpha_cu > 0:
            raise InvalidInput(f"alpha_cu must be positive, got {self.alpha_cu!r}")
        if not self.alpha_psi < 0:
            raise InvalidInput(f"alpha_psi must be negative, got {self.alpha_psi!r}")
        if not self.t_warning_c < self.t_max_c:
            raise InvalidInput(
                f"t_warning_c ({self.t_warning_c:g} C) must lie below t_max_c ({self.t_max_c:g} C)"
            )

    def resistance(self, R_ref: float, t_winding_c: float) -> float:
        """Phase resistance at a winding temperature, ohm: ``R_ref (1 + alpha_cu (T - T_ref))``."""
        return R_ref * (1.0 + self.alpha_cu * (t_winding_c - self.t_ref_c))

    def limits(self, floor: float = 0.0) -> ThermalLimits:
        """The coefficients and limits the host's tracker and derating take, with ``floor``
        the share of the current limit left at ``t_max_c``."""
        return ThermalLimits(
            self.t_ref_c, self.alpha_cu, self.alpha_psi, self.t_warning_c, self.t_max_c, floor
        )

    def flux_linkage(self, psi_f_ref: float, t_rotor_c: float) -> float:
        """Magnet flux linkage at a rotor temperature, Wb:
        ``psi_f_ref (1 + alpha_psi (T - T_ref))``."""
        return psi_f_ref * (1.0 + self.alpha_psi * (t_rotor_c - self.t_ref_c))


T_DEAD_DEFAULT = 1.5e-6
"""Dead time of the simulated control bench unless told otherwise, s: a typical blanking time of
an IGBT stage on a 400-600 V link."""

TABLE_1 = MotorParams()
"""The paper's motor (Table 1)."""

TABLE_1_LIMITS = RatedLimits(i_max=20.0, speed_max_rpm=3000.0, i_rated=14.3)
"""Table 1's ratings: 15 N m at 14.3 A rated (k_t = 1.05 N m/A), 20 A peak (1.4x), 3000 r/min."""
