"""The supervisor of one axis: the host's side of the CiA 402 handshake, sans-I/O.

``HostNode`` and ``CommissionNode`` each hold one: it walks the drive towards a target state
one ``Control`` request at a time (resending one that ``Status`` does not show), clears a fault
latched before the start (``FaultPolicy``), sends the ``HostHeartbeat``, counts the ECU's
periods (``LossCount``) and finds a silent ECU (``Heard``). Time is counted in Feedback
periods; only silence is judged on the runner's clock ``now``. Where the two nodes differ, and
why, is docs/design.md ("One supervisor").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

from can_protocol import Control, E2EResult, Frame, HostHeartbeat, Rejection
from can_protocol.cia402 import apply_request, automatic_transition
from can_protocol.errors import InvalidInput
from can_protocol.values import Fault, HostState, Request, State
from drive.host.cia402 import PendingRequest, next_request_towards

_THROUGH = (HostState.STOPPED, HostState.FAULT)
_POWER_OFF = (State.SWITCH_ON_DISABLED, State.FAULT, None)
"""``Supervisor.stopped``: the node's phases that are through, the drive's states with the power
stage off (None: no Status yet), checked with every tick."""

Command = Control | HostHeartbeat
"""What the supervisor sends."""

Send = Callable[[Command], list[Frame]]
"""The node's way out for a command: the frames it put on the bus (none if it held it back)."""


class LossCount(Enum):
    """How Feedback periods that never arrived are counted."""

    ALIVE_COUNTER = "alive_counter"
    """From the supervisor's own account of Feedback's alive counter: a frame that the E2E check
    rejected after a loss (two lost in a row, a step beyond max_delta) is counted as well."""
    E2E = "e2e"
    """As the receiver's E2E check counted them (``E2EResult.lost``): the periods of a gap that
    the check rejected are not counted."""


class Heard(Enum):
    """What shows that the ECU is alive, for ``Supervisor.silence``."""

    FEEDBACK = "feedback"
    """An accepted Feedback."""
    ANY_FRAME = "any_frame"
    """Any frame received, accepted or not."""


class FaultPolicy(Enum):
    """What the walk does with a fault latched in the drive (``Status.state`` FAULT) while it
    starts.

    Under both, a fault latched before the start gets one FAULT_RESET. Past the start the walk
    resets nothing: a fault latched while running or stopping stays latched (a drive in FAULT
    has its power stage off, so a stop ends there, in ``HostState.FAULT``); only a FAULT_RESET
    that the node queues (an operator's fault reset) clears it.
    """

    RESET_ONCE = "reset_once"
    """Latched again after that reset, the cause persists (a DC link out of range, say):
    resetting in a loop would hide it, so the supervisor goes to FAULT and leaves the fault
    latched."""
    RESET_WHILE_STARTING = "reset_while_starting"
    """While the start lasts, FAULT_RESET again each time the fault latches (the node judges a
    fresh fault itself: commissioning fails on one)."""


