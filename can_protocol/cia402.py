"""The CiA 402 power drive system state machine, as a table: pure functions, no state of its own.

The ECU keeps its state and asks this module what a request, a fault or the passing of a period
does to it; a host derives from the same table which request to send next
(``drive.host.cia402``), so both sides agree on the machine by construction. The table, and the
choices where CiA 402 leaves one (a quick stop without a ramp, no re-enable from
QUICK_STOP_ACTIVE, a refused request never queued), are in docs/protocol.md ("State machine").
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from .values import Request, State

INITIAL_STATE = State.NOT_READY_TO_SWITCH_ON
"""State of a drive before its initialisation has finished."""

STEADY_STATES: frozenset[State] = frozenset(
    {
        State.SWITCH_ON_DISABLED,
        State.READY_TO_SWITCH_ON,
        State.SWITCHED_ON,
        State.OPERATION_ENABLED,
    }
)
"""States a host can ask for and stay in (targets of ``next_request_towards``)."""

_S = State
_R = Request

TRANSITIONS: Mapping[tuple[State, Request], State] = MappingProxyType(
    {
        # 402 transition numbers in the comments, for readers holding the standard.
        (_S.SWITCH_ON_DISABLED, _R.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 2
        (_S.READY_TO_SWITCH_ON, _R.SWITCH_ON): _S.SWITCHED_ON,  # 3
        (_S.READY_TO_SWITCH_ON, _R.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 7
        (_S.READY_TO_SWITCH_ON, _R.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 7
        (_S.SWITCHED_ON, _R.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 4
        (_S.SWITCHED_ON, _R.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 6
        (_S.SWITCHED_ON, _R.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 10
        (_S.SWITCHED_ON, _R.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 10
        (_S.OPERATION_ENABLED, _R.DISABLE_OPERATION): _S.SWITCHED_ON,  # 5
        (_S.OPERATION_ENABLED, _R.SWITCH_ON): _S.SWITCHED_ON,  # 5
        (_S.OPERATION_ENABLED, _R.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 8
        (_S.OPERATION_ENABLED, _R.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 9
        (_S.OPERATION_ENABLED, _R.QUICK_STOP): _S.QUICK_STOP_ACTIVE,  # 11
        (_S.QUICK_STOP_ACTIVE, _R.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 12
        (_S.FAULT, _R.FAULT_RESET): _S.SWITCH_ON_DISABLED,  # 15
    }
)
"""Every allowed (state, request) -> next state; a pair not in here is refused."""

AUTOMATIC: Mapping[State, State] = MappingProxyType(
    {
        # Initialisation done (402 transition 1); the ECU takes it when it starts.
        _S.NOT_READY_TO_SWITCH_ON: _S.SWITCH_ON_DISABLED,
        # The pulses went off with the quick stop; one period later the stop is complete (12).
        _S.QUICK_STOP_ACTIVE: _S.SWITCH_ON_DISABLED,
        # The power stage went off with the fault; one period later the reaction is over (14).
        _S.FAULT_REACTION_ACTIVE: _S.FAULT,
    }
)
"""Transitions a drive takes by itself, without a request, at the next period."""


def apply_request(state: State, request: Request) -> State | None:
    """The state a request leads to.

    Parameters
    ----------
    state : State
        Present state.
    request : Request
        The device-control command received.

    Returns
    -------
    State or None
        The next state, or None if the request is not allowed in ``state`` (the caller
        ignores it and counts it; the state does not change).
    """
    return TRANSITIONS.get((state, request))


def automatic_transition(state: State) -> State | None:
    """The state a transient state moves on to by itself at the next period, or None."""
    return AUTOMATIC.get(state)


def on_fault(state: State) -> State:
    """The state a fault leads to: ``FAULT_REACTION_ACTIVE`` from any state (402 transition 13).

    A drive already reacting to a fault, or in ``FAULT``, stays where it is: the first fault
    is the one that is latched and reported.
    """
    if state in (State.FAULT_REACTION_ACTIVE, State.FAULT):
        return state
    return State.FAULT_REACTION_ACTIVE


def power_stage_on(state: State) -> bool:
    """Whether the inverter may switch in ``state``: only in ``OPERATION_ENABLED``."""
    return state is State.OPERATION_ENABLED
