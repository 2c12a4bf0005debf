"""The host's side of a board that identifies the motor on its own clock (docs/protocol.md,
"Board identification"): write the limits and pole pairs, read each back, START, follow the
board's REPORT, read the results. Sans-I/O: messages in and out, ``now`` handed in."""

from __future__ import annotations

from collections import deque

from can_protocol import IdentifyOp, IdentifyRequest, IdentifyStatus, IdentifyValue
from can_protocol.identify import RESULTS, IdentifyIndex, from_bits, to_bits
from drive.commission.config import CommissionConfig
from drive.commission.leave import RESEND_S

WHY = {
    IdentifyStatus.STEP_FAILED: "the step's own check failed",
    IdentifyStatus.CURRENT_LIMIT: "a current beyond the current limit",
    IdentifyStatus.SPEED_LIMIT: "a speed beyond the speed limit",
    IdentifyStatus.STEP_TIMEOUT: "the step did not finish in time",
    IdentifyStatus.STOPPED: "the power stage went off",
}
"""What a ``REPORT``'s status says, for the one line of a failed run."""


class BoardRun:
    """One identification by the board, as the host runs it.

    Parameters
    ----------
    config : CommissionConfig
        The limits and pole pairs written to the board.

    Attributes
    ----------
    started : bool
        The board accepted START: the power stage may go on.
    step, steps : int
        The step running (from 0; ``steps`` once done) and the steps in the board's plan, as
        last reported.
    values : dict of IdentifyIndex to float
        The results read so far.
    error : str or None
        Why the run cannot go on (one line).
    """

    def __init__(self, config: CommissionConfig) -> None:
        lim = config.limits
        written = {
            IdentifyIndex.I_MAX: lim.i_max,
            IdentifyIndex.SPEED_MAX: lim.speed_max,
            IdentifyIndex.U_MAX: lim.u_max,
            IdentifyIndex.POLE_PAIRS: float(config.pole_pairs),
        }
        self._queue: deque[IdentifyRequest] = deque(
            IdentifyRequest(IdentifyOp.WRITE, i, to_bits(v)) for i, v in written.items()
        )
        self._queue.append(IdentifyRequest(IdentifyOp.START, 0, 0))
        self._pending: IdentifyRequest | None = None
        self._sent_at = 0.0
        self._reading = False
        self.started = False
        self.step = 0
        self.steps = 0
        self.values: dict[IdentifyIndex, float] = {}
        self.error: str | None = None

    @property
    def finished(self) -> bool:
        """Every result read."""
        return len(self.values) == len(RESULTS)

    def tick(self, now: float) -> list[IdentifyRequest]:
        """The next request, or the pending one again after ``RESEND_S`` without an answer."""
        if self.error is not None:
            return []
        pending = self._pending
        if pending is None and self._queue:
            self._pending = pending = self._queue.popleft()
        elif pending is None or now - self._sent_at <= RESEND_S:
            return []
        self._sent_at = now
        return [pending]

    def on_value(self, msg: IdentifyValue, now: float) -> list[IdentifyRequest]:
        """The board's answer or REPORT; returns the requests to send."""
        if msg.op is IdentifyOp.REPORT:
            self._on_report(msg)
            return self.tick(now)
        pending = self._pending
        if pending is None or msg.op is not pending.op or msg.index != pending.index:
            return []
        self._pending = None
        if msg.status is not IdentifyStatus.OK:
            self.error = f"{pending.op.name} {msg.index}: the board answered {msg.status.name}"
        elif pending.op is IdentifyOp.WRITE and msg.value != pending.value:
            self.error = f"WRITE {msg.index}: the board holds another value"
        elif pending.op is IdentifyOp.START:
            self.started = True
        elif pending.op is IdentifyOp.READ:
            self.values[IdentifyIndex(msg.index)] = from_bits(msg.value)
        return self.tick(now)

    def _on_report(self, msg: IdentifyValue) -> None:
        if not self.started:
            return  # a REPORT of an earlier run, before this one's START was answered
        self.step, self.steps = msg.index, msg.value
        if msg.status is not IdentifyStatus.OK:
            self.error = WHY.get(msg.status, msg.status.name)
        elif self.step >= self.steps and not self._reading:
            self._reading = True
            self._queue.extend(IdentifyRequest(IdentifyOp.READ, i, 0) for i in RESULTS)
