"""The shared supervisor on plain frames, without a bus: the walk from every state, the resend,
the heartbeat, the count of lost Feedback, silence, and a fault that latches again under each
policy. The request sequences expected are written out by hand."""

from __future__ import annotations

import operator
from dataclasses import replace
from typing import Any

import pytest

from can_protocol import (
    Control,
    Feedback,
    Frame,
    HostHeartbeat,
    Message,
    Receiver,
    Transmitter,
    decode,
)
from can_protocol.cia402 import apply_request, automatic_transition
from can_protocol.codec import Rejection
from can_protocol.values import Fault, HostState, Request, State
from drive.host import Command, FaultPolicy, Heard, LossCount, Supervisor, SupervisorConfig

S, R = State, Request
NAME = operator.attrgetter("name")
CONFIG = SupervisorConfig(
    T_s=1e-3,
    resend_periods=5,
    heartbeat_periods=4,
    pre_roll_periods=0,
    silence_timeout_s=0.05,
    connect_timeout_s=1.0,
    status_timeout_periods=50,
    heard=Heard.FEEDBACK,
    loss_count=LossCount.ALIVE_COUNTER,
    fault_policy=FaultPolicy.RESET_ONCE,
)


class Host:
    """A supervisor and what it sent, decoded from the frames."""

    def __init__(self, config: SupervisorConfig = CONFIG, hold: bool = False) -> None:
        self.tx = Transmitter(1)
        self.hold = hold  # send nothing, as SecOC before its freshness is heard
        self.resets: list[Fault] = []
        self.sup = Supervisor(config, self._send, self.resets.append)

    def _send(self, message: Command) -> list[Frame]:
        return [] if self.hold else [self.tx.encode(message)]

    @staticmethod
    def messages(frames: list[Frame]) -> list[Message]:
        out = []
        for fid, data in frames:
            decoded = decode(fid, data)
            assert not isinstance(decoded, Rejection)
            out.append(decoded.message)
        return out

    @classmethod
    def requests(cls, frames: list[Frame]) -> list[Request]:
        return [Request(m.request) for m in cls.messages(frames) if isinstance(m, Control)]

    def status(self, state: State, fault: Fault = Fault.NONE) -> list[Frame]:
        seen = self.sup.on_status(state, fault)
        return self.sup.restart_walk() if seen.changed else []

    def feedback(self, n: int = 1) -> list[Frame]:
        """``n`` Feedback periods without a lost one: what ``walk`` and ``heartbeat`` send."""
        out: list[Frame] = []
        for _ in range(n):
            self.sup.on_feedback((self.sup.k + 1) % 16, None, 0.0)
            out += self.sup.walk() + self.sup.heartbeat()
        return out


def fault_of(state: State) -> Fault:
    return Fault.OVERCURRENT if state in (S.FAULT, S.FAULT_REACTION_ACTIVE) else Fault.NONE


def run_walk(host: Host, start: State) -> tuple[list[Request], State]:
    """The supervisor against a drive that obeys every request at once and reports each change
    in a Status; the requests in order, and where the drive ends."""
    state = start
    sent = host.requests(host.status(state, fault_of(state)))
    requests = list(sent)
    for _ in range(12):
        nxt = state
        for r in sent:
            nxt = apply_request(nxt, r) or nxt
        if not sent:
            auto = automatic_transition(state)
            if auto is None:
                break
            nxt = auto
        state = nxt
        sent = host.requests(host.status(state, fault_of(state)))
        requests += sent
    return requests, state


