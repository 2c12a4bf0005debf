"""E2E protection: CRC8H2F against AUTOSAR's vectors, error detection, alive-counter rules."""

from __future__ import annotations

import itertools
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_protocol import codec, e2e
from can_protocol.messages import Feedback, VoltageCommand


def bitwise_crc8(data: bytes, poly: int, init: int = 0xFF, xor_out: int = 0xFF) -> int:
    """Bit-by-bit CRC-8, independent of the table-driven implementation."""
    c = init
    for byte in data:
        c ^= byte
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
    return c ^ xor_out


# AUTOSAR SWS CRC Library, CRC8H2F check values.
AUTOSAR_VECTORS = [
    ("00000000", 0x12),
    ("F20183", 0xC2),
    ("0FAA0055", 0xC6),
    ("00FF5511", 0x77),
    ("332255AABBCCDDEEFF", 0x11),
    ("926B55", 0x33),
    ("FFFFFFFF", 0x6C),
]


@pytest.mark.parametrize(("hex_data", "expected"), AUTOSAR_VECTORS)
def test_crc8h2f_autosar_vectors(hex_data: str, expected: int) -> None:
    assert e2e.crc8(bytes.fromhex(hex_data)) == expected


def test_crc8h2f_check_value() -> None:
    assert e2e.crc8(b"123456789") == 0xDF


@settings(max_examples=200)
@given(st.binary(max_size=16))
def test_table_crc_equals_bitwise(data: bytes) -> None:
    assert e2e.crc8(data) == bitwise_crc8(data, 0x2F)


@settings(max_examples=200)
@given(st.integers(0, 0x7FF), st.binary(min_size=2, max_size=8), st.data())
def test_crc_terms_add_up_to_the_crc(data_id: int, payload: bytes, data: st.DataObject) -> None:
    """The start register's term and one term per field (bytes, or 16-bit little-endian words,
    read signed or not) XOR to the register that the byte-wise CRC ends with."""
    n = len(payload) - 1
    register = e2e.crc_terms(n - 1)[e2e.crc_start(data_id)]
    i = 1
    while i <= n:
        if i < n and data.draw(st.booleans()):
            word = int.from_bytes(payload[i : i + 2], "little", signed=data.draw(st.booleans()))
            register ^= e2e.crc_terms(n - i - 1, 2)[word]
            i += 2
        else:
            register ^= e2e.crc_terms(n - i)[payload[i]]
            i += 1
    assert register ^ e2e.CRC8H2F_XOR_OUT == e2e.e2e_crc(data_id, payload)


def test_crc_terms_refuse_what_has_no_table() -> None:
    with pytest.raises(ValueError):
        e2e.crc_terms(-1)
    with pytest.raises(ValueError):
        e2e.crc_terms(3, 4)


@settings(max_examples=200)
@given(st.integers(0, 0xFFFF), st.binary(min_size=2, max_size=8))
def test_e2e_crc_covers_data_id_low_byte_first(data_id: int, payload: bytes) -> None:
    stream = bytes((data_id & 0xFF, data_id >> 8)) + payload[1:]
    assert e2e.e2e_crc(data_id, payload) == bitwise_crc8(stream, 0x2F)


def _frames(message: Feedback | VoltageCommand, count: int) -> list[tuple[int, bytes]]:
    rng = random.Random(20240611)
    frames = [codec.encode(message, 0)]
    for _ in range(count - 1):
        payload = bytes(rng.randrange(256) for _ in range(8))
        fid = frames[0][0]
        frames.append((fid, e2e.protect(fid, payload, rng.randrange(16))))
    return frames


@pytest.mark.parametrize(
    "message",
    [Feedback(12.5, -3.25, 4096), VoltageCommand(3, 230.0, -115.5)],
    ids=["Feedback", "VoltageCommand"],
)
def test_every_1_2_3_bit_error_is_rejected(message: Feedback | VoltageCommand) -> None:
    """Hamming distance 4 at 64 bits: all 43 744 patterns of 1..3 flipped bits are caught."""
    for fid, data in _frames(message, 3):
        assert isinstance(codec.decode(fid, data), codec.Decoded)
        word = int.from_bytes(data, "little")
        undetected = 0
        for n in (1, 2, 3):
            for bits in itertools.combinations(range(64), n):
                error = sum(1 << b for b in bits)
                corrupted = (word ^ error).to_bytes(8, "little")
                if codec.decode(fid, corrupted) is not codec.Rejection.CRC:
                    undetected += 1
        assert undetected == 0


