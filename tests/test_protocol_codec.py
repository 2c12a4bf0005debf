"""The fast codec: golden bytes, equivalence with cantools, saturation, robustness, receiver."""

from __future__ import annotations

import dataclasses
import inspect
import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_protocol import EXTENDED_FLAG, codec, dbc, e2e
from can_protocol.messages import (
    MESSAGE_CLASSES,
    ConfigRequest,
    ConfigValue,
    Control,
    CurrentSetpoint,
    Diagnostics,
    Encoder,
    Feedback,
    FreshnessSync,
    GroupSetpoint,
    HostHeartbeat,
    IdentifyRequest,
    IdentifyValue,
    Identity,
    Limits,
    LoadCommand,
    Message,
    SecuredSetpoint,
    Status,
    TelemetryCurrent,
    TelemetryObserver,
    TelemetrySpeed,
    TelemetryThermal,
    TelemetryVoltage,
    VoltageCommand,
)
from can_protocol.values import (
    ConfigOp,
    ConfigStatus,
    Fault,
    HostState,
    IdentifyOp,
    IdentifyStatus,
    Request,
    State,
)

# Encoded with counter 5 on node 1. Checked by hand for the scaled fields, e.g. Feedback:
# byte 1 = counter 5 | the encoder's low nibble (16383 = 0x3fff: f) << 4 = f5, bytes 2-3 the
# encoder's other 16 bits (0x3ff = ff 03), i_a 1.0 A / 0.005 = 200 = c8 00, i_b -2.5 A = -500 =
# 0c fe; the second Feedback carries the largest 20-bit count, 2^20 - 1 = 0xfffff.
# Protocol version 2: Control and HostHeartbeat are 8 bytes, with SecOC's flag (byte 1 bit 4),
# freshness (byte 3) and MAC (bytes 4..7) sent as 0 by the codec (secoc.py writes them);
# Status carries the ECU's authentication flag in byte 1 bit 4 (0x15 = flag 1, counter 5).
GOLDEN: list[tuple[Message, int, str]] = [
    (Feedback(1.0, -2.5, 16383), 0x011, "b1 f5 ff 03 c8 00 0c fe"),
    (Feedback(0.0, 0.0, (1 << 20) - 1), 0x011, "eb f5 ff ff 00 00 00 00"),
    (VoltageCommand(9, 120.5, -310.24), 0x021, "f3 95 89 17 68 c3 00 00"),
    (Control(Request.ENABLE_OPERATION), 0x031, "48 05 02 00 00 00 00 00"),
    (
        Status(State.OPERATION_ENABLED, Fault.OVERCURRENT, 540.0, 3),
        0x041,
        "89 05 04 01 18 15 03 00",
    ),
    (
        Status(State.OPERATION_ENABLED, Fault.OVERCURRENT, 540.0, 3, authentication=1),
        0x041,
        "53 15 04 01 18 15 03 00",
    ),
    (HostHeartbeat(HostState.RUNNING), 0x051, "b2 05 02 00 00 00 00 00"),
    (FreshnessSync(3, 0x01020304), 0x061, "d1 05 03 00 04 03 02 01"),
    # Version 3. CurrentSetpoint: a_ff -100 rad/s^2 = 9c ff, i_q_ref 12.5 A / 0.005 = 2500 =
    # c4 09, tau_ff -2.5 N m / 0.01 = -250 = 06 ff.
    (CurrentSetpoint(-100.0, 12.5, -2.5), 0x071, "9b 05 9c ff c4 09 06 ff"),
    # Status.configured in byte 1 bit 5 (0x25 = configured 1, counter 5), fault 12.
    (
        Status(State.OPERATION_ENABLED, Fault.SETPOINT_TIMEOUT, 540.0, 3, configured=1),
        0x041,
        "ae 25 04 0c 18 15 03 00",
    ),
    # GroupSetpoint (type 12, group 1): slots 1, 2 and 4 (0xb in byte 1 bits 4..7), 12-bit
    # offset binary at 1/32 A, raw 2048 = 0 A: 1 A = 2080 = 0x820, -2.5 A = 1968 = 0x7b0,
    # 63.97 A = 0xfff, -64 A = 0x000; slot 1 in byte 2 and byte 3's low nibble, slot 2 in
    # byte 3's high nibble and byte 4, and so on.
    (GroupSetpoint(0b1011, 1.0, -2.5, 63.96875, -64.0), 0x0C1, "cc b5 20 08 7b ff 0f 00"),
    # SecuredSetpoint (type 13) as the codec sends it, SecOC signals 0 (secoc.protect writes
    # them): -2.5 A = raw -500 = 0xfe0c at 0.005 A in bytes 2..3.
    (SecuredSetpoint(-2.5), 0x0D1, "16 05 0c fe 00 00 00 00"),
    (TelemetrySpeed(300.0, -200.5, 1234.5), 0x081, "9f 05 b8 0b 2b f8 a5 09"),
    (TelemetryCurrent(0.5, -10.0, 12.345), 0x091, "da 05 64 00 30 f8 a5 09"),
    (TelemetryVoltage(24.0, -48.5, 300.0), 0x0A1, "ef 05 b0 04 87 f6 2c 01"),
    (TelemetryObserver(1000.0, -2000.0, 5.25), 0x0B1, "6c 05 f4 01 18 fc 0d 02"),
    # R 1.25 / 0.0005 = 2500 = 0x9C4: its low nibble 4 above the counter's 5 (0x45), then 9c;
    # psi_f 0.95 / 1e-4 = 9500 = 1c 25; 123 C + 40 = a3, 67 C + 40 = 6b; share 0.8 / 0.005 = a0.
    (TelemetryThermal(1.25, 0.95, 123.0, 67.0, 0.8), 0x0E1, "30 45 9c 1c 25 a3 6b a0"),
    # Identity: version 2, 20 periods, T_s 100 us = 100 = 64 00, heartbeat 0.05 s / 1e-4 = 500.
    # A version-2 board's Identity decodes as before, its capability bits 0.
    (Identity(2, 20, 1e-4, 0.05), 0x601, "e6 05 02 14 64 00 f4 01"),
    # Version 3: placements 3 in byte 1 bits 4..7 (0x35 with counter 5), schemes 3 in bits
    # 6..7 of byte 3 beside watchdog_periods 20 (0xd4).
    (Identity(3, 20, 1e-4, 0.05, 3, 3), 0x601, "cc 35 03 d4 64 00 f4 01"),
    # Board identification: placements bit 3 (11 = 0xb).
    (Identity(3, 20, 1e-4, 0.05, 11, 3), 0x601, "fe b5 03 d4 64 00 f4 01"),
    # Limits: 35 A / 0.01 = 3500 = ac 0d, 400 V / 0.1 = 4000 = a0 0f, 700 V = 7000 = 58 1b.
    (Limits(35.0, 400.0, 700.0), 0x611, "21 05 ac 0d a0 0f 58 1b"),
    # Encoder: 65536 counts (a 16-bit encoder) = 00 00 01 00, 4000 r/min = a0 0f.
    (Encoder(65536, 4000.0), 0x621, "3b 05 00 00 01 00 a0 0f"),
    # Version 3: group_setpoint 1 in byte 1 bit 4.
    (Encoder(65536, 4000.0, 1), 0x621, "e1 15 00 00 01 00 a0 0f"),
    # Diagnostics: rejected_value 3 in the high nibble of byte 1 beside counter 5.
    (Diagnostics(3, 1, 2, 3, 4, 5, 6), 0x631, "e1 35 01 02 03 04 05 06"),
    # ConfigRequest WRITE (op 1 in byte 1 bits 4..7) of index 2 (R) = 1.25 Ohm in uOhm:
    # 1250000 = d0 12 13 00.
    (ConfigRequest(ConfigOp.WRITE, 2, 1_250_000), 0x641, "5c 15 02 00 d0 12 13 00"),
    # ConfigValue COMMIT answered MISMATCH (4) with the ECU's CRC-32 as int32: -123456789 =
    # 0xf8a432eb.
    (
        ConfigValue(ConfigOp.COMMIT, 0, ConfigStatus.MISMATCH, -123456789),
        0x651,
        "09 25 00 04 eb 32 a4 f8",
    ),
    # IdentifyRequest WRITE (op 1) of index 0 (I_MAX) = 5.0 A as binary32 0x40a00000.
    (IdentifyRequest(IdentifyOp.WRITE, 0, 0x40A00000), 0x661, "61 15 00 00 00 00 a0 40"),
    # IdentifyValue REPORT (op 3) of a finished plan: step 9 of 9, OK.
    (IdentifyValue(IdentifyOp.REPORT, 9, IdentifyStatus.OK, 9), 0x671, "bb 35 09 00 09 00 00 00"),
    (LoadCommand(-5.0), 0x701, "0c fe"),
]


