"""A shared bus: other devices' frames (unknown ids, extended ids) are foreign, never acted on."""

from __future__ import annotations

import threading
from dataclasses import replace

import can
import numpy as np
import pytest
from typer.testing import CliRunner

from can_protocol import (
    EXTENDED_FLAG,
    Control,
    Fault,
    Request,
    State,
    Transmitter,
    budget,
    decode,
)
from cli.busopts import bus_kwargs_or_fail
from cli.main import app
from drive.control import PRESETS, TABLE_1
from drive.runtime import Segment, run_realtime, unique_virtual_channel
from sim_backend.background import BackgroundConfig, BackgroundNode
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode
from sim_backend.experiments import PAPER_SCENARIOS, run_lockstep

LOAD_STEP = PAPER_SCENARIOS["load_step"]
SHORT = replace(LOAD_STEP, duration=0.25)


def handshake_to_operation_enabled(ecu: EcuNode, tx: Transmitter) -> None:
    """Walk a lockstep ECU to OPERATION_ENABLED with frames from ``tx``."""
    for request in (Request.SHUTDOWN, Request.SWITCH_ON, Request.ENABLE_OPERATION):
        ecu.on_frame(*tx.encode(Control(request)), 0.0)
    assert ecu.state is State.OPERATION_ENABLED


def test_unknown_ids_with_this_nodes_low_nibble_never_trip_e2e() -> None:
    """Finding: 20 frames in a row on ids outside the DBC with node nibble 1 tripped E2E."""
    ecu = EcuNode(MotorBench(TABLE_1, seed=1), EcuConfig())
    ecu.start(0.0)
    for i in range(20):
        ecu.on_frame(0x0F1 + 0x10 * (i % 3), bytes(8), 0.0)  # types 15..17: not in the DBC
    assert ecu.fault is Fault.NONE and ecu.state is State.SWITCH_ON_DISABLED
    assert sum(ecu.rejected.values()) == 0
    assert ecu.foreign["unknown_id"] == 20


def test_an_extended_frame_aliasing_control_is_not_acted_on() -> None:
    """Finding: a Control SHUTDOWN sent with *extended* id 0x031 and a valid CRC was acted on,
    because the real-time runner dropped ``is_extended_id``."""
    ecu = EcuNode(MotorBench(TABLE_1, seed=1), EcuConfig())
    ecu.start(0.0)
    tx = Transmitter(1)
    handshake_to_operation_enabled(ecu, tx)
    fid, data = tx.encode(Control(Request.SHUTDOWN))  # the next counter: valid as a frame
    assert fid == 0x031
    channel = unique_virtual_channel("ext")
    bus = can.Bus(interface="virtual", channel=channel)
    other = can.Bus(interface="virtual", channel=channel)
    seen = threading.Event()

    def monitor(msg: can.Message) -> None:
        if msg.is_extended_id:
            seen.set()

    try:
        other.send(can.Message(arbitration_id=fid, data=data, is_extended_id=True))
        run_realtime(bus, [ecu], 1.0, seen.is_set, monitor=monitor)
    finally:
        bus.shutdown()
        other.shutdown()
    assert ecu.state is State.OPERATION_ENABLED
    assert ecu.foreign["extended_id"] == 1 and sum(ecu.rejected.values()) == 0
    # The same frame with a standard id is a valid command, which the ECU would obey.
    ecu.on_frame(fid, data, 0.0)
    assert ecu.state is State.READY_TO_SWITCH_ON


def test_runners_keep_the_extended_flag_both_ways() -> None:
    channel = unique_virtual_channel("ext")
    a = can.Bus(interface="virtual", channel=channel)
    b = can.Bus(interface="virtual", channel=channel)

    class Once:
        def __init__(self) -> None:
            self.got: list[tuple[int, bytes]] = []

        def on_frame(self, fid: int, data: bytes, now: float) -> list[tuple[int, bytes]]:
            self.got.append((fid, data))
            return [(0x18FEF100 | EXTENDED_FLAG, b"\x01")] if len(self.got) == 1 else []

        def tick(self, now: float) -> list[tuple[int, bytes]]:
            return []

    node = Once()
    try:
        a.send(can.Message(arbitration_id=0x51, data=b"x", is_extended_id=True))
        run_realtime(b, [node], 1.0, lambda: bool(node.got))
        answer = a.recv(1.0)
    finally:
        a.shutdown()
        b.shutdown()
    assert node.got == [(0x51 | EXTENDED_FLAG, b"x")]
    assert answer is not None and answer.is_extended_id and answer.arbitration_id == 0x18FEF100


