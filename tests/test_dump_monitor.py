"""The sans-I/O bus monitor behind `drive dump`, fed golden bytes."""

from __future__ import annotations

import random

import pytest

from can_protocol import (
    Diagnostics,
    Fault,
    Receiver,
    Rejection,
    State,
    Status,
    Transmitter,
    VoltageCommand,
    e2e,
    encode,
)
from can_protocol.monitor import (
    FIXED_COLUMNS,
    MESSAGE_NAMES,
    BusMonitor,
    CsvLayout,
    Record,
    format_value,
)

FEEDBACK_ID = 0x011  # Feedback, node 1
STATUS_ID = 0x041  # Status, node 1
# Feedback(i_a=1.0 A, i_b=-0.5 A, encoder_count=1234) with counter 0, written out by hand:
# CRC, counter, i_a raw 200, i_b raw -100, encoder 1234, little-endian.
# byte 1: counter | the count's low nibble (1234 = 0x4d2: 2) << 4; bytes 2-3: 0x4d; then i_a, i_b.
GOLDEN_FEEDBACK = b"\x48\x20\x4d\x00\xc8\x00\x9c\xff"
FEEDBACK_BODY = b"\x20\x4d\x00\xc8\x00\x9c\xff"


def feedback(counter: int, node: int = 1) -> tuple[int, bytes]:
    """A valid Feedback frame with the given alive counter (reference E2E, not the codec)."""
    fid = 0x010 | node
    return fid, e2e.protect(fid, b"\x00" + FEEDBACK_BODY, counter)


def test_golden_frame_decodes_to_record() -> None:
    assert feedback(0) == (FEEDBACK_ID, GOLDEN_FEEDBACK)
    mon = BusMonitor()
    rec = mon.feed(12.5, FEEDBACK_ID, GOLDEN_FEEDBACK)
    assert isinstance(rec, Record)
    assert (rec.timestamp, rec.message, rec.node, rec.counter, rec.crc) == (
        12.5,
        "Feedback",
        1,
        0,
        0x48,
    )
    assert rec.values == {"i_a": 1.0, "i_b": -0.5, "encoder_count": 1234}
    stats = mon.stats[("Feedback", 1)]
    assert stats.frames == 1
    assert stats.latest == {"counter": 0, "i_a": 1.0, "i_b": -0.5, "encoder_count": 1234}


def test_counter_gaps_are_counted_and_jumps_rejected() -> None:
    mon = BusMonitor()
    verdicts = [mon.feed(0.001 * k, *feedback(c)) for k, c in enumerate([0, 1, 3, 3, 8, 9])]
    # 0, 1 ok; 3: one lost (max_delta 2 tolerates it); 3 again: repeated; 8: jump of 5,
    # beyond max_delta: rejected, a gap of 4 frames; 9: in sequence again.
    assert [type(v) for v in verdicts] == [Record, Record, Record, Rejection, Rejection, Record]
    assert verdicts[3] is Rejection.COUNTER and verdicts[4] is Rejection.COUNTER
    assert isinstance(verdicts[2], Record) and verdicts[2].lost == 1
    s = mon.stats[("Feedback", 1)]
    assert (s.frames, s.gaps, s.lost, s.rejected["counter"]) == (4, 2, 1 + 4, 2)
    assert (mon.gaps, mon.lost, mon.accepted, mon.rejected["counter"]) == (2, 5, 4, 2)


def test_counter_wraps_without_gap() -> None:
    mon = BusMonitor()
    for k in range(40):
        assert isinstance(mon.feed(1e-4 * k, *feedback(k % 16)), Record)
    s = mon.stats[("Feedback", 1)]
    assert (s.frames, s.gaps, s.lost) == (40, 0, 0)


def test_rates_of_one_capture_are_over_one_span() -> None:
    """A message sent for half the capture shows half its rate, beside one sent throughout."""
    mon = BusMonitor()
    for k in range(1000):
        mon.feed(1e-3 * k, *feedback(k % 16))
    tx = Transmitter(node=1)
    for k in range(500, 1000):
        mon.feed(1e-3 * k + 5e-4, *tx.encode(VoltageCommand(k % 16, 0.0, 0.0)))
    rates = {k: m.rate_hz for k, m in mon.summary().messages.items()}
    assert rates["VoltageCommand"] == pytest.approx(rates["Feedback"] / 2)