def assert_close(decoded: Message, expected: Message) -> None:
    """Field by field, within one LSB of the field's signal."""
    layout = codec.LAYOUT_OF[type(expected)]
    scales = {s.name: s.scale for s in layout.signals}
    assert type(decoded) is type(expected)
    for f in dataclasses.fields(expected):
        got, want = getattr(decoded, f.name), getattr(expected, f.name)
        assert abs(got - want) <= scales[f.name] * (1 + 1e-9), (f.name, got, want)


def test_golden_covers_every_message() -> None:
    assert {type(m) for m, _, _ in GOLDEN} == set(MESSAGE_CLASSES)


@pytest.mark.parametrize(("message", "frame_id", "hex_data"), GOLDEN, ids=lambda x: "")
def test_golden_bytes(message: Message, frame_id: int, hex_data: str) -> None:
    data = bytes.fromhex(hex_data)
    assert codec.encode(message, counter=5) == (frame_id, data)
    result = codec.decode(frame_id, data)
    assert isinstance(result, codec.Decoded)
    assert result.node == 1
    assert result.counter == (codec.NO_COUNTER if isinstance(message, LoadCommand) else 5)
    assert_close(result.message, message)
    if codec.LAYOUT_OF[type(message)].e2e:
        assert data[0] == e2e.e2e_crc(frame_id, data)