@dataclass(frozen=True)
class SupervisorConfig:
    """How one supervisor walks, resends and judges; periods are Feedback periods.

    Parameters
    ----------
    T_s : float
        Sampling period of the ECU, s.
    resend_periods : int
        A request not shown in Status after this many periods is sent again (>= 1).
    heartbeat_periods : int
        One HostHeartbeat every this many periods (>= 1).
    pre_roll_periods : int
        Encoder tracking before ENABLE_OPERATION is asked for (>= 0).
    silence_timeout_s : float
        Nothing heard (``heard``) for this long of ``now`` is silence, s.
    connect_timeout_s : float
        Time from the first ``seen`` or ``silence`` within which the ECU must first be heard
        (and, when supervised, its first Status come), s.
    status_timeout_periods : int or None
        No Status for this many periods while Feedback flows is silence; None: Status is not
        supervised.
    heard : Heard
        What shows the ECU alive.
    loss_count : LossCount
        How lost Feedback periods are counted.
    fault_policy : FaultPolicy
        What to do with a fault that latches again.
    """

    T_s: float
    resend_periods: int
    heartbeat_periods: int
    pre_roll_periods: int
    silence_timeout_s: float
    connect_timeout_s: float
    status_timeout_periods: int | None
    heard: Heard
    loss_count: LossCount
    fault_policy: FaultPolicy

    def __post_init__(self) -> None:
        for name in ("T_s", "silence_timeout_s", "connect_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"{name} must be positive, got {value!r}")
        least = {"resend_periods": 1, "heartbeat_periods": 1, "pre_roll_periods": 0}
        if self.status_timeout_periods is not None:
            least["status_timeout_periods"] = 1
        for name, lo in least.items():
            if getattr(self, name) < lo:
                raise InvalidInput(f"{name} must be >= {lo}, got {getattr(self, name)!r}")


class StatusSeen(NamedTuple):
    """What one Status changed (``Supervisor.on_status``)."""

    previous: State | None
    """The drive's state before it."""
    changed: bool
    """The state differs from the previous one (the first Status changes it from None)."""
    unexplained: bool
    """The state moved where no request sent since the last change leads, and neither a fault
    nor a transition the drive takes by itself explains it."""
    new_fault: Fault | None
    """A fault reported now and not in the Status before, or None."""


class Supervisor:
    """The CiA 402 walk, resend, heartbeat, lost-frame count and silence of one axis.

    Parameters
    ----------
    config : SupervisorConfig
        Periods, timeouts and policies.
    send : callable
        Puts a command on the bus; returns the frames it sent (none if it held it back).
    on_reset : callable
        Told the fault it is about to FAULT_RESET because it was latched before the start (for
        the node's log or report).

    Attributes
    ----------
    state : HostState
        The node's phase (shared with the node: see the module's docstring).
    ecu_state : State or None
        The drive's state in the last Status, None before the first.
    ecu_fault : Fault
        The drive's fault in the last Status.
    k : int
        ECU period of the last Feedback, lost periods included; -1 before the first.
    tracked : int
        Periods of encoder tracking so far; the node counts them (for the pre-roll).
    may_start : bool
        The node's own conditions for the start hold (the host: the ECU's identity matches);
        while False the walk out of HANDSHAKE waits.
    reset_sent : bool
        The FAULT_RESET of a fault latched before the start went out.
    pending : PendingRequest
        The request in flight.
    feedback_at, frame_at : float or None
        ``now`` of the last accepted Feedback and of the last frame of any kind.
    """

    def __init__(
        self, config: SupervisorConfig, send: Send, on_reset: Callable[[Fault], None]
    ) -> None:
        self.config = config
        self._send = send
        self._on_reset = on_reset
        self.state = HostState.HANDSHAKE
        self.ecu_state: State | None = None
        self.ecu_fault = Fault.NONE
        self.k = -1
        self.tracked = 0
        self.may_start = True
        self.reset_sent = False
        self.pending = PendingRequest(config.resend_periods)
        self.t0: float | None = None
        """``now`` of the first frame or ``silence`` call (since the last ``forget_peer``)."""
        self.feedback_at: float | None = None
        self.frame_at: float | None = None
        self._status_k: int | None = None
        self._fb_counter = -1  # alive counter of the last Feedback (LossCount.ALIVE_COUNTER)
        # Read with every Feedback (and silence with every tick): looked up once.
        self._own_count = config.loss_count is LossCount.ALIVE_COUNTER
        self._heartbeat_every = config.heartbeat_periods
        self._feedback_heard = config.heard is Heard.FEEDBACK
        self._silence_timeout_s = config.silence_timeout_s
        self._status_timeout_periods = config.status_timeout_periods
        self._requested: set[Request] = set()  # requests sent since the drive's last change

    def retime(self, config: SupervisorConfig) -> None:
        """Count in other periods from now on (a drive placement's Feedback comes every setpoint
        period once the board is configured, every ECU period before); the periods since the
        last Status are counted again in the new ones."""
        if self._status_k is not None:
            since = (self.k - self._status_k) * self.config.T_s / config.T_s
            self._status_k = self.k - math.floor(since)
        self.config = config
        self.pending.resend_every = max(1, config.resend_periods)
        self._heartbeat_every = config.heartbeat_periods
        self._status_timeout_periods = config.status_timeout_periods

    @property
    def stopped(self) -> bool:
        """The node is through (STOPPED or FAULT) and the drive's power stage is off."""
        return self.state in _THROUGH and self.ecu_state in _POWER_OFF

    # -- what the node hears -------------------------------------------------------------

    def seen(self, now: float) -> None:
        """A frame came (any frame, before it is decoded)."""
        if self.t0 is None:
            self.t0 = now
        self.frame_at = now

    def on_feedback(self, counter: int, verdict: E2EResult | Rejection | None, now: float) -> int:
        """An accepted Feedback: advance the period count.

        Parameters
        ----------
        counter : int
            Its alive counter.
        verdict : E2EResult or Rejection or None
            The receiver's E2E verdict on it (``Receiver.last``), for ``LossCount.E2E``.
        now : float
            The runner's clock, s.

        Returns
        -------
        int
            Periods whose Feedback never came before this one.
        """
        self.feedback_at = now
        if self._own_count:
            last = self._fb_counter
            gap = 0 if last < 0 else (counter - last - 1) & 0x0F
            self._fb_counter = counter
        else:
            gap = verdict.lost if isinstance(verdict, E2EResult) else 0
        self.k += 1 + gap
        return gap

    def on_status(self, state: State, fault: Fault) -> StatusSeen:
        """An accepted Status: take the drive's state and fault.

        The node then reacts to what it cares about and, if ``changed``, continues the walk
        with ``restart_walk`` (a periodic Status changes nothing: a request in flight is resent
        on its own timer).
        """
        self._status_k = self.k
        previous = self.ecu_state
        changed = state is not previous
        unexplained = changed and previous is not None and not self._explained(previous, state)
        self.ecu_state = state
        new_fault = None
        if fault is not Fault.NONE and fault is not self.ecu_fault:
            new_fault = self.ecu_fault = fault
        elif fault is Fault.NONE:
            self.ecu_fault = Fault.NONE
        if changed:
            self._requested.clear()
        return StatusSeen(previous, changed, unexplained, new_fault)

    def _explained(self, previous: State, state: State) -> bool:
        if state in (State.FAULT_REACTION_ACTIVE, State.FAULT):
            return True
        if automatic_transition(previous) is state:
            return True
        return any(apply_request(previous, r) is state for r in self._requested)

    # -- the walk ------------------------------------------------------------------------

    def _target(self) -> State | None:
        if self.state is HostState.HANDSHAKE:
            if self.ecu_state is State.SWITCHED_ON and self.tracked < self.config.pre_roll_periods:
                return None  # wait for the speed estimate before enabling
            return State.OPERATION_ENABLED
        if self.state in (HostState.STOPPING, HostState.FAULT):
            return State.SWITCH_ON_DISABLED
        return None

    def request_next(self) -> list[Frame]:
        """Send the next request of the walk towards the target, if there is one to send."""
        state = self.ecu_state
        if state is None or (self.state is HostState.HANDSHAKE and not self.may_start):
            return []
        if state is State.FAULT:
            return self._on_fault()
        if self.state is HostState.STOPPING and state is State.SWITCH_ON_DISABLED:
            self.state = HostState.STOPPED
            return []
        return self._step_from(state)

    def _on_fault(self) -> list[Frame]:
        """The ECU is in FAULT: reset it once while starting, else latch the fault."""
        if self.state is HostState.HANDSHAKE and not self.reset_sent:
            self.reset_sent = True
            self._on_reset(self.ecu_fault)
            return self.send_request(Request.FAULT_RESET)
        # A fault latched while stopping ends the stop: the power stage is off, and the
        # fault stays latched for the operator to see and reset (``queue(FAULT_RESET)``).
        if self.state is HostState.STOPPING or (
            self.state is HostState.HANDSHAKE and self.config.fault_policy is FaultPolicy.RESET_ONCE
        ):
            self.state = HostState.FAULT
        if self.state is not HostState.HANDSHAKE:
            return []  # latched: a person decides to reset, not the host
        return self._step_from(State.FAULT)

    def _step_from(self, state: State) -> list[Frame]:
        """The request that leads from the ECU's ``state`` towards the target, if one does."""
        target = self._target()
        if target is None or state is target:
            return []
        request = next_request_towards(state, target)
        return [] if request is None else self.send_request(request)

    def restart_walk(self) -> list[Frame]:
        """The drive's state changed: nothing is in flight any more; the next request."""
        self.pending.clear()
        return self.request_next()

    def walk(self) -> list[Frame]:
        """With a Feedback while the node is not running: the request that is overdue, or the
        next one when none is in flight."""
        if self.state is HostState.STOPPING and self.ecu_state is State.SWITCH_ON_DISABLED:
            # Stopped, whatever is in flight: a DISABLE_VOLTAGE the drive was already past (a
            # host aborted in its handshake) changes no state, and resent would never end.
            self.pending.clear()
            return self.request_next()
        again = self.pending.due(self.k)
        if again is not None:
            return self.send_request(again)
        if self.pending.request is None:
            return self.request_next()
        return []

    def send_request(self, request: Request) -> list[Frame]:
        """Send ``request`` and count it in flight (if a frame went out)."""
        frames = self.send_once(request)
        if frames:  # else it stays due, and goes out once it can
            self.pending.sent(request, self.k)
        return frames

    def send_once(self, request: Request) -> list[Frame]:
        """Send ``request`` without resending it (a last word to a drive that fell silent)."""
        frames = self._send(Control(request))
        if frames:
            self._requested.add(request)
        return frames

    def queue(self, request: Request) -> None:
        """Make ``request`` due at once: it goes out with the next Feedback (``walk``)."""
        self.pending.queue(request, self.k)

    def heartbeat(self) -> list[Frame]:
        """The HostHeartbeat of this period, if one is due (with each Feedback)."""
        if self.k % self._heartbeat_every:
            return []
        return self._send(HostHeartbeat(self.state))

    # -- silence -------------------------------------------------------------------------

    def silence(self, now: float) -> str | None:
        """Why the ECU counts as silent at ``now`` (one line), or None.

        Not heard for ``silence_timeout_s``, never heard within ``connect_timeout_s``, or (with
        ``status_timeout_periods``) no Status for that many periods of Feedback or none within
        ``connect_timeout_s``.
        """
        if self.t0 is None:
            self.t0 = now
        cfg = self.config
        feedback = self._feedback_heard
        last = self.feedback_at if feedback else self.frame_at
        what = "Feedback" if feedback else "frame from the ECU"
        if last is None:
            if now - self.t0 > cfg.connect_timeout_s:
                return f"no {what} within {cfg.connect_timeout_s:g} s"
        elif now - last > self._silence_timeout_s:
            return f"no {what} for {1e3 * (now - last):.0f} ms"
        periods = self._status_timeout_periods
        if periods is None:
            return None
        status_k = self._status_k
        if status_k is None:
            if now - self.t0 > cfg.connect_timeout_s:
                return f"no Status within {cfg.connect_timeout_s:g} s"
        elif self.k - status_k > periods:
            return f"no Status for {1e3 * (self.k - status_k) * cfg.T_s:.0f} ms of ECU time"
        return None

    def forget_peer(self) -> None:
        """Judge silence afresh, as from the start (after the node reset its loss of the ECU)."""
        self.t0 = self.feedback_at = self.frame_at = self._status_k = None
