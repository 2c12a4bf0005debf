"""The simulated board's own identification (docs/protocol.md, "Board identification").

The board runs the host's ``drive.commission.StepRunner`` on its own samples and clock: the
same steps and fits, no copy, and no period that waits on the host. ``EcuNode`` hands it the
requests, and each period of an enabled run its sample; it returns the voltage and whether
the bridge is closed over the period after next.
"""

from __future__ import annotations

from collections.abc import Callable

from can_protocol import Frame, IdentifyOp, IdentifyRequest, IdentifyStatus, IdentifyValue
from can_protocol.identify import (
    PARAMETERS,
    RESULTS,
    IdentifyIndex,
    accepts,
    from_bits,
    to_bits,
)
from drive.commission import (
    CommissionConfig,
    CommissionError,
    CommissionLimits,
    Reason,
    StepRunner,
    Stopping,
)
from drive.control import rad_s_to_rpm

STATUS_OF = {
    Reason.STEP: IdentifyStatus.STEP_FAILED,
    Reason.CURRENT: IdentifyStatus.CURRENT_LIMIT,
    Reason.SPEED: IdentifyStatus.SPEED_LIMIT,
    Reason.TIMEOUT: IdentifyStatus.STEP_TIMEOUT,
}
"""A step's reason to stop as the board reports it."""

_ZERO = (0.0, 0.0)


class BoardIdentification:
    """One board's identification: its parameters, the run started, and what it found.

    Parameters
    ----------
    node_id : int
        The board's node id.
    counts_per_rev : int
        The board's encoder resolution.
    T_s : float
        The board's period, s.

    Attributes
    ----------
    running : bool
        Started and the power stage on: every period is the board's (no host answer awaited),
        until the power stage goes off, also after the last step (then with the bridge open).
    u_next : (float, float)
        The voltage for the period after the present one, V (alpha, beta).
    bridge_on : bool
        Whether the bridge is closed over that period (the coast-down opens it).
    """

    def __init__(self, node_id: int, counts_per_rev: int, T_s: float) -> None:
        self._node = node_id
        self._cpr = counts_per_rev
        self._T_s = T_s
        self._params: dict[IdentifyIndex, int] = {}
        self._runner: StepRunner | None = None
        self._status = IdentifyStatus.OK
        self._reported: tuple[int, IdentifyStatus] | None = None
        self.running = False
        self.u_next: tuple[float, float] = _ZERO
        self.bridge_on = True

    @property
    def started(self) -> bool:
        """A START was accepted (the run may be over)."""
        return self._runner is not None

    def on_request(self, msg: IdentifyRequest, power_on: bool) -> IdentifyValue:
        """One request and its answer."""
        op = msg.op
        if op is IdentifyOp.START:
            return IdentifyValue(op, 0, self._start(power_on), 0)
        try:
            index = IdentifyIndex(msg.index)
        except ValueError:
            return IdentifyValue(op, msg.index, IdentifyStatus.UNKNOWN_INDEX, 0)
        if op is IdentifyOp.READ:
            return self._read(index)
        if op is not IdentifyOp.WRITE or index not in PARAMETERS:
            return IdentifyValue(op, index, IdentifyStatus.UNKNOWN_INDEX, 0)
        if power_on or self.running:
            status = IdentifyStatus.LOCKED
        elif not accepts(index, msg.value):
            status = IdentifyStatus.OUT_OF_RANGE
        else:
            self._params[index] = msg.value
            status = IdentifyStatus.OK
        return IdentifyValue(op, index, status, self._params.get(index, 0))

    def _read(self, index: IdentifyIndex) -> IdentifyValue:
        read = IdentifyOp.READ
        if index in PARAMETERS:
            return IdentifyValue(read, index, IdentifyStatus.OK, self._params.get(index, 0))
        runner = self._runner
        if runner is None or runner.result is None:
            return IdentifyValue(read, index, IdentifyStatus.NOT_READY, 0)
        r = runner.result
        values = {
            IdentifyIndex.R_OHM: r.R,
            IdentifyIndex.L_H: r.L,
            IdentifyIndex.PSI_F_WB: r.psi_f,
            IdentifyIndex.J_KGM2: r.J,
            IdentifyIndex.B_NMS: r.B,
            IdentifyIndex.ENCODER_OFFSET_RAD: r.encoder_offset,
            IdentifyIndex.P_MEASURED: r.p_measured,
        }
        assert set(values) == set(RESULTS)
        return IdentifyValue(read, index, IdentifyStatus.OK, to_bits(values[index]))

    def _start(self, power_on: bool) -> IdentifyStatus:
        if power_on or self.running:
            return IdentifyStatus.LOCKED
        if len(self._params) < len(PARAMETERS):
            return IdentifyStatus.NOT_READY
        p = {i: from_bits(raw) for i, raw in self._params.items()}
        limits = CommissionLimits(
            i_max=p[IdentifyIndex.I_MAX],
            speed_max_rpm=rad_s_to_rpm(p[IdentifyIndex.SPEED_MAX]),
            u_max=p[IdentifyIndex.U_MAX],
        )
        config = CommissionConfig(
            pole_pairs=round(p[IdentifyIndex.POLE_PAIRS]),
            counts_per_rev=self._cpr,
            limits=limits,
            node_id=self._node,
            T_s=self._T_s,
        )
        self._runner = StepRunner(config)
        self._status = IdentifyStatus.OK
        self._reported = None
        return IdentifyStatus.OK

    def enabled(self) -> None:
        """The power stage went on: a started run that has not run yet begins."""
        runner = self._runner
        if runner is None or runner.step_index >= 0:
            return
        self.running = True
        self.bridge_on = True
        self.u_next = _ZERO
        runner.begin()

    def disabled(self) -> None:
        """The power stage went off: a run not finished is STOPPED."""
        runner = self._runner
        if self.running and runner is not None and runner.result is None:
            runner.stop()
            if self._status is IdentifyStatus.OK:
                self._status = IdentifyStatus.STOPPED
        self.running = False

    def period(self, k: int, sample: tuple[float, float, int], u_dc: float) -> None:
        """The sample of period ``k`` (phase currents a and b, A; the raw count): the next
        voltage (``u_next``, ``bridge_on``)."""
        runner = self._runner
        assert runner is not None
        i_a, i_b, count = sample
        runner.track(count, 0, k)
        try:
            self.u_next = runner.period(i_a, i_b, u_dc, self.bridge_on)
        except CommissionError as exc:
            self._status = STATUS_OF[exc.reason]
            runner.stop()
        except Stopping:
            pass
        step = runner.step
        self.bridge_on = step is not None and step.power_on
        if step is None:
            self.u_next = _ZERO

    def report(self, encode: Callable[[IdentifyValue], Frame], changed_only: bool) -> list[Frame]:
        """``REPORT`` of a started run: always, or only if it changed since the last one."""
        runner = self._runner
        if runner is None:
            return []
        now = (max(runner.step_index, 0), self._status)
        if changed_only and now == self._reported:
            return []
        self._reported = now
        steps = len(runner.plan)
        return [encode(IdentifyValue(IdentifyOp.REPORT, now[0], now[1], steps))]