def test_decoded_enum_fields_are_enums() -> None:
    fid, data = codec.encode(Status(State.FAULT, Fault.WATCHDOG, 0.0, 0))
    result = codec.decode(fid, data)
    assert isinstance(result, codec.Decoded)
    assert result.message == Status(State.FAULT, Fault.WATCHDOG, 0.0, 0)
    assert isinstance(result.message, Status) and type(result.message.state) is State


# ---- equivalence with cantools on the same DBC -------------------------------------------


def _field_strategy(cls: type, name: str) -> st.SearchStrategy[Any]:
    layout = codec.LAYOUT_OF[cls]
    sig = next(s for s in layout.signals if s.name == name)
    if sig.kind == "enum":
        hints = {f.name: f.type for f in dataclasses.fields(cls)}
        enums = (
            State,
            Fault,
            Request,
            HostState,
            ConfigOp,
            ConfigStatus,
            IdentifyOp,
            IdentifyStatus,
        )
        enum_cls = {e.__name__: e for e in enums}[str(hints[name])]
        return st.sampled_from(list(enum_cls))
    if sig.kind == "int":
        return st.integers(int(sig.minimum), int(sig.maximum))
    return st.floats(sig.minimum, sig.maximum, allow_nan=False)


def message_strategy(cls: type) -> st.SearchStrategy[Any]:
    return st.builds(cls, **{f.name: _field_strategy(cls, f.name) for f in dataclasses.fields(cls)})


any_message = st.one_of(*(message_strategy(c) for c in MESSAGE_CLASSES))
DATABASES = {n: dbc.dbc_for_node(n) for n in (1, 2, 15)}