def test_counters_are_kept_per_node() -> None:
    mon = BusMonitor()
    for c in range(5):
        assert isinstance(mon.feed(0.0, *feedback(c, node=1)), Record)
        assert isinstance(mon.feed(0.0, *feedback(c, node=2)), Record)
    assert mon.gaps == 0
    assert set(mon.stats) == {("Feedback", 1), ("Feedback", 2)}
    assert mon.summary().messages["Feedback"].nodes == (1, 2)


def test_rejections_by_reason() -> None:
    mon = BusMonitor()
    bad_crc = bytes([GOLDEN_FEEDBACK[0] ^ 0x01]) + GOLDEN_FEEDBACK[1:]
    status_bad_state = e2e.protect(STATUS_ID, b"\x00\x00\x63\x00\xe0\x01\x00\x00", 0)
    frames = [
        (FEEDBACK_ID, bad_crc, False),  # crc
        (FEEDBACK_ID, GOLDEN_FEEDBACK[:7], False),  # length
        (0x7F1, bytes(8), False),  # no such message type: foreign, unknown_id
        (0x010, GOLDEN_FEEDBACK, False),  # node 0: foreign, unknown_id
        (0x011, GOLDEN_FEEDBACK, True),  # extended id, low bits ours: foreign, extended_id
        (STATUS_ID, status_bad_state, False),  # state 99 not in the VAL_ table: value
    ]
    results = [mon.feed(0.0, fid, data, ext) for fid, data, ext in frames]
    assert results == [
        Rejection.CRC,
        Rejection.LENGTH,
        Rejection.UNKNOWN_ID,
        Rejection.UNKNOWN_ID,
        Rejection.UNKNOWN_ID,
        Rejection.VALUE,
    ]
    assert mon.rejected == {
        "unknown_id": 0,
        "length": 1,
        "crc": 1,
        "counter": 0,
        "value": 1,
        "auth": 0,
    }
    assert mon.foreign == {"extended_id": 1, "unknown_id": 2}
    assert mon.unknown_ids == {0x7F1: 1, 0x010: 1, -1: 1}
    assert mon.stats[("Feedback", 1)].rejected["crc"] == 1
    assert mon.stats[("Status", 1)].rejected["value"] == 1
    assert mon.accepted == 0 and mon.received == 6
    # A bad frame never moved the counter check: the next good one is the first.
    rec = mon.feed(0.0, *feedback(7))
    assert isinstance(rec, Record) and rec.lost == 0


def test_filters_ignore_other_messages_and_nodes() -> None:
    status = encode(Status(State.OPERATION_ENABLED, Fault.NONE, 48.0, 3), counter=0)
    only_status = BusMonitor(messages=["Status"])
    assert only_status.feed(0.0, FEEDBACK_ID, GOLDEN_FEEDBACK) is None
    assert isinstance(only_status.feed(0.0, *status), Record)
    assert only_status.feed(0.0, 0x7F1, b"") is Rejection.UNKNOWN_ID  # filters never hide these
    assert (only_status.ignored, only_status.accepted) == (1, 1)

    node2 = BusMonitor(node=2)
    assert node2.feed(0.0, FEEDBACK_ID, GOLDEN_FEEDBACK) is None
    assert isinstance(node2.feed(0.0, *feedback(0, node=2)), Record)
    assert node2.ignored == 1


def test_bad_filters_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown message 'Nope'"):
        BusMonitor(messages=["Nope"])
    with pytest.raises(ValueError, match="node id"):
        BusMonitor(node=16)


def test_agrees_with_receiver_on_a_noisy_stream() -> None:
    """The monitor applies the protocol's rules: same verdicts as ``Receiver``."""
    rng = random.Random(7)
    mon, rx = BusMonitor(), Receiver(node=None)
    counters = {1: 0, 2: 0}
    for k in range(3000):
        node = rng.choice((1, 2))
        counters[node] = (counters[node] + rng.choice((1, 1, 1, 1, 2, 3, 6, 0))) % 16
        fid, data = feedback(counters[node], node)
        raw = bytearray(data)
        r = rng.random()
        if r < 0.05:
            raw[rng.randrange(8)] ^= 1 << rng.randrange(8)
        elif r < 0.07:
            raw = raw[: rng.randrange(8)]
        elif r < 0.09:
            fid = rng.randrange(0x800)
        got = mon.feed(1e-4 * k, fid, bytes(raw))
        want = rx.receive(fid, bytes(raw))
        assert isinstance(got, Record) == (want is not None)
    assert mon.rejected == rx.rejected
    assert mon.foreign == {k: rx.foreign[k] for k in mon.foreign}
    assert mon.accepted == rx.accepted
    assert mon.lost >= rx.lost > 0


