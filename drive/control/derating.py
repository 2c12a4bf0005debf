"""Winding temperature to current limit: linear derating, and OVERTEMPERATURE beyond the maximum.

The current limit is 100 % up to ``t_warning_c``, falls linearly to ``floor`` at ``t_max_c``; an
estimate beyond ``t_max_c`` latches OVERTEMPERATURE on the host (docs/faults.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from can_protocol.errors import InvalidInput

OVERTEMPERATURE = "OVERTEMPERATURE"
"""The host fault of a winding temperature estimate beyond ``ThermalLimits.t_max_c``."""


@dataclass(frozen=True)
class ThermalLimits:
    """The motor's temperature coefficients and limits (the motor file's ``[thermal]``).

    Parameters
    ----------
    t_ref_c : float
        Temperature at which the model's R and psi_f hold (commissioning's ambient), deg C.
    alpha_cu : float
        Copper's temperature coefficient of resistance, 1/K (0.00393: annealed copper).
    alpha_psi : float
        The magnet's temperature coefficient of flux linkage, 1/K, negative (-0.001: NdFeB's
        reversible coefficient of remanence, -0.09 to -0.12 %/K).
    t_warning_c : float
        Winding temperature the derating starts at, deg C.
    t_max_c : float
        Winding temperature the current limit reaches ``floor`` at; beyond it OVERTEMPERATURE,
        deg C (155: insulation class F).
    floor : float
        Share of the current limit left at ``t_max_c``, in [0, 1).
    """

    t_ref_c: float = 25.0
    alpha_cu: float = 0.00393
    alpha_psi: float = -0.001
    t_warning_c: float = 120.0
    t_max_c: float = 155.0
    floor: float = 0.0

    def __post_init__(self) -> None:
        for name in ("t_ref_c", "alpha_cu", "alpha_psi", "t_warning_c", "t_max_c", "floor"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise InvalidInput(f"thermal {name} must be a finite number, got {value!r}")
        if self.alpha_cu <= 0.0:
            raise InvalidInput(f"thermal alpha_cu must be positive, got {self.alpha_cu!r}")
        if self.alpha_psi >= 0.0:
            raise InvalidInput(f"thermal alpha_psi must be negative, got {self.alpha_psi!r}")
        if not self.t_ref_c < self.t_warning_c < self.t_max_c:
            raise InvalidInput(
                f"thermal temperatures must rise t_ref_c < t_warning_c < t_max_c, got "
                f"{self.t_ref_c!r}, {self.t_warning_c!r}, {self.t_max_c!r}"
            )
        if not 0.0 <= self.floor < 1.0:
            raise InvalidInput(f"thermal floor must be in [0, 1), got {self.floor!r}")

    def winding_c(self, R: float, R_ref: float) -> float:
        """Winding temperature of a resistance ``R`` (ohm) whose value at ``t_ref_c`` is
        ``R_ref``, deg C: t_ref + (R / R_ref - 1) / alpha_cu."""
        return self.t_ref_c + (R / R_ref - 1.0) / self.alpha_cu

    def magnet_c(self, psi_f: float, psi_f_ref: float) -> float:
        """Magnet temperature of a flux linkage ``psi_f`` (Wb) whose value at ``t_ref_c`` is
        ``psi_f_ref``, deg C: t_ref + (psi_f / psi_f_ref - 1) / alpha_psi."""
        return self.t_ref_c + (psi_f / psi_f_ref - 1.0) / self.alpha_psi

    def share(self, t_winding_c: float) -> float:
        """Share of the current limit at a winding temperature (deg C): 1 up to the warning,
        linear down to ``floor`` at the maximum, ``floor`` beyond."""
        x = (self.t_max_c - t_winding_c) / (self.t_max_c - self.t_warning_c)
        x = 1.0 if x > 1.0 else (0.0 if x < 0.0 else x)
        return self.floor + (1.0 - self.floor) * x

    def fault(self, t_winding_c: float) -> str | None:
        """OVERTEMPERATURE's message beyond the maximum, None within it."""
        if t_winding_c <= self.t_max_c:
            return None
        return (
            f"{OVERTEMPERATURE}: estimated winding temperature {t_winding_c:.1f} C beyond the "
            f"maximum of {self.t_max_c:g} C"
        )