def test_j1850_polynomial_misses_3_bit_errors_at_64_bits() -> None:
    """Why not SAE J1850 (0x1D): some 3-bit errors of an 8-byte frame pass its CRC."""
    table = e2e.make_crc8_table(0x1D)
    data_id = 0x011
    payload = bytearray(bytes.fromhex("00 05 c8 00 0c fe ff 3f"))
    payload[0] = e2e.crc8(bytes((data_id, 0)) + payload[1:], table)

    def passes(frame: bytes) -> bool:
        return e2e.crc8(bytes((data_id, 0)) + frame[1:], table) == frame[0]

    word = int.from_bytes(payload, "little")
    missed = [
        bits
        for bits in itertools.combinations(range(64), 3)
        if passes((word ^ sum(1 << b for b in bits)).to_bytes(8, "little"))
    ]
    assert missed, "0x1D unexpectedly detects every 3-bit error at 64 bits"
    # The same data under 0x2F catches all of them (the exhaustive test above, for one pattern).
    for bits in missed[:50]:
        corrupted = (word ^ sum(1 << b for b in bits)).to_bytes(8, "little")
        assert e2e.e2e_crc(data_id, corrupted) != corrupted[0]


def test_alive_counter_wraps_15_to_0() -> None:
    counter = e2e.AliveCounter()
    assert [counter.next() for _ in range(18)] == [*range(16), 0, 1]


def test_counter_check_classification() -> None:
    check = e2e.CounterCheck(max_delta=2)
    assert check.check(7) == e2e.RESULT_INITIAL  # first frame after start resyncs
    assert check.check(8).status is e2e.E2EStatus.OK
    assert check.check(8).status is e2e.E2EStatus.REPEATED
    assert check.check(10) == e2e.E2EResult(e2e.E2EStatus.OK_SOME_LOST, 1)
    assert check.check(13).status is e2e.E2EStatus.WRONG_SEQUENCE
    assert check.last == 13  # resynchronised: the next consecutive frame is OK again
    assert check.check(14).status is e2e.E2EStatus.OK
    assert check.check(15).status is e2e.E2EStatus.OK
    assert check.check(0).status is e2e.E2EStatus.OK  # wrap
    assert check.check(2) == e2e.E2EResult(e2e.E2EStatus.OK_SOME_LOST, 1)  # over the wrap


def test_counter_check_strict_rejects_any_skip() -> None:
    check = e2e.CounterCheck(max_delta=1)
    check.check(0)
    assert check.check(2).status is e2e.E2EStatus.WRONG_SEQUENCE
    assert check.check(3).status is e2e.E2EStatus.OK


def test_counter_check_reset_and_limits() -> None:
    check = e2e.CounterCheck()
    check.check(3)
    check.reset()
    assert check.last is None
    assert check.check(9) == e2e.RESULT_INITIAL
    for bad in (0, 8):
        with pytest.raises(ValueError):
            e2e.CounterCheck(bad)


@settings(max_examples=200)
@given(st.integers(0, 15), st.integers(0, 15), st.integers(1, 7))
def test_counter_check_delta_rule(first: int, second: int, max_delta: int) -> None:
    check = e2e.CounterCheck(max_delta)
    check.check(first)
    result = check.check(second)
    delta = (second - first) % 16
    if delta == 0:
        assert result.status is e2e.E2EStatus.REPEATED
    elif delta == 1:
        assert result == e2e.RESULT_OK
    elif delta <= max_delta:
        assert result == e2e.E2EResult(e2e.E2EStatus.OK_SOME_LOST, delta - 1)
    else:
        assert result.status is e2e.E2EStatus.WRONG_SEQUENCE
    assert result.accepted == (delta != 0 and delta <= max_delta)


def test_e2e_checker_whole_frame() -> None:
    checker = e2e.E2EChecker(data_id=0x21, max_delta=2)
    frames = [e2e.protect(0x21, bytes(8), c) for c in (4, 5, 5, 7)]
    statuses = [checker.check(f).status for f in frames]
    assert statuses == [
        e2e.E2EStatus.INITIAL,
        e2e.E2EStatus.OK,
        e2e.E2EStatus.REPEATED,
        e2e.E2EStatus.OK_SOME_LOST,
    ]
    bad = bytes([frames[0][0] ^ 1]) + frames[0][1:]
    assert checker.check(bad).status is e2e.E2EStatus.BAD_CRC
    assert checker.check(b"\x00").status is e2e.E2EStatus.BAD_CRC
    # The same payload under another data ID (another message or node) fails its CRC.
    assert e2e.E2EChecker(data_id=0x22).check(frames[0]).status is e2e.E2EStatus.BAD_CRC


def test_codec_frames_pass_the_reference_checker() -> None:
    fid, data = codec.encode(VoltageCommand(1, 10.0, -10.0), counter=11, node=3)
    result = e2e.E2EChecker(fid).check(data)
    assert result.accepted
    assert data[1] & 0x0F == 11
