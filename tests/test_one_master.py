"""One master: a second sender of the host's commands is found and named, by both ends."""

from __future__ import annotations

from dataclasses import replace

from can_protocol import (
    LAYOUT_OF,
    Control,
    Fault,
    Feedback,
    Frame,
    HostHeartbeat,
    HostState,
    Receiver,
    Request,
    State,
    Status,
    Transmitter,
    VoltageCommand,
    frame_id,
)
from drive.control import (
    PRESETS,
    TABLE_1,
    DriveController,
    EncoderParams,
    InverterParams,
    speed_setpoints,
)
from drive.host import HostConfig, HostNode
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode
from sim_backend.experiments import PAPER_SCENARIOS, run_lockstep

SHORT = replace(PAPER_SCENARIOS["load_step"], duration=0.25)
CONTROL_ID = frame_id(LAYOUT_OF[Control].message_type, 1)


def new_host(duration: float = 0.25) -> HostNode:
    ctrl = DriveController(TABLE_1, EncoderParams(), InverterParams(), PRESETS["improved"], 1e-4)
    return HostNode(ctrl, speed_setpoints(lambda t: 300.0), duration, HostConfig())


class Replayer:
    """An attacker node: records the host's Control frames, replays two of them later."""

    def __init__(self, at_s: float, picks: tuple[int, int]) -> None:
        self.at_s = at_s
        self.picks = picks
        self.heard: list[Frame] = []
        self.replayed = False

    def on_frame(self, fid: int, data: bytes, now: float) -> list[Frame]:
        if fid == CONTROL_ID:
            self.heard.append((fid, data))
        return []

    def tick(self, now: float) -> list[Frame]:
        if self.replayed or now < self.at_s:
            return []
        self.replayed = True
        return [self.heard[i] for i in self.picks]


class StartsLate:
    """A node that is deaf and dumb until ``at_s``: a second host process started later."""

    def __init__(self, node: HostNode, at_s: float) -> None:
        self.node = node
        self.at_s = at_s

    def on_frame(self, fid: int, data: bytes, now: float) -> list[Frame]:
        return self.node.on_frame(fid, data, now) if now >= self.at_s else []

    def tick(self, now: float) -> list[Frame]:
        return self.node.tick(now) if now >= self.at_s else []


def test_a_second_host_is_named_second_master_by_the_ecu_and_the_host() -> None:
    """Finding: a second host sending VoltageCommands ended in HOST_HEARTBEAT_LOST and
    FEEDBACK_LOST, never named as what it was. (Two hosts started at the same instant send
    the same bytes, indistinguishable and harmless; a second one started later does not.)"""
    second = StartsLate(new_host(), at_s=0.1)
    res = run_lockstep(SHORT, PRESETS["improved"], TABLE_1, others=[second])
    assert res.ecu_fault == Fault.SECOND_MASTER.name
    assert Fault.SECOND_MASTER.name in res.host.faults
    assert res.host.host_fault is not None
    assert res.host.host_fault.startswith("SECOND_MASTER: another node sends")
    assert "FEEDBACK_LOST" not in res.host.faults and "HOST_HEARTBEAT_LOST" not in res.host.faults
    assert res.ecu_state in ("FAULT", "SWITCH_ON_DISABLED")
    # At once: in the period the second host first answered a Feedback (at 0.1 s, period
    # 1000), and the run was over in the next.
    assert res.periods <= 1000 + 2 and res.host.running_periods < 1000


def test_a_replayed_control_is_noticed_by_the_host_at_once() -> None:
    """Finding: a replayed old Control moved the ECU from OPERATION_ENABLED to SWITCHED_ON and
    the host noticed only as FEEDBACK_LOST 500 ms later. The replay of SHUTDOWN (counter 0)
    resynchronises the ECU's counter check, the replay of SWITCH_ON (counter 1) is then in
    sequence: plain E2E cannot tell it from the host's (SecOC can: test_secoc.py)."""
    replayer = Replayer(at_s=0.1, picks=(0, 1))
    res = run_lockstep(SHORT, PRESETS["improved"], TABLE_1, others=[replayer])
    assert replayer.replayed
    assert res.host.faults == [Fault.SECOND_MASTER.name]
    assert res.host.host_fault == (
        "SECOND_MASTER: Status went from OPERATION_ENABLED to SWITCHED_ON without a request"
        " of this host"
    )
    # At once: the host ran no period after the replay (at 0.1 s, period 1000). Its
    # DISABLE_VOLTAGE is in sequence only once resent (the replay moved the ECU's counter
    # check on), 5 ms later; the power stage was off from the replay on.
    assert res.host.running_periods < 1000 and res.periods <= 1000 + 60
    assert res.ecu_state == "SWITCH_ON_DISABLED" and res.ecu_fault == "NONE"


def started_ecu() -> tuple[EcuNode, Transmitter, Receiver]:
    ecu = EcuNode(MotorBench(TABLE_1, seed=2), EcuConfig())
    rx = Receiver(1, accept=[Feedback, Status])
    for frame in ecu.start(0.0):
        rx.receive(*frame)
    return ecu, Transmitter(1), rx