TO_START = {
    S.NOT_READY_TO_SWITCH_ON: [R.SHUTDOWN, R.SWITCH_ON, R.ENABLE_OPERATION],
    S.SWITCH_ON_DISABLED: [R.SHUTDOWN, R.SWITCH_ON, R.ENABLE_OPERATION],
    S.READY_TO_SWITCH_ON: [R.SWITCH_ON, R.ENABLE_OPERATION],
    S.SWITCHED_ON: [R.ENABLE_OPERATION],
    S.OPERATION_ENABLED: [],
    S.QUICK_STOP_ACTIVE: [R.SHUTDOWN, R.SWITCH_ON, R.ENABLE_OPERATION],
    S.FAULT_REACTION_ACTIVE: [R.FAULT_RESET, R.SHUTDOWN, R.SWITCH_ON, R.ENABLE_OPERATION],
    S.FAULT: [R.FAULT_RESET, R.SHUTDOWN, R.SWITCH_ON, R.ENABLE_OPERATION],
}
"""Requests of the start's walk to OPERATION_ENABLED, from each state (a fault latched before
the start is reset once)."""

TO_STOP = {
    S.NOT_READY_TO_SWITCH_ON: [],
    S.SWITCH_ON_DISABLED: [],
    S.READY_TO_SWITCH_ON: [R.DISABLE_VOLTAGE],
    S.SWITCHED_ON: [R.DISABLE_VOLTAGE],
    S.OPERATION_ENABLED: [R.DISABLE_VOLTAGE],
    S.QUICK_STOP_ACTIVE: [],
    S.FAULT_REACTION_ACTIVE: [],
    S.FAULT: [],
}
"""Requests of the stop's walk to SWITCH_ON_DISABLED, from each state, under either policy (a
latched fault ends the stop: it is left latched)."""


@pytest.mark.parametrize("policy", list(FaultPolicy), ids=NAME)
@pytest.mark.parametrize("start", list(State), ids=NAME)
def test_the_start_walks_from_every_state_to_operation_enabled(
    start: State, policy: FaultPolicy
) -> None:
    host = Host(replace(CONFIG, fault_policy=policy))
    requests, end = run_walk(host, start)
    assert requests == TO_START[start]
    assert end is S.OPERATION_ENABLED and host.sup.state is HostState.HANDSHAKE
    latched = start in (S.FAULT, S.FAULT_REACTION_ACTIVE)
    assert host.resets == ([Fault.OVERCURRENT] if latched else [])


@pytest.mark.parametrize("policy", list(FaultPolicy), ids=NAME)
@pytest.mark.parametrize("start", list(State), ids=NAME)
def test_the_stop_walks_from_every_state_to_switch_on_disabled_or_a_latched_fault(
    start: State, policy: FaultPolicy
) -> None:
    host = Host(replace(CONFIG, fault_policy=policy))
    host.sup.state = HostState.STOPPING
    requests, end = run_walk(host, start)
    assert requests == TO_STOP[start]
    latched = start in (S.FAULT, S.FAULT_REACTION_ACTIVE)
    assert end is (S.FAULT if latched else S.SWITCH_ON_DISABLED)
    assert host.sup.state is (HostState.FAULT if latched else HostState.STOPPED)
    assert host.sup.stopped and host.resets == []


@pytest.mark.parametrize("policy", list(FaultPolicy), ids=NAME)
def test_a_fault_while_stopping_stays_latched_until_the_operator_resets_it(
    policy: FaultPolicy,
) -> None:
    host = Host(replace(CONFIG, fault_policy=policy))
    host.status(S.OPERATION_ENABLED)
    host.sup.state = HostState.STOPPING
    host.sup.queue(R.DISABLE_VOLTAGE)
    assert Host.requests(host.feedback()) == [R.DISABLE_VOLTAGE]
    assert host.status(S.FAULT_REACTION_ACTIVE, Fault.OVERCURRENT) == []
    assert host.status(S.FAULT, Fault.OVERCURRENT) == []
    assert host.sup.state is HostState.FAULT and host.sup.stopped
    assert Host.requests(host.feedback(20)) == []  # neither resent nor reset
    # The operator's fault reset (HostNode.request_fault_reset) is a command of its own.
    host.sup.state = HostState.STOPPING
    host.sup.queue(R.FAULT_RESET)
    assert Host.requests(host.feedback()) == [R.FAULT_RESET]
    assert host.status(S.SWITCH_ON_DISABLED) == []
    assert host.sup.state is HostState.STOPPED and host.sup.stopped