def cantools_encode(message: Message, counter: int, node: int) -> tuple[int, bytes]:
    """Reference: cantools on the DBC for ``node``, CRC computed bit by bit."""
    dbc_message = DATABASES[node].get_message_by_name(type(message).__name__)
    values: dict[str, Any] = {f.name: getattr(message, f.name) for f in dataclasses.fields(message)}
    protected = codec.LAYOUT_OF[type(message)].e2e
    if protected:
        values.update(crc=0, counter=counter)
    if codec.LAYOUT_OF[type(message)].secoc:
        values.update(dict.fromkeys(codec.SECOC_SIGNALS, 0))
    data = bytearray(dbc_message.encode(values))
    if protected:
        c = 0xFF
        for byte in bytes((dbc_message.frame_id & 0xFF, dbc_message.frame_id >> 8)) + data[1:]:
            c ^= byte
            for _ in range(8):
                c = ((c << 1) ^ 0x2F) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        data[0] = c ^ 0xFF
    return dbc_message.frame_id, bytes(data)


@settings(max_examples=200, deadline=None)
@given(any_message, st.integers(0, 15), st.sampled_from([1, 2, 15]))
def test_encode_byte_identical_to_cantools(message: Message, counter: int, node: int) -> None:
    assert codec.encode(message, counter, node) == cantools_encode(message, counter, node)


@settings(max_examples=200, deadline=None)
@given(any_message, st.integers(0, 15), st.sampled_from([1, 2, 15]))
def test_round_trip(message: Message, counter: int, node: int) -> None:
    fid, data = codec.encode(message, counter, node)
    result = codec.decode(fid, data)
    assert isinstance(result, codec.Decoded)
    assert result.node == node
    assert_close(result.message, message)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(MESSAGE_CLASSES), st.binary(min_size=8, max_size=8), st.integers(1, 15))
def test_decode_equals_cantools_on_random_payloads(cls: type, raw: bytes, node: int) -> None:
    layout = codec.LAYOUT_OF[cls]
    fid = layout.frame_id(node)
    data = raw[: layout.dlc]
    if layout.e2e:
        data = e2e.protect(fid, data, raw[1] & 0x0F)
    db_message = dbc.dbc_for_node(node).get_message_by_name(layout.name)
    reference: dict[str, Any] = dict(
        db_message.decode(data, decode_choices=False, scaling=True)  # type: ignore[arg-type]
    )
    result = codec.decode(fid, data)
    enums_ok = all(
        reference[s.name] in {int(v) for v in (db_message.get_signal_by_name(s.name).choices or {})}
        for s in layout.signals
        if s.kind == "enum"
    )
    if not enums_ok:
        assert result is codec.Rejection.VALUE
        return
    assert isinstance(result, codec.Decoded)
    for s in layout.signals:
        if s.name == "counter":
            assert result.counter == reference["counter"]
        elif s.name != "crc" and s.kind != "secoc":  # secoc.py reads those
            got = getattr(result.message, s.name)
            assert got == pytest.approx(reference[s.name], abs=s.scale * 1e-6), s.name


# ---- saturation and bad values ------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e12, 1e12, allow_nan=False), st.floats(allow_nan=False))
def test_out_of_range_values_saturate(u_alpha: float, u_beta: float) -> None:
    sig = {s.name: s for s in codec.LAYOUTS["VoltageCommand"].signals}["u_alpha"]
    clamp = min(max(u_alpha, sig.minimum), sig.maximum), min(max(u_beta, sig.minimum), sig.maximum)
    assert codec.encode(VoltageCommand(0, u_alpha, u_beta)) == cantools_encode(
        VoltageCommand(0, *clamp), 0, 1
    )


