"""Board identification: the board runs the host's own steps on its own clock (docs/protocol.md,
"Board identification"), judged against the simulated motor's true parameters.

The real-time cases run the ECU and the host sans-I/O on a made-up clock (no timed assertion):
every frame between them is delivered ``LATE_S`` after it was sent, a host far too late for
any period's deadline, and well within the heartbeat's.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

import pytest

from can_protocol import (
    Frame,
    IdentifyOp,
    IdentifyRequest,
    IdentifyStatus,
    VoltageCommand,
    frame_id,
)
from can_protocol.codec import LAYOUT_OF
from can_protocol.identify import IDENTIFY_BIT, IdentifyIndex, to_bits
from drive.commission import CommissionConfig, CommissionNode, IdentifyAt
from drive.control import EncoderParams
from drive.files import MotorFile
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode
from sim_backend.experiments import commission_simulated
from sim_backend.identify import BoardIdentification
from tests.test_commission import OFFSET_TOL, TABLE_1, TARGETS

T_S = 5e-4
"""The board at 2 kHz, the rate of the real-time runs that failed host-driven."""
TRUE = MotorFile(TABLE_1, EncoderParams(offset=0.7))
LATE_S = 0.005
"""Every frame's delay between host and board: 10 periods, 1/10 of the heartbeat timeout."""


def assert_found(node: CommissionNode, true: MotorFile = TRUE) -> None:
    result = node.result
    assert result is not None, node.error
    m = true.motor
    truth = {"R": m.R, "L": m.L, "psi_f": m.psi_f, "J": m.J, "B": m.B}
    got = {"R": result.R, "L": result.L, "psi_f": result.psi_f, "J": result.J, "B": result.B}
    for name, tol in TARGETS.items():
        assert abs(got[name] / truth[name] - 1.0) < tol, (name, got, truth)
    offset_error = math.remainder(result.encoder_offset - true.encoder.offset, 2 * math.pi)
    assert abs(offset_error) < OFFSET_TOL
    assert result.p_measured == pytest.approx(m.p, abs=0.01)


def test_the_board_identifies_in_lockstep_and_the_host_sends_no_voltage_meanwhile() -> None:
    node = CommissionNode(CommissionConfig(T_s=T_S, identify=IdentifyAt.BOARD))
    run = commission_simulated(node, TRUE, theta_m0=0.0, seed=0)
    assert node.board is not None and node.error is None
    assert_found(node)
    assert [line.split(":")[0] for line in node.log] == [name for name, _ in node.plan]
    # Some 9,000 enabled periods, and the host sent a few hundred frames: no VoltageCommand
    # while the board identified (a heartbeat every 20 periods, the exchange, the walk).
    assert node.stats.enabled_periods > 8000 and node.sent < node.stats.enabled_periods / 10
    assert run.ecu.missed_deadlines == 0
    assert run.ecu.state.name == "SWITCH_ON_DISABLED" and run.ecu.fault.name == "NONE"


class _Late:
    """Host and ECU sans-I/O on one made-up clock, every frame delivered ``late_s`` after it
    was sent, the ECU in real time (it advances on the clock, whatever the host answers)."""

    def __init__(self, node: CommissionNode, late_s: float) -> None:
        bench = MotorBench(TRUE.motor, inverter=TRUE.inverter, encoder=TRUE.encoder, seed=0)
        cfg = EcuConfig.sized_for(TRUE.inverter, TRUE.limits, T_s=T_S)
        self.ecu = EcuNode(bench, replace(cfg, lockstep=False))
        self.node = node
        self.late_s = late_s
        self.to_host: deque[tuple[float, Frame]] = deque()
        self.to_ecu: deque[tuple[float, Frame]] = deque()
        self.voltage_id = frame_id(LAYOUT_OF[VoltageCommand].message_type, 1)
        self.voltages = 0

    def run(self, until_s: float) -> None:
        now = 0.0
        self._put(self.to_host, self.ecu.start(now), now)
        while now < until_s and not self.node.done:
            now += T_S / 4
            self._put(self.to_host, self.ecu.tick(now), now)
            while self.to_ecu and self.to_ecu[0][0] <= now:
                _, (fid, data) = self.to_ecu.popleft()
                self.voltages += fid == self.voltage_id
                self._put(self.to_host, self.ecu.on_frame(fid, data, now), now)
            while self.to_host and self.to_host[0][0] <= now:
                _, (fid, data) = self.to_host.popleft()
                self._put(self.to_ecu, self.node.on_frame(fid, data, now), now)
            self._put(self.to_ecu, self.node.tick(now), now)

    def _put(self, line: deque[tuple[float, Frame]], frames: list[Frame], now: float) -> None:
        line.extend((now + self.late_s, f) for f in frames)


