"""What commissioning found, and the extremes it saw on the way (SI units)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from drive.commission.config import CommissionLimits
from drive.control import (
    EncoderParams,
    InverterParams,
    MotorParams,
    RatedLimits,
    ThermalParams,
)
from drive.files import MotorFile


@dataclass(frozen=True)
class CommissionResult:
    """What commissioning found (SI units).

    Attributes
    ----------
    R, L, psi_f, J, B : float
        Phase resistance (ohm), inductance (H), flux linkage (Wb), inertia (kg m^2), viscous
        friction (N m s).
    encoder_offset : float
        Electrical angle of the encoder's zero, rad, in [-pi, pi).
    pole_pairs : int
        The pole pairs given (and confirmed).
    p_measured : float
        Pole pairs seen by the encoder during the rotation check.
    counts_per_rev : int
        Encoder counts of a mechanical turn.
    u_dc : float
        DC link reported in ``Status`` while commissioning, V (0 if never reported).
    notes : mapping of str to float
        Side results: first R, inverter drop, spread of the L steps and of the offsets, test
        speed, steady-state friction.
    """

    R: float
    L: float
    psi_f: float
    J: float
    B: float
    encoder_offset: float
    pole_pairs: int
    p_measured: float
    counts_per_rev: int
    u_dc: float = 0.0
    notes: Mapping[str, float] = field(default_factory=dict)

    def motor_file(
        self, limits: CommissionLimits | None = None, t_ref_c: float | None = None
    ) -> MotorFile:
        """The motor file of docs/design.md for these values (the DC link as the ECU reported
        it; no dead time: commissioning does not measure it). ``limits``, the ones
        commissioning ran under, become the file's ``[limits]``: a run with the file stays
        within what was tried, until the motor's ratings replace them. ``t_ref_c``, the
        ambient (deg C) the motor was commissioned at, becomes ``[thermal]``'s reference (and
        ambient) of R and psi_f, its other keys ``ThermalParams``' defaults; None: no
        ``[thermal]``."""
        return MotorFile(
            MotorParams(
                R=self.R,
                L_d=self.L,
                L_q=self.L,
                psi_f=self.psi_f,
                p=self.pole_pairs,
                J=self.J,
                B=self.B,
            ),
            EncoderParams(counts_per_rev=self.counts_per_rev, offset=self.encoder_offset),
            InverterParams(u_dc=self.u_dc) if self.u_dc > 0 else InverterParams(),
            None if limits is None else RatedLimits(limits.i_max, limits.speed_max_rpm),
            thermal=None
            if t_ref_c is None
            else ThermalParams(t_ambient_c=t_ref_c, t_ref_c=t_ref_c),
        )

    def as_dict(self) -> dict[str, float]:
        """The values under the keys of docs/design.md's ``drive commission --json``."""
        return {
            "R_ohm": self.R,
            "L_h": self.L,
            "psi_f_wb": self.psi_f,
            "J_kgm2": self.J,
            "B_nms": self.B,
            "encoder_offset_rad": self.encoder_offset,
        }


@dataclass
class CommissionStats:
    """Extremes the host saw while the power stage was on (for the limit checks).

    Attributes
    ----------
    u_max : float
        Largest voltage vector magnitude commanded, V.
    i_max : float
        Largest measured current vector magnitude, A.
    speed_max_rpm : float
        Largest |speed| estimated, r/min.
    enabled_periods : int
        Periods served with the power stage on.
    """

    u_max: float = 0.0
    i_max: float = 0.0
    speed_max_rpm: float = 0.0
    enabled_periods: int = 0