def test_saturation_extremes() -> None:
    _, data = codec.encode(Feedback(1e9, -1e9, 1 << 21))
    assert data[1] >> 4 == 15
    assert data[2:] == bytes.fromhex("ff ff ff 7f 00 80")
    _, data = codec.encode(Status(State.FAULT, Fault.NONE, -3.0, 10**6))
    assert data[4:] == bytes.fromhex("00 00 ff ff")
    _, data = codec.encode(VoltageCommand(99, 0.0, 0.0))
    assert data[1] >> 4 == 15


def test_encode_refuses_nan_bad_node_and_foreign_objects() -> None:
    with pytest.raises(ValueError):
        codec.encode(Feedback(math.nan, 0.0, 0))
    for node in (0, 16, -1):
        with pytest.raises(ValueError):
            codec.encode(Feedback(0.0, 0.0, 0), node=node)
    with pytest.raises(TypeError):
        codec.encode(object())  # type: ignore[arg-type]


def test_counter_is_taken_modulo_16() -> None:
    assert codec.encode(Control(Request.SHUTDOWN), 17) == codec.encode(Control(Request.SHUTDOWN), 1)


# ---- robustness --------------------------------------------------------------------------


@settings(max_examples=500, deadline=None)
@given(st.integers(-(2**40), 2**40), st.binary(max_size=64), st.booleans())
def test_decode_never_raises(arbitration_id: int, data: bytes, extended: bool) -> None:
    result = codec.decode(arbitration_id, data, extended)
    assert isinstance(result, codec.Decoded | codec.Rejection)
    receiver = codec.Receiver(node=None)
    assert receiver.receive(arbitration_id, data, extended) is None or not extended


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(MESSAGE_CLASSES), st.integers(1, 15), st.binary(max_size=16))
def test_decode_random_payload_on_known_ids(cls: type, node: int, data: bytes) -> None:
    layout = codec.LAYOUT_OF[cls]
    result = codec.decode(layout.frame_id(node), data)
    if len(data) != layout.dlc:
        assert result is codec.Rejection.LENGTH
    elif layout.e2e and e2e.e2e_crc(layout.frame_id(node), data) != data[0]:
        assert result is codec.Rejection.CRC
    else:
        assert isinstance(result, codec.Decoded) or result is codec.Rejection.VALUE


def test_decode_rejections() -> None:
    fid, data = codec.encode(Feedback(1.0, 2.0, 3))
    assert codec.decode(fid, data[:7]) is codec.Rejection.LENGTH
    assert codec.decode(fid, data + b"\x00") is codec.Rejection.LENGTH
    assert codec.decode(fid, bytes([data[0] ^ 0x80]) + data[1:]) is codec.Rejection.CRC
    assert codec.decode(fid + 1, data) is codec.Rejection.CRC  # other node: other data ID
    assert codec.decode(0x010, data) is codec.Rejection.UNKNOWN_ID  # node 0 is reserved
    assert codec.decode(0x7F1, data) is codec.Rejection.UNKNOWN_ID  # undefined type
    assert codec.decode(0x800, data) is codec.Rejection.UNKNOWN_ID
    assert codec.decode(fid, data, is_extended_id=True) is codec.Rejection.UNKNOWN_ID
    assert isinstance(codec.decode(fid, bytearray(data)), codec.Decoded)
    assert isinstance(codec.decode(fid, memoryview(data)), codec.Decoded)
    bad_state = e2e.protect(0x041, bytes.fromhex("00 00 09 00 00 00 00 00"), 0)
    assert codec.decode(0x041, bad_state) is codec.Rejection.VALUE


# ---- transmitter and receiver ------------------------------------------------------------


def test_transmitter_counts_per_message() -> None:
    tx = codec.Transmitter(node=2)
    counters = []
    for _ in range(17):
        fid, data = tx.encode(Feedback(0.0, 0.0, 0))
        counters.append(data[1] & 0x0F)
        assert fid == 0x012
    assert counters == [*range(16), 0]
    assert tx.next_counter(Status) == 0
    with pytest.raises(ValueError):
        codec.Transmitter(node=0)