def test_background_node_sends_the_load_it_is_asked_for() -> None:
    config = BackgroundConfig(30.0, bitrate=500_000, seed=5)
    node = BackgroundNode(config)
    frames = []
    for k in range(2001):
        frames += node.tick(k * 1e-4)
    # The frames' worst-case lengths fill 30 % of 0.2 s at 500 kbit/s, to within one frame.
    assert node.bits / (0.2 * 500_000) == pytest.approx(0.30, abs=170 / 1e5)
    assert node.sent == len(frames)
    extended = [f for f, _ in frames if f & EXTENDED_FLAG]
    standard = [f for f, _ in frames if not f & EXTENDED_FLAG]
    assert 0.4 < len(extended) / len(frames) < 0.6
    # Every standard id is outside the protocol, some with the drive's node nibble; some
    # extended ids carry a drive id in their low 11 bits.
    assert all(isinstance(decode(f, b""), type(decode(0x7F1, b""))) for f in standard)
    assert any(f & 0xF == 1 for f in standard)
    assert any(f & 0x7FF in (0x021, 0x031, 0x051) for f in extended)
    again = BackgroundNode(config)
    assert [f for k in range(2001) for f in again.tick(k * 1e-4)] == frames
    with pytest.raises(ValueError):
        BackgroundConfig(31.0)


def test_budget_counts_the_background_load() -> None:
    plain = budget.BusTraffic(1000.0, 1_000_000)
    busy = budget.BusTraffic(1000.0, 1_000_000, other_load_percent=30.0)
    assert budget.bus_load_percent(busy) == pytest.approx(budget.bus_load_percent(plain) + 30.0)
    assert budget.max_control_rate_hz(busy) < budget.max_control_rate_hz(plain)
    with pytest.raises(budget.BusBudgetError, match="30 % other traffic"):
        budget.check_bus_budget(budget.BusTraffic(2500.0, 1_000_000, other_load_percent=30.0))
    assert budget.classic_frame_bits(8, extended=True) == 160
    assert budget.classic_frame_bits(8, worst_case_stuffing=False, extended=True) == 131


@pytest.mark.parametrize("filtered", [False, True])
def test_load_step_with_30pct_background_traffic_equals_the_clean_run(filtered: bool) -> None:
    cfg = PRESETS["improved"]
    clean = run_lockstep(SHORT, cfg, TABLE_1)
    background = BackgroundNode(BackgroundConfig(30.0, seed=2))
    busy = run_lockstep(SHORT, cfg, TABLE_1, others=[background], filtered=filtered)
    assert busy.host.faults == [] and busy.ecu_fault == "NONE"
    assert busy.ecu_state == "SWITCH_ON_DISABLED"
    assert background.sent > 500
    # Nothing of it is an error; without filters both ends counted all of it as foreign,
    # with them none of it reached either (docs/protocol.md, "Bus and identifiers").
    assert sum(busy.frames.rejected.values()) == 0 and sum(busy.ecu_rejected.values()) == 0
    # Both ends heard the same foreign frames: without filters all the background sent but a
    # frame of the last round, still on the bus when the run stopped (at 30 % of 1 Mbit/s, 0.2
    # frames a round); with them none.
    heard = [c["extended_id"] + c["unknown_id"] for c in (busy.frames.foreign, busy.ecu_foreign)]
    assert heard[0] == heard[1]
    assert heard[0] == 0 if filtered else background.sent - heard[0] in (0, 1)
    # Not merely within the codec's quantisation: the very same periods.
    assert np.array_equal(busy.trace.t, clean.trace.t)
    for name in ("speed_rpm", "i_d", "i_q", "u_d", "u_q"):
        assert np.array_equal(busy.trace[name], clean.trace[name])
    assert SHORT.evaluate(busy.trace) == SHORT.evaluate(clean.trace)


def test_a_segment_lets_its_nodes_hear_each_other() -> None:
    ecu = EcuNode(MotorBench(TABLE_1, seed=1), EcuConfig())
    background = BackgroundNode(BackgroundConfig(30.0, seed=1))
    segment = Segment([ecu, background])
    ecu.start(0.0)
    out = segment.tick(0.0) + segment.tick(1e-3)
    assert len(out) == background.sent > 0  # the lockstep ECU waits; the others talk
    assert ecu.foreign["extended_id"] + ecu.foreign["unknown_id"] == background.sent


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "--background", "31"], "--background: background load must lie in (0, 30] %"),
        (["sim", "--background", "0"], "--background: background load must lie in (0, 30] %"),
        (["run", "-i", "virtual", "-c", "x", "--background", "5"], "give it to `drive sim`"),
        (["dump", "--bus-kwargs", "port"], "--bus-kwargs 'port': expected KEY=VALUE"),
        (["sim", "--bus-kwargs", "channel=vcan0"], "give channel with its own option"),
    ],
)
def test_bad_background_and_bus_kwargs_are_refused_in_one_line(
    args: list[str], message: str
) -> None:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert message in result.output and len(result.output.strip().splitlines()) == 1


def test_bus_kwargs_are_converted_as_python_can_does() -> None:
    assert bus_kwargs_or_fail(["port=43113", "hop_limit=1.5", "loopback=false", "name=x"]) == {
        "port": 43113,
        "hop_limit": 1.5,
        "loopback": False,
        "name": "x",
    }
