"""The drive placement's configuration table: its indexes, units, ranges and CRC-32.

A ``ConfigRequest`` writes one index as a scaled int32 (``value * scale`` in SI units); a
``COMMIT`` carries the CRC-32 of every index's raw value in index order (``table_crc``). The
table and the exchange are in docs/protocol.md ("Configuration table").
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum

from .errors import InvalidInput


class Placement(IntEnum):
    """Where the current loop runs (``ConfigIndex.PLACEMENT``)."""

    HOST = 0
    """The host closes the current and speed loops every ECU period (``VoltageCommand``)."""
    DRIVE = 1
    """The ECU closes the current loop from ``CurrentSetpoint`` frames."""


class CurrentScheme(IntEnum):
    """The drive placement's current law (``ConfigIndex.SCHEME``)."""

    BASELINE = 0
    """Deadbeat predictive current control."""
    OBSERVER = 1
    """Deadbeat with the adaptive current disturbance observer."""


class CurrentMode(IntEnum):
    """What the board's current loop makes of a setpoint's torque (``ConfigIndex.CURRENT_MODE``)."""

    CURRENT = 0
    """A current, through the configured model's k_t: a speed or position loop closes on it."""
    TORQUE = 1
    """Torque mode: the host's torque-mode loop, whose flux estimate corrects k_t and whose
    disturbance observer holds i_q against the model's errors, for torque with no outer loop."""


PLACEMENT_BITS = {Placement.HOST: 1, Placement.DRIVE: 2}
"""``Identity.placements``: the bit of each placement a board supports."""
SCHEME_BITS = {CurrentScheme.BASELINE: 1, CurrentScheme.OBSERVER: 2}
"""``Identity.schemes``: the bit of each drive-placement scheme a board supports."""


class ConfigIndex(IntEnum):
    """Indexes of the configuration table (``ConfigRequest.index``)."""

    PLACEMENT = 0
    SCHEME = 1
    R = 2
    L_D = 3
    L_Q = 4
    PSI_F = 5
    POLE_PAIRS = 6
    ENCODER_OFFSET = 7
    CURRENT_BANDWIDTH = 8
    REFERENCE_FILTER = 9
    FIELD_WEAKENING = 10
    I_Q_MAX = 11
    ESTIMATOR_BANDWIDTH = 12
    OBSERVER_ADAPTIVE = 13
    OBSERVER_W_C0_FIXED = 14
    OBSERVER_E_MAX = 15
    OBSERVER_W_C0_MIN = 16
    OBSERVER_W_C0_MAX = 17
    OBSERVER_TAU_W_E = 18
    SETPOINT_PERIOD = 19
    SETPOINT_TIMEOUT = 20
    CURRENT_MODE = 21


@dataclass(frozen=True, slots=True)
class ConfigEntry:
    """One index of the table.

    Attributes
    ----------
    scale : float
        SI value of one raw count.
    minimum, maximum : float
        Accepted SI range, ends included (``OUT_OF_RANGE`` outside).
    unit : str
        SI unit of the value.
    zero_means_none : bool
        Raw 0 stands for "none" (a loop or filter that is off), whatever the range.
    """

    scale: float
    minimum: float
    maximum: float
    unit: str
    zero_means_none: bool = False

    def raw(self, value: float | None) -> int:
        """The int32 a value is sent as (None: 0 where that means none)."""
        if value is None:
            if not self.zero_means_none:
                raise InvalidInput("this index has no 'none' value")
            return 0
        return round(value / self.scale)

    def value(self, raw: int) -> float | None:
        """The SI value of a raw int32 (None: 0 where that means none)."""
        if raw == 0 and self.zero_means_none:
            return None
        # Divided by the counts per unit, not times the scale: 2857000 / 1e6 is 2.857, the
        # value that was written, where 2857000 * 1e-6 is not.
        return raw / round(1.0 / self.scale) if self.scale < 1 else raw * self.scale

    def accepts(self, raw: int) -> bool:
        """Whether the ECU takes this raw value (range and int32)."""
        if not -(2**31) <= raw < 2**31:
            return False
        if raw == 0 and self.zero_means_none:
            return True
        v = self.value(raw)
        return v is not None and math.isfinite(v) and self.minimum <= v <= self.maximum