def test_a_fault_latched_again_after_the_reset_stops_the_start_under_reset_once() -> None:
    host = Host()
    assert Host.requests(host.status(S.FAULT, Fault.UNDERVOLTAGE)) == [R.FAULT_RESET]
    assert Host.requests(host.status(S.SWITCH_ON_DISABLED)) == [R.SHUTDOWN]
    assert Host.requests(host.status(S.FAULT, Fault.UNDERVOLTAGE)) == []
    assert host.sup.state is HostState.FAULT and host.sup.stopped
    assert Host.requests(host.feedback(20)) == []  # not reset in a loop
    assert host.resets == [Fault.UNDERVOLTAGE]


def test_a_fault_latched_again_is_reset_again_while_starting_under_reset_while_starting() -> None:
    host = Host(replace(CONFIG, fault_policy=FaultPolicy.RESET_WHILE_STARTING))
    assert Host.requests(host.status(S.FAULT, Fault.UNDERVOLTAGE)) == [R.FAULT_RESET]
    assert Host.requests(host.status(S.SWITCH_ON_DISABLED)) == [R.SHUTDOWN]
    assert Host.requests(host.status(S.FAULT, Fault.UNDERVOLTAGE)) == [R.FAULT_RESET]
    assert host.sup.state is HostState.HANDSHAKE and host.sup.reset_sent
    assert host.resets == [Fault.UNDERVOLTAGE]  # the node heard of the one before the start


def test_a_fault_while_running_is_not_reset_under_either_policy() -> None:
    for policy in FaultPolicy:
        host = Host(replace(CONFIG, fault_policy=policy))
        host.status(S.OPERATION_ENABLED)
        host.sup.state = HostState.RUNNING
        assert host.status(S.FAULT_REACTION_ACTIVE, Fault.OVERCURRENT) == []
        seen = host.sup.on_status(S.FAULT, Fault.OVERCURRENT)
        assert seen.changed and seen.new_fault is None and not seen.unexplained
        assert host.sup.restart_walk() == [] and Host.requests(host.feedback(20)) == []


def test_an_unanswered_request_is_resent_every_resend_periods_until_status_moves() -> None:
    host = Host()
    host.feedback()  # k = 0
    assert Host.requests(host.status(S.SWITCH_ON_DISABLED)) == [R.SHUTDOWN]
    resent = []
    for _ in range(12):
        if Host.requests(host.feedback()):
            resent.append(host.sup.k)
    assert resent == [5, 10]
    assert Host.requests(host.status(S.READY_TO_SWITCH_ON)) == [R.SWITCH_ON]
    assert Host.requests(host.feedback(4)) == []  # the timer starts again with the new request


def test_a_request_held_back_goes_out_with_the_next_feedback_once_it_can() -> None:
    host = Host(hold=True)
    host.sup.state = HostState.STOPPING
    assert host.status(S.OPERATION_ENABLED) == [] and host.sup.pending.request is None
    host.hold = False
    assert Host.requests(host.feedback()) == [R.DISABLE_VOLTAGE]


def test_the_pre_roll_and_the_start_condition_hold_the_walk_back() -> None:
    host = Host(replace(CONFIG, pre_roll_periods=3))
    host.sup.may_start = False
    assert host.status(S.SWITCHED_ON) == [] and Host.requests(host.feedback(5)) == []
    host.sup.may_start = True
    sent = []
    for _ in range(5):
        host.sup.tracked += 1
        sent.append(Host.requests(host.feedback()))
    assert sent == [[], [], [R.ENABLE_OPERATION], [], []]


def test_a_heartbeat_goes_out_every_heartbeat_periods_with_the_state() -> None:
    host = Host()
    beats = []
    for k in range(12):
        for m in Host.messages(host.feedback()):
            assert isinstance(m, HostHeartbeat)
            beats.append((k, HostState(m.state)))
    assert beats == [(0, HostState.HANDSHAKE), (4, HostState.HANDSHAKE), (8, HostState.HANDSHAKE)]
    host.sup.state = HostState.STOPPING
    beat = Host.messages(host.feedback(4))
    assert len(beat) == 1 and isinstance(beat[0], HostHeartbeat)
    assert beat[0].state == HostState.STOPPING


