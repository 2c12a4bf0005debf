"""Acceptance filters: each node's bus passes exactly the identifiers it receives, a run with
them is the run without, and what a filtering node still counts as foreign."""

from __future__ import annotations

from dataclasses import replace

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from can_protocol import Decoded, Diagnostics, decode
from can_protocol.dbc import EXTENDED_FLAG, MAX_NODE, MIN_NODE
from can_protocol.filters import can_filters, ecu_ids, host_ids
from cli.busopts import BusOptions
from cli.main import app
from drive.control import PRESETS, MotorParams
from drive.host import HostConfig
from drive.runtime import (
    BusConfig,
    bus_reader,
    frame_id_of,
    open_bus,
    to_message,
    unique_virtual_channel,
)
from drive.runtime.bus import acceptance
from sim_backend.background import BackgroundConfig, BackgroundNode
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, make_nodes, run_axes, run_lockstep
from sim_backend.inject import parse_injection

# docs/protocol.md, "Bus and identifiers": the message types each end receives.
HOST_TYPES = {
    *(0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x0D),
    *(0x60, 0x61, 0x62, 0x63, 0x64, 0x65, 0x66, 0x67),
}
ECU_TYPES = {0x02, 0x03, 0x05, 0x07, 0x0C, 0x0D, 0x64, 0x66, 0x70}

nodes = st.sets(st.integers(MIN_NODE, MAX_NODE), min_size=1, max_size=4)
standard = st.integers(0, 0x7FF)
extended = st.integers(0, 0x1FFFFFFF)