_RAD_S = ConfigEntry(1e-3, 1.0, 1e6, "rad/s", zero_means_none=True)
CONFIG_TABLE: Mapping[ConfigIndex, ConfigEntry] = {
    ConfigIndex.PLACEMENT: ConfigEntry(1, 0, 1, "-"),
    ConfigIndex.SCHEME: ConfigEntry(1, 0, 1, "-"),
    ConfigIndex.R: ConfigEntry(1e-6, 1e-4, 100.0, "Ohm"),
    ConfigIndex.L_D: ConfigEntry(1e-9, 1e-6, 1.0, "H"),
    ConfigIndex.L_Q: ConfigEntry(1e-9, 1e-6, 1.0, "H"),
    ConfigIndex.PSI_F: ConfigEntry(1e-6, 1e-4, 10.0, "Wb"),
    ConfigIndex.POLE_PAIRS: ConfigEntry(1, 1, 64, "-"),
    ConfigIndex.ENCODER_OFFSET: ConfigEntry(1e-6, -2 * math.pi, 2 * math.pi, "rad"),
    ConfigIndex.CURRENT_BANDWIDTH: _RAD_S,
    ConfigIndex.REFERENCE_FILTER: _RAD_S,
    ConfigIndex.FIELD_WEAKENING: _RAD_S,
    ConfigIndex.I_Q_MAX: ConfigEntry(1e-6, 0.01, 1000.0, "A"),
    ConfigIndex.ESTIMATOR_BANDWIDTH: ConfigEntry(1e-3, 1.0, 1e6, "rad/s"),
    ConfigIndex.OBSERVER_ADAPTIVE: ConfigEntry(1, 0, 1, "-"),
    ConfigIndex.OBSERVER_W_C0_FIXED: ConfigEntry(1e-3, 1.0, 1e6, "rad/s"),
    ConfigIndex.OBSERVER_E_MAX: ConfigEntry(1e-6, 1e-3, 1000.0, "A"),
    ConfigIndex.OBSERVER_W_C0_MIN: ConfigEntry(1e-3, 1.0, 1e6, "rad/s"),
    ConfigIndex.OBSERVER_W_C0_MAX: ConfigEntry(1e-3, 1.0, 1e6, "rad/s"),
    ConfigIndex.OBSERVER_TAU_W_E: ConfigEntry(1e-6, 1e-5, 10.0, "s"),
    ConfigIndex.SETPOINT_PERIOD: ConfigEntry(1e-6, 1e-5, 1e-2, "s"),
    ConfigIndex.SETPOINT_TIMEOUT: ConfigEntry(1e-6, 1e-3, 1.0, "s"),
    ConfigIndex.CURRENT_MODE: ConfigEntry(1, 0, 1, "-"),
}
"""Every index's unit, scale and range (docs/protocol.md, "Configuration table")."""

SETPOINT_RAMP_S = 0.01
"""``SETPOINT_TIMEOUT``'s reaction: the q reference ramps linearly to 0 over this time, s ..."""
SETPOINT_HOLD_S = 0.002
"""... then holds 0 for this time, s (the current follows its reference with a lag), before the
power stage goes off."""

SETPOINT_RATE_MIN_HZ = 100.0
SETPOINT_RATE_MAX_HZ = 2000.0
"""The host's setpoint rate `drive run --placement drive` takes, Hz (the protocol takes any
``SETPOINT_PERIOD`` from the ECU's period, a whole number of them, up to 10 ms)."""


def table_crc(raw: Mapping[ConfigIndex, int]) -> int:
    """CRC-32 (zlib's, IEEE 802.3) over every index's raw value, int32 little-endian, in index
    order, sent in ``COMMIT`` as the int32 of the same bits.

    Raises
    ------
    InvalidInput
        An index is missing.
    """
    missing = [i.name for i in ConfigIndex if i not in raw]
    if missing:
        raise InvalidInput(f"configuration table incomplete: {', '.join(missing)}")
    data = b"".join(struct.pack("<i", raw[i]) for i in ConfigIndex)
    return as_int32(zlib.crc32(data))


def as_int32(value: int) -> int:
    """An unsigned 32-bit value as the two's-complement int32 of the same bits."""
    value &= 0xFFFFFFFF
    return value - (1 << 32) if value >= 1 << 31 else value
