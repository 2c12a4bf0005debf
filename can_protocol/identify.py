"""The board identification's table: its indexes, ranges and the binary32 value field.

An ``IdentifyRequest`` writes the limits and the pole pairs (``PARAMETERS``) before ``START``;
the board answers with the results (``RESULTS``) once its ``REPORT`` says done. The exchange is
in docs/protocol.md ("Board identification").
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from enum import IntEnum

IDENTIFY_BIT = 8
"""``Identity.placements`` bit 3: the board identifies the motor on its own clock."""


class IdentifyIndex(IntEnum):
    """Indexes of the identification table (``IdentifyRequest.index``)."""

    I_MAX = 0
    SPEED_MAX = 1
    U_MAX = 2
    POLE_PAIRS = 3
    R_OHM = 16
    L_H = 17
    PSI_F_WB = 18
    J_KGM2 = 19
    B_NMS = 20
    ENCODER_OFFSET_RAD = 21
    P_MEASURED = 22


PARAMETERS: Mapping[IdentifyIndex, tuple[float, float]] = {
    IdentifyIndex.I_MAX: (0.01, 1000.0),
    IdentifyIndex.SPEED_MAX: (1.0, 1e5),
    IdentifyIndex.U_MAX: (0.1, 2000.0),
    IdentifyIndex.POLE_PAIRS: (1.0, 64.0),
}
"""What the host writes before ``START``, each with its accepted SI range (A, rad/s, V, a whole
number of pole pairs), ends included."""

RESULTS: tuple[IdentifyIndex, ...] = (
    IdentifyIndex.R_OHM,
    IdentifyIndex.L_H,
    IdentifyIndex.PSI_F_WB,
    IdentifyIndex.J_KGM2,
    IdentifyIndex.B_NMS,
    IdentifyIndex.ENCODER_OFFSET_RAD,
    IdentifyIndex.P_MEASURED,
)
"""What the host reads once the board reports done: ohm, H, Wb, kg m^2, N m s, rad, and the
pole pairs the encoder saw."""


def to_bits(value: float) -> int:
    """A value as the int32 the frame carries: its IEEE 754 binary32 bits."""
    (raw,) = struct.unpack("<i", struct.pack("<f", value))
    return int(raw)


def from_bits(raw: int) -> float:
    """The value of the int32 a frame carries (binary32 bits)."""
    (value,) = struct.unpack("<f", struct.pack("<i", raw))
    return float(value)


def accepts(index: IdentifyIndex, raw: int) -> bool:
    """Whether the board takes ``raw`` for the parameter ``index`` (finite, in range, a whole
    number of pole pairs)."""
    low, high = PARAMETERS[index]
    v = from_bits(raw)
    whole = index is not IdentifyIndex.POLE_PAIRS or v == round(v)
    return math.isfinite(v) and low <= v <= high and whole