@given(st.lists(any_message, max_size=40), st.sampled_from([1, 2, 15]))
def test_sender_sends_what_encode_sends(messages: list[Message], node: int) -> None:
    """The same frames, and the same alive counters, from the field values as from messages."""
    encoding, sending = codec.Transmitter(node), codec.Transmitter(node)
    senders = {cls: sending.sender(cls) for cls in MESSAGE_CLASSES}
    for message in messages:
        values = [getattr(message, f.name) for f in dataclasses.fields(message)]
        assert senders[type(message)](*values) == encoding.encode(message)
    for cls in MESSAGE_CLASSES:
        assert sending.next_counter(cls) == encoding.next_counter(cls)


def test_sender_refuses_nan_and_foreign_classes() -> None:
    send = codec.Transmitter(1).sender(VoltageCommand)
    with pytest.raises(ValueError):
        send(0, math.nan, 0.0)
    with pytest.raises(TypeError):
        codec.Transmitter(1).sender(int)  # type: ignore[arg-type]


def test_receiver_counts_rejections_by_reason() -> None:
    tx = codec.Transmitter(node=1)
    rx = codec.Receiver(node=1, accept=[Feedback, Status])
    assert set(rx.rejected) >= {"crc", "counter", "length", "unknown_id"}
    frames = [tx.encode(Feedback(float(k), 0.0, k)) for k in range(6)]
    assert rx.receive(*frames[0]) is not None  # INITIAL
    assert rx.receive(*frames[1]) is not None
    assert rx.receive(*frames[1]) is None  # repeated
    assert rx.receive(*frames[3]) is not None  # one lost: tolerated (max_delta 2)
    assert rx.lost == 1
    fid, data = frames[4]
    assert rx.receive(fid, bytes([data[0] ^ 1]) + data[1:]) is None  # bad CRC
    assert rx.receive(fid, data[:5]) is None  # wrong length
    assert rx.receive(*frames[4]) is not None
    assert rx.rejected == {
        "crc": 1,
        "counter": 1,
        "length": 1,
        "unknown_id": 0,
        "value": 0,
        "auth": 0,
    }
    assert rx.accepted == 4 and rx.rejections == 3
    # Other devices' frames, other nodes' frames and message types not accepted are foreign:
    # counted, never rejected, never decoded.
    assert rx.receive(0x7F1, data) is None  # an id outside the DBC
    assert rx.receive(0x0F1, data) is None  # undefined type, node nibble 1
    assert rx.receive(fid, data, is_extended_id=True) is None  # extended, low bits = ours
    assert rx.receive(fid | EXTENDED_FLAG, data) is None  # the same, flagged as runners do
    assert rx.receive(*codec.Transmitter(node=2).encode(Feedback(0.0, 0.0, 0))) is None
    assert rx.receive(*tx.encode(Control(Request.SHUTDOWN))) is None
    assert rx.foreign == {"extended_id": 2, "unknown_id": 2, "not_addressed": 2}
    assert rx.ignored == 2
    assert rx.rejections == 3 and sum(rx.rejected.values()) == 3


def test_receiver_control_rejects_any_gap() -> None:
    tx = codec.Transmitter()
    rx = codec.Receiver()
    frames = [tx.encode(Control(Request.SWITCH_ON)) for _ in range(4)]
    assert rx.receive(*frames[0]) is not None
    assert rx.receive(*frames[2]) is None  # a lost command: the sequence is not acted on
    assert rx.rejected["counter"] == 1
    assert rx.receive(*frames[3]) is not None  # resynchronised


def test_receiver_checks_counters_per_node() -> None:
    rx = codec.Receiver(node=None)
    tx1, tx2 = codec.Transmitter(1), codec.Transmitter(2)
    for _ in range(3):
        assert rx.receive(*tx1.encode(Feedback(0.0, 0.0, 0))) is not None
        assert rx.receive(*tx2.encode(Feedback(0.0, 0.0, 0))) is not None
    assert rx.rejected["counter"] == 0
    assert rx.receive(*codec.encode(LoadCommand(1.0))) is not None  # no E2E