def test_a_host_late_for_every_period_commissions_on_the_board() -> None:
    node = CommissionNode(CommissionConfig(T_s=T_S, identify=IdentifyAt.AUTO))
    late = _Late(node, LATE_S)
    late.run(60.0)
    assert node.board is not None
    assert_found(node)
    assert late.ecu.fault.name == "NONE" and late.ecu.missed_deadlines == 0


def test_the_same_late_host_driving_the_identification_ends_in_watchdog() -> None:
    # What the board's identification is for: host-driven, the same host fails.
    node = CommissionNode(CommissionConfig(T_s=T_S, identify=IdentifyAt.HOST))
    late = _Late(node, LATE_S)
    late.run(5.0)
    assert node.result is None and late.ecu.fault.name == "WATCHDOG"


def test_a_board_without_the_bit_is_refused_for_board_and_driven_by_the_host_for_auto() -> None:
    def commission(at: IdentifyAt) -> CommissionNode:
        node = CommissionNode(CommissionConfig(T_s=T_S, identify=at))
        late = _Late(node, 0.0)
        late.ecu = EcuNode(late.ecu.bench, replace(late.ecu.config, placements=3))
        late.run(2.0 if at is IdentifyAt.BOARD else 60.0)
        return node

    refused = commission(IdentifyAt.BOARD)
    assert refused.error is not None and "placements bit 3" in refused.error
    assert refused.stats.enabled_periods == 0 and refused.board is None
    driven = commission(IdentifyAt.AUTO)
    assert driven.board is None
    assert_found(driven)


def test_the_boards_requests_are_checked_before_anything_is_energised() -> None:
    board = BoardIdentification(1, 16384, T_S)
    write = IdentifyOp.WRITE

    def ask(op: IdentifyOp, index: int, value: float = 0.0, on: bool = False) -> IdentifyStatus:
        raw = to_bits(value) if op is write else 0
        return board.on_request(IdentifyRequest(op, index, raw), on).status

    assert ask(IdentifyOp.START, 0) is IdentifyStatus.NOT_READY  # nothing written yet
    assert ask(write, IdentifyIndex.I_MAX, 5.0, on=True) is IdentifyStatus.LOCKED
    assert ask(write, IdentifyIndex.I_MAX, -1.0) is IdentifyStatus.OUT_OF_RANGE
    assert ask(write, IdentifyIndex.I_MAX, math.nan) is IdentifyStatus.OUT_OF_RANGE
    assert ask(write, IdentifyIndex.POLE_PAIRS, 4.5) is IdentifyStatus.OUT_OF_RANGE
    assert ask(write, IdentifyIndex.R_OHM, 1.0) is IdentifyStatus.UNKNOWN_INDEX  # a result
    assert ask(write, 99, 1.0) is IdentifyStatus.UNKNOWN_INDEX
    assert ask(IdentifyOp.REPORT, IdentifyIndex.I_MAX) is IdentifyStatus.UNKNOWN_INDEX
    for index, value in (
        (IdentifyIndex.I_MAX, 5.0),
        (IdentifyIndex.SPEED_MAX, 100.0),
        (IdentifyIndex.U_MAX, 150.0),
        (IdentifyIndex.POLE_PAIRS, 4.0),
    ):
        assert ask(write, index, value) is IdentifyStatus.OK
    assert ask(IdentifyOp.READ, IdentifyIndex.R_OHM) is IdentifyStatus.NOT_READY
    assert ask(IdentifyOp.START, 0, on=True) is IdentifyStatus.LOCKED
    assert ask(IdentifyOp.START, 0) is IdentifyStatus.OK
    assert IDENTIFY_BIT == 8  # Identity.placements bit 3