@pytest.mark.parametrize(
    ("loss_count", "dropped", "periods"),
    [
        (LossCount.ALIVE_COUNTER, {3}, [0, 1, 2, 4, 5, 6]),
        (LossCount.E2E, {3}, [0, 1, 2, 4, 5, 6]),
        # Two lost in a row: the E2E check rejects the frame after them (a step of 3).
        (LossCount.ALIVE_COUNTER, {3, 4}, [0, 1, 2, 6]),
        (LossCount.E2E, {3, 4}, [0, 1, 2, 3]),
    ],
)
def test_lost_feedback_is_counted_by_the_chosen_rule(
    loss_count: LossCount, dropped: set[int], periods: list[int]
) -> None:
    host = Host(replace(CONFIG, loss_count=loss_count))
    ecu, rx = Transmitter(1), Receiver(1, accept=(Feedback,))
    seen = []
    for n in range(7):
        fid, data = ecu.encode(Feedback(0.0, 0.0, n))
        if n in dropped:
            continue
        decoded = rx.receive(fid, data)
        if decoded is not None:
            host.sup.on_feedback(decoded.counter, rx.last, 0.0)
            seen.append(host.sup.k)
    assert seen == periods


def test_silence_of_feedback_and_of_status() -> None:
    sup = Host().sup
    assert sup.silence(0.0) is None and sup.silence(1.0) is None
    assert sup.silence(1.001) == "no Feedback within 1 s"
    sup.on_feedback(0, None, 2.0)
    sup.on_status(S.SWITCH_ON_DISABLED, Fault.NONE)
    assert sup.silence(2.05) is None
    assert sup.silence(2.051) == "no Feedback for 51 ms"
    for n in range(1, 52):  # Feedback flows, Status stops
        sup.on_feedback(n % 16, None, 2.0 + n * 1e-3)
        why = sup.silence(2.0 + n * 1e-3)
        assert why is None if n <= 50 else why == "no Status for 51 ms of ECU time"
    sup.forget_peer()
    assert sup.silence(10.0) is None and sup.silence(11.001) == "no Feedback within 1 s"


def test_silence_of_any_frame_without_status_supervision() -> None:
    sup = Host(
        replace(
            CONFIG,
            heard=Heard.ANY_FRAME,
            connect_timeout_s=3.0,
            silence_timeout_s=3.0,
            status_timeout_periods=None,
        )
    ).sup
    assert sup.silence(0.0) is None and sup.silence(3.5) == "no frame from the ECU within 3 s"
    sup.seen(4.0)  # a frame, decoded or not: no Feedback, no Status
    assert sup.silence(6.9) is None
    assert sup.silence(7.1) == "no frame from the ECU for 3100 ms"


def test_a_state_change_nobody_asked_for_is_unexplained() -> None:
    host = Host()
    host.status(S.SWITCH_ON_DISABLED)  # sends SHUTDOWN
    assert not host.sup.on_status(S.READY_TO_SWITCH_ON, Fault.NONE).unexplained
    assert host.sup.on_status(S.SWITCHED_ON, Fault.NONE).unexplained  # SWITCH_ON not sent yet
    assert not host.sup.on_status(S.FAULT_REACTION_ACTIVE, Fault.E2E).unexplained
    assert not host.sup.on_status(S.FAULT, Fault.E2E).unexplained  # automatic


@pytest.mark.parametrize(
    "field",
    [
        {"heartbeat_periods": 0},
        {"resend_periods": 0},
        {"pre_roll_periods": -1},
        {"status_timeout_periods": 0},
        {"silence_timeout_s": 0.0},
        {"T_s": float("nan")},
    ],
)
def test_a_config_out_of_range_is_refused(field: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=next(iter(field))):
        replace(CONFIG, **field)