def test_generated_source_is_readable() -> None:
    source = codec.generated_source("Feedback")
    assert "def _encode_Feedback" in source and "def _decode_Feedback" in source


def receiver_state(rx: codec.Receiver) -> tuple[Any, ...]:
    return (rx.accepted, rx.lost, rx.rejections, rx.last, dict(rx.rejected), dict(rx.foreign))


# A frame: a message of the protocol (its counter, its node), then how to spoil it.
frame_plans = st.tuples(
    any_message,
    st.integers(0, 15),
    st.sampled_from([1, 2]),
    st.sampled_from(["none", "crc", "length", "extended", "random"]),
    st.binary(min_size=8, max_size=8),
)


@settings(max_examples=100, deadline=None)
@given(st.lists(frame_plans, max_size=30), st.sampled_from([None, (Feedback, Status)]))
def test_verify_and_unpack_take_every_frame_as_receive_does(
    plans: list[tuple[Message, int, int, str, bytes]], accept: tuple[type, ...] | None
) -> None:
    """The same verdicts, counts and ``last``, frame by frame, as decoding would give; and
    unpacking gives the decoded message's field values, then its alive counter."""
    decoding, checking = codec.Receiver(1, accept), codec.Receiver(1, accept)
    unpacking = codec.Receiver(1, accept)
    for message, counter, node, spoil, raw in plans:
        fid, data = codec.encode(message, counter, node)
        if spoil == "crc":
            data = bytes([data[0] ^ 0x10]) + data[1:]
        elif spoil == "length":
            data = data[:-1]
        elif spoil == "extended":
            fid |= EXTENDED_FLAG
        elif spoil == "random":
            data = raw[: len(data)]
        decoded = decoding.receive(fid, data)
        assert checking.verify(fid, data) is (decoded is not None)
        assert receiver_state(checking) == receiver_state(decoding)
        unpacked = unpacking.unpack(fid, data)
        assert receiver_state(unpacking) == receiver_state(decoding)
        if decoded is None:
            assert unpacked is None
        else:
            m = decoded.message
            values = tuple(getattr(m, f.name) for f in dataclasses.fields(m))
            assert unpacked == (*values, decoded.counter)


@pytest.mark.parametrize("cls", MESSAGE_CLASSES)
def test_messages_are_built_as_their_dataclass_declares(cls: type) -> None:
    """The messages' direct ``__init__``: the fields' parameters, in order, with defaults."""
    fields = dataclasses.fields(cls)
    params = inspect.signature(cls).parameters
    assert list(params) == [f.name for f in fields]
    for f in fields:
        assert params[f.name].default is f.default or (
            f.default is dataclasses.MISSING and params[f.name].default is inspect.Parameter.empty
        )
    values = list(range(1, len(fields) + 1))
    by_position, by_name = (
        cls(*values),
        cls(**{f.name: v for f, v in zip(fields, values, strict=True)}),
    )
    assert by_position == by_name
    assert [getattr(by_position, f.name) for f in fields] == values
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(by_position, fields[0].name, 0)
    with pytest.raises(TypeError):
        cls(*values, 0)


def test_receiver_reset_resynchronises_every_counter_and_keeps_its_filters() -> None:
    tx = codec.Transmitter(node=1)
    rx = codec.Receiver(node=1, accept=[Feedback])
    frames = [tx.encode(Feedback(0.0, 0.0, k)) for k in range(8)]
    assert rx.receive(*frames[0]) is not None
    assert rx.receive(*frames[7]) is None  # a jump of 7: wrong sequence
    rx.reset()
    assert rx.receive(*frames[7]) is not None and rx.last is e2e.RESULT_INITIAL
    assert rx.receive(*tx.encode(Status(State.FAULT, Fault.NONE, 0.0, 0))) is None
    assert rx.foreign["not_addressed"] == 1 and rx.rejected["counter"] == 1
