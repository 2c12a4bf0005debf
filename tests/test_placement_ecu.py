"""The simulated ECU in the drive placement, driven by a scripted host: the configuration
exchange, the refused enable, the current loop on the board, the setpoint timeout's reaction.

Every result is read off the plant's true state (``bench.plant.state``), never the frames.
"""

from __future__ import annotations

import math

import pytest

from can_protocol import (
    ConfigIndex,
    ConfigRequest,
    ConfigValue,
    Control,
    CurrentScheme,
    CurrentSetpoint,
    Fault,
    Feedback,
    GroupSetpoint,
    HostHeartbeat,
    HostState,
    Identity,
    Placement,
    Receiver,
    Request,
    State,
    Status,
    Transmitter,
    VoltageCommand,
    group_slot,
    table_crc,
)
from can_protocol.config import SETPOINT_HOLD_S, SETPOINT_RAMP_S, as_int32
from can_protocol.identify import IDENTIFY_BIT
from can_protocol.secoc import SecOC
from can_protocol.values import ConfigOp, ConfigStatus
from drive.control import (
    PRESETS,
    TABLE_1,
    DriveController,
    EncoderParams,
    InverterParams,
    park,
    setup_from_table,
    setup_of,
    table_of,
)
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode, Frame

T_S = 1e-4
HOST_PERIOD_S = 1e-3
TIMEOUT_S = 0.01
TIMEOUT_PERIODS = round(TIMEOUT_S / T_S)


def table(
    placement: Placement = Placement.DRIVE, period_s: float = HOST_PERIOD_S
) -> dict[ConfigIndex, int]:
    ctrl = DriveController(TABLE_1, EncoderParams(), InverterParams(), PRESETS["improved"], T_S)
    return table_of(setup_of(ctrl, placement, period_s, TIMEOUT_S))


class Host:
    """A scripted host of the drive placement: its own Transmitter, every frame decoded."""

    def __init__(self, ecu: EcuNode) -> None:
        self.ecu = ecu
        self.tx = Transmitter(1)
        self.rx = Receiver(1, accept=[Feedback, Status, ConfigValue, Identity])
        self.answers: list[ConfigValue] = []
        self.feedback = 0
        self.status: list[Status] = []
        self.identity: list[Identity] = []
        self.now = 0.0
        self.beat_k = 0
        self.take(ecu.start(0.0))

    def take(self, frames: list[Frame]) -> None:
        for fid, data in frames:
            d = self.rx.receive(fid, data)
            if d is None:
                continue
            m = d.message
            if isinstance(m, ConfigValue):
                self.answers.append(m)
            elif isinstance(m, Feedback):
                self.feedback += 1
            elif isinstance(m, Status):
                self.status.append(m)
            elif isinstance(m, Identity):
                self.identity.append(m)

    def send(self, message: object) -> None:
        self.take(self.ecu.on_frame(*self.tx.encode(message), self.now))  # type: ignore[arg-type]

    def config(self, op: ConfigOp, index: int = 0, value: int = 0) -> ConfigValue:
        self.send(ConfigRequest(op, index, value))
        return self.answers[-1]

    def write_all(self, raw: dict[ConfigIndex, int]) -> None:
        for index, value in raw.items():
            assert self.config(ConfigOp.WRITE, index, value).status is ConfigStatus.OK

    def commit(self, raw: dict[ConfigIndex, int]) -> ConfigValue:
        """Write every index of ``raw``, then commit it with its CRC-32: the answer."""
        self.write_all(raw)
        return self.config(ConfigOp.COMMIT, value=table_crc(raw))

    def configured_and_enabled(self, raw: dict[ConfigIndex, int]) -> None:
        """A committed ``raw``, then the walk to OPERATION_ENABLED."""
        assert self.commit(raw).status is ConfigStatus.OK
        self.walk()

    def walk(self) -> None:
        self.send(HostHeartbeat(HostState.RUNNING))
        for request in (Request.SHUTDOWN, Request.SWITCH_ON, Request.ENABLE_OPERATION):
            self.send(Control(request))

    def answer(self, setpoint: CurrentSetpoint) -> None:
        """Answer the latest Feedback; the lockstep ECU runs on to its next one."""
        self.send(setpoint)
        self.beat()
        self.now += T_S
        self.take(self.ecu.tick(self.now))

    def silent(self) -> None:
        """One ECU period without a setpoint (the host alive, its heartbeat on time)."""
        self.beat()
        self.now += T_S
        self.take(self.ecu.deadline(self.now))

    def beat(self) -> None:
        if self.ecu.k - self.beat_k >= 100:
            self.send(HostHeartbeat(HostState.RUNNING))
            self.beat_k = self.ecu.k