def test_csv_layout_columns_are_the_dbc_union() -> None:
    layout = CsvLayout()
    assert layout.columns[:3] == FIXED_COLUMNS == ("timestamp", "message", "node")
    assert layout.columns[3:8] == ("crc", "counter", "encoder_count", "i_a", "i_b")
    assert layout.columns.count("state") == 1  # Status and HostHeartbeat share it
    assert layout.columns[-1] == "torque_load"
    assert CsvLayout(["Feedback"]).columns == (
        "timestamp",
        "message",
        "node",
        "crc",
        "counter",
        "encoder_count",
        "i_a",
        "i_b",
    )
    assert set(MESSAGE_NAMES) >= {"Feedback", "Status", "LoadCommand"}


def test_csv_cells_exact_values_and_enum_names() -> None:
    layout = CsvLayout()
    mon = BusMonitor()
    fb = mon.feed(1.25, FEEDBACK_ID, GOLDEN_FEEDBACK)
    st = mon.feed(1.5, *encode(Status(State.OPERATION_ENABLED, Fault.NONE, 48.3, 3), counter=0))
    assert isinstance(fb, Record) and isinstance(st, Record)
    row = dict(zip(layout.columns, layout.cells(fb), strict=True))
    assert row["timestamp"] == "1.250000"
    assert (row["message"], row["node"], row["crc"], row["counter"]) == ("Feedback", "1", "72", "0")
    assert (row["i_a"], row["i_b"], row["encoder_count"]) == ("1.000", "-0.500", "1234")
    assert row["state"] == "" and row["u_dc"] == ""
    row = dict(zip(layout.columns, layout.cells(st), strict=True))
    assert (row["state"], row["fault"], row["u_dc"]) == ("OPERATION_ENABLED", "NONE", "48.3")
    assert row["i_a"] == ""
    assert format_value("Feedback", "i_a", -163.84) == "-163.840"
    with pytest.raises(KeyError):
        CsvLayout(["Status"]).cells(fb)


def test_summary_keys() -> None:
    mon = BusMonitor(messages=["Feedback", "Status"])
    for c in (0, 1, 3):
        mon.feed(0.1 * c, *feedback(c))
    mon.feed(0.5, 0x7F1, b"")
    d = mon.summary().to_dict()
    frames = d["frames"]
    assert (frames["received"], frames["accepted"], frames["ignored"]) == (4, 3, 0)
    assert frames["rejected"]["unknown_id"] == 0 and sum(frames["rejected"].values()) == 0
    assert frames["foreign"] == {"extended_id": 0, "unknown_id": 1}
    assert d["frames_per_message"] == {"Feedback": 3, "Status": 0}
    assert d["counter_gaps"] == {"gaps": 1, "lost": 1}
    assert list(d["messages"]) == ["Feedback"]
    # Over the capture's span (0 to 0.5 s, the unknown frame's included), not Feedback's own.
    assert d["messages"]["Feedback"]["rate_hz"] == pytest.approx(3 / 0.5)
    assert d["unknown_ids"] == {"0x7F1": 1}
    assert (d["first_timestamp"], d["last_timestamp"]) == (0.0, 0.5)


def test_ecu_receiver_counters_are_tallied_across_the_modulo_256_wrap() -> None:
    mon = BusMonitor()
    frames = [
        Diagnostics(15, 250, 0, 0, 0, 7, 1),  # counts since the ECU started: the baseline
        Diagnostics(2, 4, 3, 1, 2, 7, 1),  # +3 value (wraps at 16), +10 crc (wraps at 256)
        Diagnostics(2, 5, 3, 1, 2, 9, 4),
    ]
    for counter, diag in enumerate(frames):
        assert isinstance(mon.feed(0.1 * counter, *encode(diag, counter, node=3)), Record)
    expected = {
        "rejected_value": 3,
        "rejected_crc": 11,
        "rejected_counter": 3,
        "rejected_length": 1,
        "foreign": 2,
        "lost_frames": 2,
        "late_commands": 3,
    }
    assert mon.ecu[3].counts == expected
    assert mon.summary().to_dict()["ecu_counters"] == {"3": expected}