def test_ecu_two_answers_to_one_feedback_are_a_second_master() -> None:
    ecu, tx, _ = started_ecu()
    other = Transmitter(1)
    other.encode(VoltageCommand(0, 0.0, 0.0))  # a sequence of its own, one ahead
    ecu.on_frame(*tx.encode(VoltageCommand(0, 1.0, 0.0)), 0.0)
    assert ecu.fault is Fault.NONE
    ecu.on_frame(*other.encode(VoltageCommand(0, 5.0, 0.0)), 0.0)  # in sequence, but twice
    assert ecu.fault is Fault.SECOND_MASTER and ecu.state is State.FAULT_REACTION_ACTIVE


def test_ecu_out_of_sequence_second_answer_is_a_second_master() -> None:
    ecu, tx, _ = started_ecu()
    other = Transmitter(1)
    for _ in range(7):
        other.encode(VoltageCommand(0, 0.0, 0.0))
    ecu.on_frame(*tx.encode(VoltageCommand(0, 1.0, 0.0)), 0.0)
    ecu.on_frame(*other.encode(VoltageCommand(0, 5.0, 0.0)), 0.0)  # rejected on its counter
    assert ecu.rejected["counter"] == 1
    assert ecu.fault is Fault.SECOND_MASTER


def enabled_ecu() -> tuple[EcuNode, Transmitter]:
    ecu, tx, _ = started_ecu()
    for request in (Request.SHUTDOWN, Request.SWITCH_ON, Request.ENABLE_OPERATION):
        ecu.on_frame(*tx.encode(Control(request)), 0.0)
    assert ecu.state is State.OPERATION_ENABLED
    return ecu, tx


def test_ecu_a_duplicate_is_not_a_second_master_but_other_content_is() -> None:
    ecu, tx = enabled_ecu()
    frame = tx.encode(HostHeartbeat(HostState.RUNNING))
    ecu.on_frame(*frame, 0.0)
    ecu.on_frame(*frame, 0.0)  # a bus's duplicate: the same bytes
    assert ecu.rejected["counter"] == 1 and ecu.fault is Fault.NONE
    forged = Transmitter(1).encode(HostHeartbeat(HostState.STOPPING))  # counter 0, other state
    ecu.on_frame(*forged, 0.0)
    assert ecu.fault is Fault.SECOND_MASTER


def test_ecu_control_with_a_repeated_counter_and_another_request() -> None:
    ecu, _ = enabled_ecu()
    other = Transmitter(1)
    for _ in range(2):
        other.encode(Control(Request.SHUTDOWN))
    ecu.on_frame(*other.encode(Control(Request.QUICK_STOP)), 0.0)  # counter 2, as the last
    assert ecu.fault is Fault.SECOND_MASTER and ecu.state is State.FAULT_REACTION_ACTIVE


def test_ecu_a_host_restarted_with_the_power_stage_off_is_not_a_second_master() -> None:
    ecu, tx, _ = started_ecu()
    ecu.on_frame(*tx.encode(Control(Request.SHUTDOWN)), 0.0)  # the old host's counter 0
    ecu.on_frame(*tx.encode(Control(Request.DISABLE_VOLTAGE)), 0.0)  # and 1; then it stops
    restarted = Transmitter(1)
    restarted.encode(Control(Request.SHUTDOWN))  # a new process, from counter 0 ...
    ecu.on_frame(*restarted.encode(Control(Request.SHUTDOWN)), 0.0)  # ... 1 = the last one's
    assert ecu.fault is Fault.NONE and ecu.rejected["counter"] == 1
    ecu.on_frame(*restarted.encode(Control(Request.SHUTDOWN)), 0.0)  # in sequence again
    assert ecu.state is State.READY_TO_SWITCH_ON


def test_host_ignores_its_own_echo_but_not_another_senders_frame() -> None:
    """udp_multicast hands a sender its own frames back: those are not a second master."""
    host = new_host()
    ecu = EcuNode(MotorBench(TABLE_1, seed=2), EcuConfig())
    first: list[Frame] = []
    for fid, data in ecu.start(0.0):
        first += host.on_frame(fid, data, 0.0)
    # The ECU announces itself after Feedback 0 and Status: the host's first request answers
    # the next Feedback.
    for frame in first:
        ecu.on_frame(*frame, 0.0)
    sent: list[Frame] = []
    for fid, data in ecu.tick(0.0):
        sent += host.on_frame(fid, data, 0.0)
    assert any(fid == CONTROL_ID for fid, _ in sent)
    for fid, data in first + sent:  # the echo
        host.on_frame(fid, data, 0.0)
    # A backlog: 40 Feedback frames answered before the first answer's echo comes back.
    answers, pending = first + sent, list(sent)
    for _ in range(40):
        for frame in pending:
            ecu.on_frame(*frame, 0.0)
        pending = []
        for fid, data in ecu.tick(0.0):
            pending += host.on_frame(fid, data, 0.0)
        answers += pending
    assert len(answers) >= 40
    for fid, data in answers:
        host.on_frame(fid, data, 0.0)
    assert host.report.faults == []
    out = host.on_frame(*Transmitter(1).encode(VoltageCommand(3, 0.0, 0.0)), 0.0)
    assert host.report.faults == [Fault.SECOND_MASTER.name]
    assert host.state is HostState.FAULT
    assert out == [] or all(fid == CONTROL_ID for fid, _ in out)