def expected(types: set[int], of: set[int]) -> set[int]:
    """The identifiers of ``types`` for the nodes ``of``: GroupSetpoint's (type 12) for their
    groups, (n - 1) // 4 + 1."""
    return {(t << 4) | (((n - 1) // 4 + 1) if t == 0x0C else n) for t in types for n in of}


def passes_on_a_bus(ids: frozenset[int], fid: int, is_extended: bool) -> tuple[bool, bool]:
    """Whether python-can's own filter test, and ours for the lockstep, pass the frame."""
    bus = can.Bus(
        interface="virtual", channel=unique_virtual_channel("f"), can_filters=can_filters(ids)
    )
    try:
        msg = can.Message(arbitration_id=fid, is_extended_id=is_extended, data=b"\x00")
        passes = acceptance(bus)
        assert passes is not None
        return bus._matches_filters(msg), passes(msg)
    finally:
        bus.shutdown()


@given(nodes, standard)
def test_a_hosts_filters_pass_exactly_its_nodes_ecu_frames_and_host_commands(
    of: set[int], fid: int
) -> None:
    ids = host_ids(of)
    assert ids == expected(HOST_TYPES, of)
    want = fid in ids
    assert passes_on_a_bus(ids, fid, False) == (want, want)


@given(nodes, standard)
def test_an_ecus_filters_pass_exactly_the_host_commands_and_load_of_its_nodes(
    of: set[int], fid: int
) -> None:
    ids = ecu_ids(of)
    assert ids == expected(ECU_TYPES, of)
    want = fid in ids
    assert passes_on_a_bus(ids, fid, False) == (want, want)


@given(nodes, extended, st.booleans())
def test_an_extended_frame_never_passes_even_with_the_low_bits_of_our_id(
    of: set[int], fid: int, ours: bool
) -> None:
    ids = host_ids(of) | ecu_ids(of)
    if ours:  # an extended identifier whose low 11 bits are one of ours
        fid = (fid & ~0x7FF) | min(ids)
    assert passes_on_a_bus(ids, fid, True) == (False, False)


def test_socketcan_gets_the_ide_bit_in_every_filters_mask() -> None:
    """The kernel matches the IDE bit only where python-can sets CAN_EFF_FLAG in the mask:
    it does for every filter with ``extended``, so no extended frame passes in the kernel."""
    utils = pytest.importorskip("can.interfaces.socketcan.utils")
    from can.interfaces.socketcan.constants import CAN_EFF_FLAG

    filters = can_filters(host_ids([3]))
    packed = utils.pack_filters(filters)
    words = [int.from_bytes(packed[i : i + 4], "little") for i in range(0, len(packed), 4)]
    assert words[0::2] == [f["can_id"] for f in filters]
    assert all(
        mask == f["can_mask"] | CAN_EFF_FLAG for mask, f in zip(words[1::2], filters, strict=True)
    )


@pytest.mark.parametrize(("ids", "most"), [(host_ids([1]), 5), (host_ids(range(1, 5)), 15)])
def test_neighbouring_ids_share_a_filter(ids: frozenset[int], most: int) -> None:
    """Fewer filters than identifiers (a board has a few filter banks), none passing more."""
    filters = can_filters(ids)
    assert len(filters) <= most
    passing = {i for i in range(0x800) for f in filters if (i ^ f["can_id"]) & f["can_mask"] == 0}
    assert passing == ids


def test_open_bus_filters_what_its_nodes_receive_unless_told_otherwise() -> None:
    channel = unique_virtual_channel("open")
    config = BusConfig("virtual", channel)
    own = can_filters(ecu_ids([1]))
    everything = [{"can_id": 0, "can_mask": 0, "extended": False}]
    buses = [
        open_bus(config, accept=ecu_ids([1])),
        open_bus(replace(config, filtered=False), accept=ecu_ids([1])),
        open_bus(config),  # a monitor
        open_bus(replace(config, options={"can_filters": everything}), accept=ecu_ids([1])),
    ]
    try:
        assert [b.filters for b in buses] == [own, None, None, everything]
    finally:
        for b in buses:
            b.shutdown()
    assert not BusOptions("virtual", no_filters=True).config_or_fail().filtered
    assert BusOptions().config_or_fail().filtered


@pytest.mark.parametrize("command", [["run", "--speed", "300"], ["sim"], ["commission"]])
def test_no_filters_without_a_bus_is_refused_with_one_line(command: list[str]) -> None:
    result = CliRunner().invoke(app, [*command, "--no-filters"])
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        "error: --no-filters opens a bus without acceptance filters: give the bus with -i/-c"
    )


def test_conformance_has_no_filters_to_leave_off() -> None:
    """It opens its bus unfiltered whatever: it watches the ECU's answers."""
    result = CliRunner().invoke(app, ["conformance", "-i", "virtual", "--no-filters"])
    assert result.exit_code == 2 and "No such option" in result.stderr


def test_the_lockstep_reads_the_frames_behind_one_its_filters_drop() -> None:
    """``recv(0)`` returns None at a frame its filters drop; the lockstep's read goes on to
    the frames queued behind it, which it was told are there."""
    channel = unique_virtual_channel("behind")
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel, can_filters=can_filters([0x021]))
    try:
        for fid in (0x081, 0x021 | EXTENDED_FLAG, 0x021):
            tx.send(to_message((fid, b"\x01"), 0.0))
        got = bus_reader(rx)(3)
    finally:
        tx.shutdown()
        rx.shutdown()
    assert [(m.arbitration_id, m.is_extended_id) for m in got] == [(0x021, False)]


SHORT = replace(PAPER_SCENARIOS["load_step"], duration=0.12)
"""Long enough for the ECUs' first Diagnostics (at 100 ms)."""


class Frames(can.Listener):
    """Every frame sent, in order: (identifier, extended, payload, time); a Diagnostics frame
    with its message decoded instead of its payload, ``foreign`` apart."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, bool, object, float]] = []
        self.foreign: list[int] = []

    def on_message_received(self, msg: can.Message) -> None:
        payload: object = bytes(msg.data)
        decoded = decode(msg.arbitration_id, bytes(msg.data))
        if isinstance(decoded, Decoded) and not msg.is_extended_id:
            message = decoded.message
            if isinstance(message, Diagnostics):
                self.foreign.append(message.foreign)
                payload = (replace(message, foreign=0), decoded.counter)
        self.sent.append((msg.arbitration_id, msg.is_extended_id, payload, msg.timestamp))


def four_axes(filtered: bool) -> tuple[Frames, list, BackgroundNode]:
    axes = [
        make_nodes(
            SHORT,
            PRESETS["improved" if node % 2 else "baseline"],
            MotorParams(),
            BenchConfig(seed=node),
            HostConfig(node_id=node, T_s=1e-4),
            parse_injection(["loss=0.02", f"seed={node}"] if node == 4 else []),
        )
        for node in (1, 2, 4, 9)
    ]
    background = BackgroundNode(BackgroundConfig(20.0, seed=7))
    log = Frames()
    results, _ = run_axes(axes, log=log, others=[background], filtered=filtered)
    return log, results, background


def test_four_axes_with_filters_run_as_they_do_without() -> None:
    """Seeded: the same frames on the bus, in the same order and at the same times, and the
    same traces; only what reached the nodes' receivers differs: the foreign counts, and so
    the ECUs' Diagnostics.foreign."""
    (log_all, every, bg_all), (log_own, own, bg_own) = four_axes(False), four_axes(True)
    assert log_own.sent == log_all.sent
    assert len(log_all.foreign) == 4 and all(n > 0 for n in log_all.foreign)
    assert log_own.foreign == [0, 0, 0, 0]
    assert bg_own.sent == bg_all.sent > 100
    for a, b in zip(every, own, strict=True):
        assert a.host.faults == b.host.faults == []
        assert a.periods == b.periods and a.trace.t.tolist() == b.trace.t.tolist()
        for name in ("speed_rpm", "i_d", "i_q", "u_d", "u_q"):
            assert a.trace[name].tolist() == b.trace[name].tolist()
        assert a.frames.sent == b.frames.sent and a.frames.rejected == b.frames.rejected
        # Unfiltered, every host and ECU heard the background; filtered, none of it.
        for unfiltered, filtered in (
            (a.frames.foreign, b.frames.foreign),
            (a.ecu_foreign, b.ecu_foreign),
        ):
            assert unfiltered["extended_id"] + unfiltered["unknown_id"] == bg_all.sent
            assert filtered["extended_id"] == filtered["unknown_id"] == 0
        # One bus for the four hosts passes the union: each host still hears the other axes'
        # ECU frames. The ECUs' bus no longer carries the hosts' telemetry.
        assert b.frames.foreign["not_addressed"] == a.frames.foreign["not_addressed"] > 0
        assert 0 < b.ecu_foreign["not_addressed"] < a.ecu_foreign["not_addressed"]
    assert own[2].injected["loss"] > 0


@pytest.mark.parametrize(
    ("filters", "hears_extended", "hears_standard"),
    [
        (None, True, True),  # --no-filters: the whole bus
        ("own", False, False),  # exact: nothing foreign reaches it
        # A wider filter (a board's few banks: every standard frame) leaks the standard ones.
        ([{"can_id": 0, "can_mask": 0, "extended": False}], False, True),
    ],
)
def test_an_ecu_counts_as_foreign_what_its_filters_let_through_that_is_not_its_own(
    filters: object, hears_extended: bool, hears_standard: bool
) -> None:
    ecu = EcuNode(MotorBench(MotorParams(), seed=1), EcuConfig())
    ecu.start(0.0)
    background = BackgroundNode(BackgroundConfig(30.0, seed=4))
    frames = [f for k in range(2000) for f in background.tick(k * 1e-4)]
    extended = sum(1 for fid, _ in frames if fid & EXTENDED_FLAG)
    standard = len(frames) - extended
    assert extended > 100 and standard > 100
    options = {} if filters in (None, "own") else {"can_filters": filters}
    channel = unique_virtual_channel("leak")
    config = BusConfig("virtual", channel, options=options, filtered=filters is not None)
    tx, rx = can.Bus(interface="virtual", channel=channel), open_bus(config, accept=ecu_ids([1]))
    try:
        for frame in frames:
            tx.send(to_message(frame, 0.0))
        for msg in bus_reader(rx)(len(frames)):
            ecu.on_frame(frame_id_of(msg), bytes(msg.data), 0.0)
    finally:
        tx.shutdown()
        rx.shutdown()
    counted = {
        "extended_id": extended if hears_extended else 0,
        "unknown_id": standard if hears_standard else 0,
    }
    assert {k: ecu.foreign[k] for k in counted} == counted
    assert sum(ecu.rejected.values()) == 0
    assert ecu.diagnostics().foreign == sum(counted.values()) & 0xFF


def test_one_lossy_axis_with_filters_runs_as_it_does_without() -> None:
    """One axis is paced by the rounds that move a frame: a round whose only frames the
    filters drop moves none, and the lost frames' deadlines must still fall where they did."""

    def run(filtered: bool) -> tuple[Frames, object]:
        log = Frames()
        res = run_lockstep(
            SHORT,
            PRESETS["improved"],
            MotorParams(),
            BenchConfig(seed=3),
            inject=parse_injection(["loss=0.03", "seed=5"]),
            others=[BackgroundNode(BackgroundConfig(30.0, seed=6))],
            log=log,
            filtered=filtered,
        )
        return log, res

    (log_all, every), (log_own, own) = run(False), run(True)
    assert log_own.sent == log_all.sent
    assert log_all.foreign[0] > 0 and log_own.foreign == [0]
    assert own.injected["loss"] > 0 and own.deadlines == every.deadlines > 0
    assert own.trace["i_q"].tolist() == every.trace["i_q"].tolist()
