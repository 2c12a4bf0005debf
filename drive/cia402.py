"""The CiA 402 power drive system state machine, as a table: pure functions, no state of its own.

The ECU keeps its state and asks this module what a request, a fault or the passing of a period
does to it; the host asks it which request to send next to walk the handshake. Both sides
therefore agree on the machine by construction.

Decisions where CiA 402 leaves a choice (documented in ``docs/protocol.md``):

- The ECU has no speed loop, so a quick stop cannot ramp the motor down: ``QUICK_STOP`` in
  ``OPERATION_ENABLED`` inhibits the pulses at once (``QUICK_STOP_ACTIVE`` has the power stage
  off) and the state moves on to ``SWITCH_ON_DISABLED`` at the next period, automatically.
- ``ENABLE_OPERATION`` from ``QUICK_STOP_ACTIVE`` (transition 16, optional in 402) is *not*
  supported: the state lasts one period, and re-enabling the pulses straight after a host asked
  to stop would defeat the stop. The host walks the handshake again from ``SWITCH_ON_DISABLED``.
- ``DISABLE_OPERATION`` (402's "disable operation" command) and ``SWITCH_ON`` both take
  ``OPERATION_ENABLED`` to ``SWITCHED_ON``, as the 402 control word does.
- A request that is not in the table for the present state is refused (``apply_request``
  returns None); the ECU ignores it and counts it. Requests are never queued.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from types import MappingProxyType

from can_protocol.values import Request, State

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


# Tie-break among requests that reach a target in the same number of steps: the gentlest
# first (DISABLE_OPERATION before SWITCH_ON, DISABLE_VOLTAGE before QUICK_STOP).
_PREFERENCE: tuple[Request, ...] = (
    Request.FAULT_RESET,
    Request.SHUTDOWN,
    Request.DISABLE_OPERATION,
    Request.SWITCH_ON,
    Request.ENABLE_OPERATION,
    Request.DISABLE_VOLTAGE,
    Request.QUICK_STOP,
)


def _first_steps() -> dict[tuple[State, State], Request]:
    """First request of a shortest request path, for every (state, steady target)."""
    table: dict[tuple[State, State], Request] = {}
    for start in State:
        if start in AUTOMATIC:
            continue  # nothing to request: the automatic transition comes first
        first: dict[State, Request] = {}
        queue: deque[State] = deque([start])
        seen = {start}
        while queue:
            s = queue.popleft()
            for request in _PREFERENCE:
                nxt = TRANSITIONS.get((s, request))
                if nxt is None or nxt in seen or nxt in AUTOMATIC:
                    continue
                seen.add(nxt)
                first[nxt] = first.get(s, request)
                queue.append(nxt)
        for target, request in first.items():
            if target in STEADY_STATES:
                table[(start, target)] = request
    return table


_FIRST_STEP: Mapping[tuple[State, State], Request] = MappingProxyType(_first_steps())


def next_request_towards(state: State, target: State) -> Request | None:
    """The request a host sends next to walk the drive from ``state`` to ``target``.

    Send it, wait until ``Status.state`` changes (repeat it if it does not: a ``Control``
    frame can be lost), then ask again. From ``FAULT`` the walk starts with ``FAULT_RESET``;
    clear the fault's cause first or the drive trips again.

    Parameters
    ----------
    state : State
        The drive's present state, as reported by ``Status``.
    target : State
        One of ``STEADY_STATES``: usually ``OPERATION_ENABLED`` (start) or
        ``SWITCH_ON_DISABLED`` (stop).

    Returns
    -------
    Request or None
        The first request of a shortest path; None when there is nothing to send now: the
        drive is already in ``target``, or in a transient state (``NOT_READY_TO_SWITCH_ON``,
        ``QUICK_STOP_ACTIVE``, ``FAULT_REACTION_ACTIVE``) that moves on by itself.

    Raises
    ------
    ValueError
        If ``target`` is not a steady state.
    """
    if target not in STEADY_STATES:
        raise ValueError(f"target must be one of {sorted(s.name for s in STEADY_STATES)}")
    if state == target:
        return None
    return _FIRST_STEP.get((state, target))


class PendingRequest:
    """The ``Control`` request a host has in flight, and when to send it again.

    A Control frame can be lost, and with Control's max_delta of 1 the frame after a lost one
    is rejected too, so a request whose effect does not show in ``Status`` is repeated. Time is
    counted in Feedback periods ``k``, which keeps lockstep runs deterministic.

    Parameters
    ----------
    resend_every : int
        Periods after which an unanswered request is due again (at least 1).
    """

    def __init__(self, resend_every: int) -> None:
        self.resend_every = max(1, resend_every)
        self.request: Request | None = None
        self._since = 0

    def sent(self, request: Request, k: int) -> None:
        """``request`` went out in period ``k``."""
        self.request = request
        self._since = k

    def queue(self, request: Request, k: int) -> None:
        """Make ``request`` due at once, to go out with the next Feedback after period ``k``."""
        self.request = request
        self._since = k - self.resend_every

    def clear(self) -> None:
        """The ECU's state changed: nothing is in flight any more."""
        self.request = None

    def due(self, k: int) -> Request | None:
        """The request to send again in period ``k``, if one is overdue."""
        if self.request is not None and k - self._since >= self.resend_every:
            return self.request
        return None
