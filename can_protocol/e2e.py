"""End-to-end protection in the manner of AUTOSAR E2E: a CRC-8 and a 4-bit alive counter.

Byte 0 is the CRC8H2F over the data ID (the frame's own 11-bit identifier) and payload bytes
1 .. DLC-1; byte 1, bits 0..3, the alive counter. ``CounterCheck`` applies the receiver's
counter rule with the DBC's per-message ``max_delta`` (``E2EMaxDeltaCounter``, 1..7). The
layout, the rules, the choice of 0x2F and worked examples are in docs/protocol.md
("E2E protection").
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum
from typing import NamedTuple

COUNTER_MODULO = 16
"""The alive counter is 4 bits wide: 0..15, then 0 again."""

CRC8H2F_POLY = 0x2F
CRC8H2F_INIT = 0xFF
CRC8H2F_XOR_OUT = 0xFF

DEFAULT_MAX_DELTA = 2
"""Largest accepted counter step of a cyclic frame: one isolated lost frame is tolerated."""

MAX_DELTA_LIMIT = 7
"""Largest ``max_delta`` allowed: beyond half the counter range a jump and a replay look alike."""


def make_crc8_table(poly: int) -> tuple[int, ...]:
    """Lookup table of a non-reflected CRC-8 with generator polynomial ``poly``.

    Parameters
    ----------
    poly : int
        Generator polynomial without its x^8 term, normal (MSB-first) notation, e.g. 0x2F.

    Returns
    -------
    tuple of int
        256 entries: the CRC register after shifting one byte ``i`` through a zero register.
    """
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


CRC8H2F_TABLE = make_crc8_table(CRC8H2F_POLY)


def crc8(
    data: bytes | bytearray | memoryview | Sequence[int],
    table: Sequence[int] = CRC8H2F_TABLE,
    init: int = CRC8H2F_INIT,
    xor_out: int = CRC8H2F_XOR_OUT,
) -> int:
    """Non-reflected, table-driven CRC-8 of ``data``.

    Parameters
    ----------
    data : bytes-like or sequence of int
        The bytes, in transmission order.
    table : sequence of int
        A table from ``make_crc8_table``; defaults to CRC8H2F (polynomial 0x2F).
    init, xor_out : int
        Initial register value and final XOR; AUTOSAR CRC8H2F uses 0xFF for both.

    Returns
    -------
    int
        The CRC, 0..255. ``crc8(b"123456789") == 0xDF`` (the CRC8H2F check value).
    """
    c = init
    for b in data:
        c = table[c ^ b]
    return c ^ xor_out


def crc_start(data_id: int) -> int:
    """CRC8H2F register after the data ID (low byte, then high byte), before the payload.

    Precomputing this per frame ID saves two table steps per frame on the hot path.
    """
    t = CRC8H2F_TABLE
    return t[t[CRC8H2F_INIT ^ (data_id & 0xFF)] ^ ((data_id >> 8) & 0xFF)]


def crc_terms(after: int, width: int = 1) -> tuple[int, ...]:
    """What a little-endian field adds to the CRC8H2F register at the end of a message.

    The table-driven CRC is linear over GF(2): with ``T`` one table step and n bytes
    b_0 .. b_(n-1) shifted in after the register s, the register at the end is
    T^n(s) xor T^n(b_0) xor T^(n-1)(b_1) xor ... xor T(b_(n-1)). Each byte, and so each field,
    adds a term of its own: one lookup per field instead of one per byte, read straight from
    the field's raw value (the codec's generated functions).

    Parameters
    ----------
    after : int
        Bytes that follow the field in the message (0 for the last one). The term of a start
        register s before n bytes is ``crc_terms(n - 1)[s]``.
    width : int
        1 (256 entries) or 2 (65536, indexed by the little-endian 16-bit value). A negative
        index is the two's complement value, as Python's tuple indexing wraps.

    Returns
    -------
    tuple of int
        The term of every value, before the final XOR.
    """
    if width not in (1, 2) or after < 0:
        raise ValueError(f"no terms for width {width} with {after} bytes after the field")
    terms = [CRC8H2F_TABLE]  # terms[k]: T^(k+1), a byte with k bytes after it
    for _ in range(after + width - 1):
        terms.append(tuple(CRC8H2F_TABLE[c] for c in terms[-1]))
    if width == 1:
        return terms[after]
    low, high = terms[after + 1], terms[after]
    return tuple(h ^ lo for h in high for lo in low)


def e2e_crc(data_id: int, payload: bytes | bytearray | memoryview) -> int:
    """E2E CRC of a frame: CRC8H2F over the data ID and ``payload[1:]``.

    Parameters
    ----------
    data_id : int
        16-bit data ID of the message (here: its 11-bit arbitration ID).
    payload : bytes-like
        The whole frame payload, CRC byte included (byte 0 is skipped).

    Returns
    -------
    int
        The CRC to put in byte 0.
    """
    t = CRC8H2F_TABLE
    c = crc_start(data_id)
    for b in payload[1:]:
        c = t[c ^ b]
    return c ^ CRC8H2F_XOR_OUT


def protect(data_id: int, payload: bytes | bytearray, counter: int) -> bytes:
    """Write the alive counter and the CRC into a frame payload.

    Parameters
    ----------
    data_id : int
        16-bit data ID of the message.
    payload : bytes-like
        The frame payload, at least 2 bytes; byte 0 and the low nibble of byte 1 are overwritten.
    counter : int
        Alive counter, taken modulo 16.

    Returns
    -------
    bytes
        The protected payload.
    """
    if len(payload) < 2:
        raise ValueError(f"an E2E-protected payload has at least 2 bytes, got {len(payload)}")
    frame = bytearray(payload)
    frame[1] = (frame[1] & 0xF0) | (counter % COUNTER_MODULO)
    frame[0] = e2e_crc(data_id, frame)
    return bytes(frame)


class AliveCounter:
    """Sender side: the 4-bit alive counter of one message of one node.

    Starts at 0; ``next()`` returns the value for the frame about to be sent and advances.
    """

    __slots__ = ("value",)

    def __init__(self, start: int = 0) -> None:
        self.value = start % COUNTER_MODULO

    def next(self) -> int:
        """Counter for the next frame, 0..15; wraps 15 -> 0."""
        v = self.value
        self.value = (v + 1) & 0x0F
        return v


class E2EStatus(Enum):
    """How a receiver classifies a frame (AUTOSAR E2E profile 1 statuses, renamed)."""

    INITIAL = "initial"
    """First frame after start or reset: accepted, synchronises the checker."""
    OK = "ok"
    """Counter advanced by 1: accepted."""
    OK_SOME_LOST = "ok_some_lost"
    """Counter advanced by 2..max_delta: accepted, delta - 1 frames were lost."""
    REPEATED = "repeated"
    """Same counter as the last accepted frame: rejected."""
    WRONG_SEQUENCE = "wrong_sequence"
    """Counter jumped by more than max_delta: rejected, the checker resynchronises."""
    BAD_CRC = "bad_crc"
    """The CRC does not match: rejected, the checker is unchanged."""

    @property
    def accepted(self) -> bool:
        """Whether the receiver may act on a frame with this status."""
        return self in _ACCEPTED


_ACCEPTED = frozenset({E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK_SOME_LOST})


class E2EResult(NamedTuple):
    """The verdict on one frame: its status and how many frames were lost before it."""

    status: E2EStatus
    lost: int = 0

    @property
    def accepted(self) -> bool:
        """Whether the receiver may act on the frame."""
        return self.status in _ACCEPTED


RESULT_INITIAL = E2EResult(E2EStatus.INITIAL)
RESULT_OK = E2EResult(E2EStatus.OK)
RESULT_REPEATED = E2EResult(E2EStatus.REPEATED)
RESULT_WRONG_SEQUENCE = E2EResult(E2EStatus.WRONG_SEQUENCE)
RESULT_BAD_CRC = E2EResult(E2EStatus.BAD_CRC)


class CounterCheck:
    """Receiver side: the alive-counter check of one message of one node.

    Parameters
    ----------
    max_delta : int
        Largest accepted counter step, 1..7 (1: no loss tolerated). See the module docstring.
    """

    __slots__ = ("_last", "_results", "max_delta")

    def __init__(self, max_delta: int = DEFAULT_MAX_DELTA) -> None:
        if not 1 <= max_delta <= MAX_DELTA_LIMIT:
            raise ValueError(f"max_delta must be in 1..{MAX_DELTA_LIMIT}, got {max_delta}")
        self.max_delta = max_delta
        self._last = -1
        # One preallocated verdict per counter step keeps the per-frame path allocation-free.
        results = [RESULT_REPEATED, RESULT_OK]
        results += [E2EResult(E2EStatus.OK_SOME_LOST, d - 1) for d in range(2, max_delta + 1)]
        results += [RESULT_WRONG_SEQUENCE] * (COUNTER_MODULO - len(results))
        self._results = tuple(results)

    def reset(self) -> None:
        """Forget the last counter: the next frame is accepted as ``INITIAL``."""
        self._last = -1

    @property
    def last(self) -> int | None:
        """Counter of the last accepted (or resynchronising) frame, None before the first."""
        return None if self._last < 0 else self._last

    def check(self, counter: int) -> E2EResult:
        """Classify a frame with a correct CRC by its alive counter (0..15).

        Returns
        -------
        E2EResult
            ``INITIAL``, ``OK``, ``OK_SOME_LOST`` (accepted) or ``REPEATED``,
            ``WRONG_SEQUENCE`` (rejected).
        """
        counter &= 0x0F
        last = self._last
        if last < 0:
            self._last = counter
            return RESULT_INITIAL
        result = self._results[(counter - last) & 0x0F]
        if result is not RESULT_REPEATED:
            # Accepted frames move the checker on; a wrong sequence resynchronises it so that
            # one jump costs one rejected frame, not all frames until the counter comes round.
            self._last = counter
        return result


class E2EChecker:
    """Receiver side for a whole frame: CRC, then counter, of one message of one node.

    The fast codec checks the CRC itself and feeds ``CounterCheck`` directly; this class is the
    reference form of the same rules, for tools and for firmware authors to read.

    Parameters
    ----------
    data_id : int
        16-bit data ID of the message.
    max_delta : int
        See ``CounterCheck``.
    """

    __slots__ = ("counter_check", "data_id")

    def __init__(self, data_id: int, max_delta: int = DEFAULT_MAX_DELTA) -> None:
        self.data_id = data_id
        self.counter_check = CounterCheck(max_delta)

    def check(self, payload: bytes | bytearray | memoryview) -> E2EResult:
        """Classify a protected payload (CRC in byte 0, counter in byte 1 bits 0..3).

        A payload shorter than 2 bytes cannot carry the E2E header and is ``BAD_CRC``.
        """
        if len(payload) < 2 or e2e_crc(self.data_id, payload) != payload[0]:
            return RESULT_BAD_CRC
        return self.counter_check.check(payload[1] & 0x0F)