def ecu(**kw: object) -> EcuNode:
    return EcuNode(MotorBench(TABLE_1, seed=0), EcuConfig(T_s=T_S, **kw))  # type: ignore[arg-type]


def true_i_dq(e: EcuNode) -> tuple[float, float]:
    s = e.bench.plant.state
    return park(s.i_alpha, s.i_beta, TABLE_1.p * s.theta_m)


def test_the_table_goes_to_the_board_and_back_unchanged() -> None:
    raw = table()
    setup = setup_from_table(raw)
    assert table_of(setup) == raw
    assert setup.placement is Placement.DRIVE and setup.scheme is CurrentScheme.OBSERVER
    assert setup.motor.R == TABLE_1.R and setup.motor.psi_f == TABLE_1.psi_f


def test_a_committed_table_configures_the_board_and_an_enable_runs_its_current_loop() -> None:
    e = ecu()
    h = Host(e)
    assert h.identity[-1].placements == 3 | IDENTIFY_BIT and h.identity[-1].schemes == 3
    raw = table()
    h.write_all(raw)
    for index, value in raw.items():
        assert h.config(ConfigOp.READ, index).value == value
    answer = h.config(ConfigOp.COMMIT, value=table_crc(raw))
    assert answer.status is ConfigStatus.OK and answer.value == table_crc(raw)
    h.walk()
    assert e.state is State.OPERATION_ENABLED
    # 2 A of q current, asked at the host's 1 kHz; Feedback every 10th period only.
    for _ in range(30):
        h.answer(CurrentSetpoint(0.0, 2.0, 0.0))
    i_d, i_q = true_i_dq(e)
    assert abs(i_q - 2.0) < 0.1 and abs(i_d) < 0.1
    assert e.k == 300 and h.feedback == 1 + 30
    assert h.status[-1].configured == 1 and e.fault is Fault.NONE


@pytest.mark.parametrize(
    ("write", "status"),
    [
        ((200, 0), ConfigStatus.UNKNOWN_INDEX),
        ((ConfigIndex.R, -5), ConfigStatus.OUT_OF_RANGE),
        ((ConfigIndex.POLE_PAIRS, 0), ConfigStatus.OUT_OF_RANGE),
        # 1.05 ms is not a whole number of 100 us periods.
        ((ConfigIndex.SETPOINT_PERIOD, 1050), ConfigStatus.OUT_OF_RANGE),
    ],
)
def test_a_bad_write_is_refused_and_changes_nothing(
    write: tuple[int, int], status: ConfigStatus
) -> None:
    h = Host(ecu())
    answer = h.config(ConfigOp.WRITE, *write)
    assert answer.status is status
    assert h.ecu._table == {}


def test_a_board_without_the_drive_placement_refuses_it() -> None:
    h = Host(ecu(placements=1, schemes=0))
    assert h.identity[-1].placements == 1
    w = h.config(ConfigOp.WRITE, ConfigIndex.PLACEMENT, int(Placement.DRIVE))
    assert w.status is ConfigStatus.UNSUPPORTED
    w = h.config(ConfigOp.WRITE, ConfigIndex.SCHEME, int(CurrentScheme.OBSERVER))
    assert w.status is ConfigStatus.UNSUPPORTED


