"""The CiA 402 state machine against a table written out by hand, pair by pair."""

from __future__ import annotations

import itertools

import pytest

from can_protocol import Request, State, cia402
from drive.host import PendingRequest, next_request_towards

S = State
R = Request
NO: State | None = None

# One row per state, one column per request, in this order; NO = refused.
COLUMNS = (
    R.SHUTDOWN,
    R.SWITCH_ON,
    R.ENABLE_OPERATION,
    R.DISABLE_OPERATION,
    R.DISABLE_VOLTAGE,
    R.QUICK_STOP,
    R.FAULT_RESET,
)
SOD, RTSO, SO, OE = S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED
QSA = S.QUICK_STOP_ACTIVE
ROWS: dict[State, tuple[State | None, ...]] = {
    #                        SHUTDOWN SWITCH_ON ENABLE DISABLE_OP DIS_VOLT QUICK_STOP RESET
    S.NOT_READY_TO_SWITCH_ON: (NO, NO, NO, NO, NO, NO, NO),
    S.SWITCH_ON_DISABLED: (RTSO, NO, NO, NO, NO, NO, NO),
    S.READY_TO_SWITCH_ON: (NO, SO, NO, NO, SOD, SOD, NO),
    S.SWITCHED_ON: (RTSO, NO, OE, NO, SOD, SOD, NO),
    S.OPERATION_ENABLED: (RTSO, SO, NO, SO, SOD, QSA, NO),
    S.QUICK_STOP_ACTIVE: (NO, NO, NO, NO, SOD, NO, NO),
    S.FAULT_REACTION_ACTIVE: (NO, NO, NO, NO, NO, NO, NO),
    S.FAULT: (NO, NO, NO, NO, NO, NO, SOD),
}
EXPECTED = {
    (state, request): row[i] for state, row in ROWS.items() for i, request in enumerate(COLUMNS)
}


def test_the_expected_table_covers_every_pair() -> None:
    assert set(EXPECTED) == set(itertools.product(State, Request))


@pytest.mark.parametrize(("state", "req"), sorted(EXPECTED))
def test_apply_request(state: State, req: Request) -> None:
    assert cia402.apply_request(state, req) == EXPECTED[(state, req)]


def test_transition_table_holds_exactly_the_allowed_pairs() -> None:
    allowed = {pair: nxt for pair, nxt in EXPECTED.items() if nxt is not None}
    assert dict(cia402.TRANSITIONS) == allowed


@pytest.mark.parametrize("state", list(State))
def test_power_stage_only_in_operation_enabled(state: State) -> None:
    assert cia402.power_stage_on(state) is (state is S.OPERATION_ENABLED)


@pytest.mark.parametrize("state", list(State))
def test_fault_entry(state: State) -> None:
    expected = state if state in (S.FAULT, S.FAULT_REACTION_ACTIVE) else S.FAULT_REACTION_ACTIVE
    assert cia402.on_fault(state) is expected
    assert not cia402.power_stage_on(cia402.on_fault(state))


@pytest.mark.parametrize(
    ("state", "after"),
    [
        (S.NOT_READY_TO_SWITCH_ON, SOD),
        (S.QUICK_STOP_ACTIVE, SOD),
        (S.FAULT_REACTION_ACTIVE, S.FAULT),
        (SOD, None),
        (RTSO, None),
        (SO, None),
        (OE, None),
        (S.FAULT, None),
    ],
)
def test_automatic_transitions(state: State, after: State | None) -> None:
    assert cia402.automatic_transition(state) is after


def walk(state: State, target: State) -> list[Request]:
    """The host's handshake: request, let the drive move (automatics included), repeat."""
    requests: list[Request] = []
    for _step in range(10):
        auto = cia402.automatic_transition(state)
        if auto is not None:
            assert next_request_towards(state, target) is None
            state = auto
            continue
        request = next_request_towards(state, target)
        if request is None:
            break
        nxt = cia402.apply_request(state, request)
        assert nxt is not None, f"{request.name} suggested but refused in {state.name}"
        requests.append(request)
        state = nxt
    assert state is target
    return requests


def test_handshake_walk_to_operation_enabled_and_back() -> None:
    assert walk(S.NOT_READY_TO_SWITCH_ON, OE) == [R.SHUTDOWN, R.SWITCH_ON, R.ENABLE_OPERATION]
    assert walk(OE, SOD) == [R.DISABLE_VOLTAGE]
    assert walk(S.FAULT, OE) == [R.FAULT_RESET, R.SHUTDOWN, R.SWITCH_ON, R.ENABLE_OPERATION]
    assert walk(S.FAULT_REACTION_ACTIVE, SOD) == [R.FAULT_RESET]
    assert walk(S.QUICK_STOP_ACTIVE, OE) == [R.SHUTDOWN, R.SWITCH_ON, R.ENABLE_OPERATION]
    assert walk(OE, SO) == [R.DISABLE_OPERATION]
    assert walk(SO, RTSO) == [R.SHUTDOWN]


@pytest.mark.parametrize(
    ("state", "target"),
    [(s, t) for s in State for t in cia402.STEADY_STATES],
)
def test_every_steady_target_is_reachable_from_everywhere(state: State, target: State) -> None:
    requests = walk(state, target)
    assert len(requests) <= 4
    assert (requests == []) is (state is target or cia402.automatic_transition(state) is target)


@pytest.mark.parametrize("target", [S.FAULT, S.FAULT_REACTION_ACTIVE, S.QUICK_STOP_ACTIVE])
def test_transient_targets_are_refused(target: State) -> None:
    with pytest.raises(ValueError, match="target"):
        next_request_towards(SOD, target)


def test_pending_request_is_resent_when_overdue_and_forgotten_on_a_state_change() -> None:
    p = PendingRequest(resend_every=5)
    assert p.due(0) is None
    p.sent(Request.SWITCH_ON, 10)
    assert p.due(14) is None
    assert p.due(15) is Request.SWITCH_ON
    p.clear()
    assert p.due(100) is None
    p.queue(Request.DISABLE_VOLTAGE, 20)
    assert p.due(21) is Request.DISABLE_VOLTAGE  # due with the very next Feedback
