"""The host's side of the CiA 402 handshake: which request to send next, and when to repeat it.

The state machine itself, shared with the ECU, is the protocol's table (``can_protocol.cia402``);
the walk here is computed from that table, so the host asks only for what the ECU accepts.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from types import MappingProxyType

from can_protocol.cia402 import AUTOMATIC, STEADY_STATES, TRANSITIONS
from can_protocol.values import Request, State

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