@pytest.mark.parametrize("case", ["uncommitted", "mismatch", "incomplete", "written_after"])
def test_enable_is_refused_until_a_matching_commit(case: str) -> None:
    e = ecu()
    h = Host(e)
    raw = table()
    if case == "incomplete":
        del raw[ConfigIndex.SETPOINT_TIMEOUT]
    h.write_all(raw)
    if case == "mismatch":
        wrong = as_int32(table_crc(raw) + 1)
        assert h.config(ConfigOp.COMMIT, value=wrong).status is ConfigStatus.MISMATCH
    elif case == "incomplete":
        assert h.config(ConfigOp.COMMIT).status is ConfigStatus.INCOMPLETE
    elif case == "written_after":
        assert h.config(ConfigOp.COMMIT, value=table_crc(raw)).status is ConfigStatus.OK
        h.config(ConfigOp.WRITE, ConfigIndex.R, raw[ConfigIndex.R])
    h.walk()
    assert e.state is State.SWITCHED_ON and e.ignored_requests == 1
    assert not e.power_stage_on
    h.silent()
    assert h.status[-1].configured == 0


def test_a_write_while_enabled_is_locked() -> None:
    e = ecu()
    h = Host(e)
    raw = table()
    h.configured_and_enabled(raw)
    assert e.power_stage_on
    assert h.config(ConfigOp.WRITE, ConfigIndex.R, 1).status is ConfigStatus.LOCKED
    assert h.config(ConfigOp.COMMIT, value=table_crc(raw)).status is ConfigStatus.LOCKED


def test_a_host_placement_commit_leaves_the_board_as_it_was() -> None:
    e = ecu()
    h = Host(e)
    raw = table(Placement.HOST)
    assert h.commit(raw).status is ConfigStatus.OK
    assert e._drive is None
    h.walk()
    assert e.state is State.OPERATION_ENABLED


def test_a_silent_host_gets_the_timeout_the_ramp_and_the_power_stage_off_in_time() -> None:
    e = ecu()
    h = Host(e)
    h.configured_and_enabled(table())
    for _ in range(20):
        h.answer(CurrentSetpoint(0.0, 5.0, 0.0))
    last = e.k - 10  # the period of the last setpoint
    assert abs(true_i_dq(e)[1] - 5.0) < 0.2
    i_q: list[float] = []
    tripped_at = off_at = None
    while off_at is None and e.k < last + 1000:
        h.silent()
        if tripped_at is None and e.fault is Fault.SETPOINT_TIMEOUT:
            tripped_at = e.k
            assert e.state is State.FAULT_REACTION_ACTIVE
        if tripped_at is not None:
            i_q.append(true_i_dq(e)[1])
            if e.u_ab_applied is None:
                off_at = e.k
    timeout = round(TIMEOUT_S / T_S)
    ramp = round(SETPOINT_RAMP_S / T_S)
    hold = round(SETPOINT_HOLD_S / T_S)
    assert tripped_at == last + timeout + 1
    assert off_at is not None and off_at - tripped_at == ramp + hold
    # The current follows the ramp down, never above where it was, halfway down at half the
    # ramp, and has reached 0 when the power stage goes off.
    assert max(i_q) < 5.05
    assert i_q[ramp // 2] == pytest.approx(2.5, abs=0.5)
    assert abs(i_q[-2]) < 0.05
    h.silent()
    assert e.state is State.FAULT and h.status[-1].fault is Fault.SETPOINT_TIMEOUT
    assert math.hypot(*true_i_dq(e)) < 0.3


def test_another_fault_during_the_ramp_switches_the_power_stage_off_at_once() -> None:
    e = ecu()
    h = Host(e)
    h.configured_and_enabled(table())
    for _ in range(5):
        h.answer(CurrentSetpoint(0.0, 5.0, 0.0))
    while e.fault is not Fault.SETPOINT_TIMEOUT:
        h.silent()
    h.silent()
    assert e.u_ab_applied is not None  # ramping
    e.set_u_dc(800.0)  # OVERVOLTAGE at the next sample
    h.silent()
    h.silent()
    assert e.u_ab_applied is None and e.fault is Fault.SETPOINT_TIMEOUT


@pytest.mark.parametrize(("late_periods", "fault"), [(60, Fault.NONE), (130, Fault.INTERNAL)])
def test_a_real_time_board_behind_its_clock_catches_up_to_the_setpoint_timeout(
    late_periods: int, fault: Fault
) -> None:
    """In the drive placement no period waits on the host: a simulated board held up for 60
    periods (more than the watchdog's 21, less than the 100 of the 10 ms setpoint timeout)
    simulates them all, no miss, no fault; held up past the timeout, it lost its own real
    time (INTERNAL), which is no WATCHDOG of the host's."""
    e = ecu(lockstep=False)
    h = Host(e)
    h.configured_and_enabled(table())
    assert e.state is State.OPERATION_ENABLED
    for _ in range(5):  # on time: one setpoint each host period
        h.send(CurrentSetpoint(0.0, 1.0, 0.0))
        for _ in range(10):
            h.now += T_S
            h.take(e.tick(h.now + 1e-9))
    k = e.k
    h.send(CurrentSetpoint(0.0, 1.0, 0.0))
    h.now += late_periods * T_S
    h.take(e.tick(h.now + 1e-9))
    assert e.fault is fault and e.missed_deadlines == 0
    if fault is Fault.NONE:
        assert e.k == k + late_periods


def test_a_host_that_left_takes_the_drive_placement_with_it() -> None:
    """The next host finds the host placement: its VoltageCommand answers the latest Feedback
    (named by that frame's alive counter, no longer k mod 16 after every Nth was sent) and the
    board steps on it; left configured, a lockstep board waited on setpoints no host sent."""
    e = ecu()
    h = Host(e)
    h.configured_and_enabled(table())
    for _ in range(7):
        h.answer(CurrentSetpoint(0.0, 1.0, 0.0))
    h.send(Control(Request.DISABLE_VOLTAGE))
    h.answer(CurrentSetpoint(0.0, 0.0, 0.0))
    assert e.state is State.SWITCH_ON_DISABLED and e.k % 16 != h.feedback % 16
    # The host is gone: a lockstep timeout of silence with nothing engaged.
    h.now += 2 * e.config.lockstep_timeout_s
    h.take(e.tick(h.now))
    assert h.config(ConfigOp.READ, ConfigIndex.PLACEMENT).value == Placement.HOST
    # A host of the host placement, its own alive counters: it answers the latest Feedback.
    k, late = e.k, e.late_commands
    h.tx = Transmitter(1)
    h.send(HostHeartbeat(HostState.RUNNING))
    h.send(VoltageCommand((h.feedback - 1) % 16, 0.0, 0.0))
    h.take(e.tick(h.now))
    assert e.late_commands == late and e.k == k + 1


def test_a_change_of_configured_sends_a_status_at_once() -> None:
    e = ecu()
    h = Host(e)
    raw = table()
    h.write_all(raw)
    before = len(h.status)
    h.config(ConfigOp.COMMIT, value=table_crc(raw))
    # In answer to the commit, not with the next cyclic Status (up to 10 ms later).
    assert [s.configured for s in h.status[before:]] == [1]
    before = len(h.status)
    h.config(ConfigOp.WRITE, ConfigIndex.R, raw[ConfigIndex.R])
    assert [s.configured for s in h.status[before:]] == [0]


def enabled_in_group(node: int, **kw: object) -> tuple[Host, Transmitter]:
    """A drive-placement board of ``node``, enabled, 0 A, and a sender of its group's frame."""
    e = ecu(node_id=node, **kw)
    h = Host(e)
    h.tx = Transmitter(node)
    h.rx = Receiver(node, accept=[Feedback, Status, ConfigValue, Identity])
    raw = table()
    h.write_all(raw)
    h.config(ConfigOp.COMMIT, value=table_crc(raw))
    h.walk()
    assert e.state is State.OPERATION_ENABLED
    return h, Transmitter(group_slot(node)[0])


def test_a_board_takes_its_own_slot_of_the_group_setpoint_and_no_other() -> None:
    # Node 6: group 2, slot 2 (bit 1).
    h, group = enabled_in_group(6)
    assert group_slot(6) == (2, 2)
    for _ in range(30):  # 2 A in slot 2, -3 A in slot 1: the board takes 2 A
        h.take(h.ecu.on_frame(*group.encode(GroupSetpoint(0b0011, -3.0, 2.0, 0.0, 0.0)), h.now))
        h.beat()
        h.now += T_S
        h.take(h.ecu.tick(h.now))
    i_d, i_q = true_i_dq(h.ecu)
    assert abs(i_q - 2.0) < 0.1 and abs(i_d) < 0.1
    # Slot 1 only: not a setpoint of its own; nor group 1's frame: SETPOINT_TIMEOUT in time.
    other = Transmitter(1)
    periods = 0
    while h.ecu.fault is Fault.NONE and periods <= TIMEOUT_PERIODS + 1:
        h.take(h.ecu.on_frame(*group.encode(GroupSetpoint(0b0001, 2.0, 2.0, 2.0, 2.0)), h.now))
        h.take(h.ecu.on_frame(*other.encode(GroupSetpoint(0b1111, 2.0, 2.0, 2.0, 2.0)), h.now))
        h.silent()
        periods += 1
    assert h.ecu.fault is Fault.SETPOINT_TIMEOUT and periods <= TIMEOUT_PERIODS + 1


@pytest.mark.parametrize("case", ["bad_crc", "repeat", "beyond_i_max"])
def test_a_bad_group_setpoint_does_not_hold_off_the_timeout(case: str) -> None:
    h, group = enabled_in_group(1)
    frame = group.encode(GroupSetpoint(0b0001, 0.0, 0.0, 0.0, 0.0))
    h.take(h.ecu.on_frame(*frame, h.now))
    rejected = dict(h.ecu.rejected)
    for k in range(TIMEOUT_PERIODS + 2):
        if k % 30 == 0:  # fewer than 10 bad frames in a row: no E2E fault
            if case == "bad_crc":
                fid, data = group.encode(GroupSetpoint(0b0001, 0.0, 0.0, 0.0, 0.0))
                bad = (fid, bytes([data[0] ^ 0x5A]) + data[1:])
            elif case == "repeat":
                bad = frame
            else:  # EcuConfig's i_max is 35 A
                bad = group.encode(GroupSetpoint(0b0001, 40.0, 0.0, 0.0, 0.0))
            h.take(h.ecu.on_frame(*bad, h.now))
        h.silent()
        if h.ecu.fault is not Fault.NONE:
            break
    assert h.ecu.fault is Fault.SETPOINT_TIMEOUT and k <= TIMEOUT_PERIODS + 1
    kind = {"bad_crc": "crc", "repeat": "counter", "beyond_i_max": None}[case]
    if kind is not None:  # counted as any frame of its own
        assert h.ecu.rejected[kind] > rejected[kind]
    else:  # a valid frame: not counted
        assert h.ecu.rejected == rejected


def test_a_board_with_a_key_does_not_act_on_the_group_setpoint() -> None:
    e = EcuNode(MotorBench(TABLE_1, seed=0), EcuConfig(T_s=T_S), SecOC(bytes(range(16))))
    e.start(0.0)
    auth = e.rejected["auth"]
    e.on_frame(*Transmitter(1).encode(GroupSetpoint(0b0001, 1.0, 0.0, 0.0, 0.0)), 0.0)
    assert e.rejected["auth"] == auth + 1
