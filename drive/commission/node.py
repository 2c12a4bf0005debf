"""The commissioning host node: a sans-I/O protocol endpoint like ``drive.host.node.HostNode``.

Frames in, frames out; no bus, no clock, no thread. It answers every ``Feedback``, walks the
drive to OPERATION_ENABLED with the host's ``Supervisor`` (commissioning's ``SupervisorConfig``:
docs/design.md, "One supervisor"), runs the steps of ``drive.commission.steps`` one after the
other within the limits, and stops in order (DISABLE_VOLTAGE until SWITCH_ON_DISABLED). Any
error, a limit, an ECU fault, silence or ``abort`` (Ctrl-C) takes the same way out: the power
stage off first.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import replace
from types import MappingProxyType

from can_protocol import (
    Feedback,
    Frame,
    IdentifyValue,
    Identity,
    Message,
    Receiver,
    Status,
    Transmitter,
    VoltageCommand,
)
from can_protocol.identify import IDENTIFY_BIT, IdentifyIndex
from can_protocol.values import Fault, HostState, Request, State
from drive.commission.board import BoardRun
from drive.commission.config import CommissionConfig, IdentifyAt
from drive.commission.result import CommissionResult
from drive.commission.runner import StepRunner, Stopping
from drive.commission.steps import CommissionError, StepFactory
from drive.control import rad_s_to_rpm
from drive.host import Command, FaultPolicy, Heard, LossCount, Supervisor, SupervisorConfig

METHODS: Mapping[str, str] = MappingProxyType(
    {
        "R_ohm": "DC injection on the d axis at 4 levels: slope of u(i)",
        "L_h": "5 voltage steps on the d axis: tau = -T_s / ln(1 - di / sum e), L = R tau",
        "psi_f_wb": "back-EMF at constant speed, i_d bias of both signs: (u_q - R i_q) / w_e",
        "J_kgm2": "sinusoidal q voltage at the test speed: amplitudes of angle and i_q",
        "B_nms": "coast-down with the power stage off: LS fit of the angle's decay, J known",
        "encoder_offset_rad": "d-axis alignment at 0 and pi/2 electrical",
        "pole_pairs": "given; checked by 2.25 electrical turns against the encoder",
    }
)
"""How each reported parameter is measured (the report's method column)."""

PRE_ROLL_S = 0.02
"""Encoder tracking before ENABLE_OPERATION, s: the count change over it is the standstill
check (a count span does not depend on where the rotor rests between two counts)."""


class CommissionNode:
    """The commissioning host of one axis.

    Parameters
    ----------
    config : CommissionConfig
        Pole pairs, encoder resolution, limits and timing.
    plan : sequence of (name, factory), optional
        The steps to run; ``steps.default_plan()`` by default.

    Attributes
    ----------
    result : CommissionResult or None
        Set when every step has finished; None again if the ECU faults while switching off.
    error : str or None
        Why the run stopped early or failed (one line), or None.
    stats : CommissionStats
        Extremes seen with the power stage on.
    log : list of str
        One line per finished step (progress for the user).
    """

    def __init__(
        self, config: CommissionConfig, plan: Sequence[tuple[str, StepFactory]] | None = None
    ) -> None:
        self.config = config
        self.runner = StepRunner(config, plan)
        self.plan = self.runner.plan
        self.findings = self.runner.findings
        self.stats = self.runner.stats
        self.log = self.runner.log
        self.tx = Transmitter(config.node_id)
        self.rx = Receiver(config.node_id, accept=(Feedback, Status, Identity, IdentifyValue))
        self.result: CommissionResult | None = None
        self.error: str | None = None
        self.sup = Supervisor(self._supervisor_config(), self._command, self._reset_latched)
        self.u_dc: float | None = None
        self.sent = 0
        self.received = 0
        self._gave_up = False
        self._pre: deque[tuple[int, int]] = deque(maxlen=config.periods(PRE_ROLL_S) + 1)
        # The board's own identification (``IdentifyAt``): decided on its Identity.
        self.board: BoardRun | None = None
        self._decided = config.identify is IdentifyAt.HOST
        # The walk out of HANDSHAKE waits until who identifies is decided, and a board that
        # does has accepted START.
        self.sup.may_start = self._decided

    def _supervisor_config(self) -> SupervisorConfig:
        """The supervisor's settings: any frame shows the ECU alive, within the one long
        ``feedback_timeout_s`` (a lockstep ECU may be slow to start; Status is not supervised on
        its own); lost Feedback as the E2E check counted it; FAULT_RESET as long as the start
        lasts (a fresh fault after the reset fails the run in ``_on_status``)."""
        cfg = self.config
        return SupervisorConfig(
            T_s=cfg.T_s,
            resend_periods=cfg.periods(cfg.resend_after_s),
            heartbeat_periods=cfg.periods(cfg.heartbeat_period_s),
            pre_roll_periods=cfg.periods(PRE_ROLL_S),
            silence_timeout_s=cfg.feedback_timeout_s,
            connect_timeout_s=cfg.feedback_timeout_s,
            status_timeout_periods=None,
            heard=Heard.ANY_FRAME,
            loss_count=LossCount.E2E,
            fault_policy=FaultPolicy.RESET_WHILE_STARTING,
        )

    # -- the node interface ------------------------------------------------------------------

    @property
    def state(self) -> HostState:
        """The node's phase (the supervisor's)."""
        return self.sup.state

    @property
    def ecu_state(self) -> State | None:
        """The drive's state in its last Status, None before the first."""
        return self.sup.ecu_state

    @property
    def done(self) -> bool:
        """Commissioning is over (finished or failed) and the ECU's power stage is off."""
        return self._gave_up or self.sup.stopped

    @property
    def progress(self) -> tuple[int, int, str]:
        """(steps finished, steps in all, what runs now)."""
        total = len(self.plan)
        board = self.board
        if board is not None and self.state is HostState.RUNNING:
            names = [name for name, _ in self.plan] if board.steps == total else []
            at = min(board.step, total)
            return at, total, names[at] + " (board)" if at < len(names) else "the board's results"
        step = self.runner.step
        if step is not None:
            return self.runner.step_index, total, step.title
        if self.state is HostState.HANDSHAKE:
            return 0, total, "switching the power stage on"
        return min(max(self.runner.step_index, 0), total), total, "switching the power stage off"

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """Take one received frame; return the frames to send."""
        self.sup.seen(now)
        self.received += 1
        decoded = self.rx.receive(arbitration_id, data)
        if decoded is None:
            return []
        msg = decoded.message
        if isinstance(msg, Feedback):
            lost = self.sup.on_feedback(decoded.counter, self.rx.last, now)
            return self._on_feedback(msg, decoded.counter, lost)
        if isinstance(msg, Identity):
            self._check_period(msg)
            return self._choose(msg, now)
        if isinstance(msg, IdentifyValue):
            return self._on_board_value(msg, now)
        assert isinstance(msg, Status)
        return self._on_status(msg)

    def _check_period(self, identity: Identity) -> None:
        """Every step is timed in periods of ``T_s``: an ECU at another rate fails the run
        before the power stage is on (it reported HOST_HEARTBEAT_LOST instead: the heartbeats
        were counted in the wrong periods)."""
        T_s = self.config.T_s
        if identity.T_s > 0 and abs(identity.T_s - T_s) > 1e-6:  # the frame's 1 us
            self._fail(
                f"control period: the ECU runs at {1.0 / identity.T_s:.0f} Hz, this"
                f" commissioning at {1.0 / T_s:.0f} Hz: commission at the ECU's rate"
            )

    def _choose(self, identity: Identity, now: float) -> list[Frame]:
        """Who identifies, on the board's first Identity (``config.identify``); the board's
        first request if it does."""
        if self._decided or self.error is not None:
            return []
        self._decided = True
        if not identity.placements & IDENTIFY_BIT:
            self.sup.may_start = True
            if self.config.identify is IdentifyAt.BOARD:
                self._fail(
                    "the board does not identify the motor on its own clock (Identity"
                    " placements bit 3): commission with --identify host"
                )
            return []
        self.board = BoardRun(self.config)
        return [self._send(m) for m in self.board.tick(now)]

    def _on_board_value(self, msg: IdentifyValue, now: float) -> list[Frame]:
        """The board's answer or REPORT: the next request, a failure, or the result."""
        board = self.board
        if board is None or self.done:
            return []
        done_before = min(board.step, len(self.plan))
        out = [self._send(m) for m in board.on_value(msg, now)]
        self.sup.may_start = board.started
        for name, _ in self.plan[done_before : min(board.step, len(self.plan))]:
            self.log.append(f"{name}: done on the board")
        if board.error is not None:
            at = f" in step {board.step}" if self.state is HostState.RUNNING else ""
            self._fail(f"the board's identification stopped{at}: {board.error}")
        elif board.finished and self.state is HostState.RUNNING and self.result is None:
            self.result = self._board_result(board)
            self.sup.state = HostState.STOPPING
            self.sup.queue(Request.DISABLE_VOLTAGE)
        return out

    def _board_result(self, board: BoardRun) -> CommissionResult:
        v = board.values
        cfg = self.config
        return CommissionResult(
            R=v[IdentifyIndex.R_OHM],
            L=v[IdentifyIndex.L_H],
            psi_f=v[IdentifyIndex.PSI_F_WB],
            J=v[IdentifyIndex.J_KGM2],
            B=v[IdentifyIndex.B_NMS],
            encoder_offset=v[IdentifyIndex.ENCODER_OFFSET_RAD],
            pole_pairs=cfg.pole_pairs,
            p_measured=v[IdentifyIndex.P_MEASURED],
            counts_per_rev=cfg.counts_per_rev,
            u_dc=self.u_dc or 0.0,
        )

    def tick(self, now: float) -> list[Frame]:
        """Time passes: a silent ECU for ``feedback_timeout_s`` ends the run as an error; the
        board's request unanswered is sent again."""
        silent = self.sup.silence(now)
        if self.board is not None and silent is None and not self.done:
            return [self._send(m) for m in self.board.tick(now)]
        if self.done or silent is None:
            return []
        self._fail(silent)
        self._gave_up = True
        # Nobody may be listening, but if the ECU is only slow it must switch off.
        return self.sup.send_once(Request.DISABLE_VOLTAGE)

    def abort(self, reason: str = "interrupted") -> list[Frame]:
        """Stop now (Ctrl-C, an error outside); returns the DISABLE_VOLTAGE to send at once.

        Send it right away: an interrupt may have swallowed the answer the ECU waits for, and
        then no next Feedback comes to carry the request. It is resent with the Feedback
        frames that follow until Status shows the power stage off.
        """
        was_on = self.state in (HostState.HANDSHAKE, HostState.RUNNING)
        self._fail(reason)
        if not was_on or self.done:
            return []
        return self.sup.send_request(Request.DISABLE_VOLTAGE)

    # -- supervision -------------------------------------------------------------------------

    def _fail(self, message: str) -> None:
        if self.error is None and self.result is None:
            self.error = message
            self.log.append(f"stopped: {message}")
        if self.state in (HostState.HANDSHAKE, HostState.RUNNING):
            self.sup.state = HostState.FAULT
            self.runner.stop()
            self.sup.queue(Request.DISABLE_VOLTAGE)

    def _on_status(self, msg: Status) -> list[Frame]:
        state = State(msg.state)
        seen = self.sup.on_status(state, Fault(msg.fault))
        self.u_dc = msg.u_dc
        if seen.new_fault is not None and self.state is HostState.STOPPING:
            # Every step finished, but a drive that faults on the way out is not fit to run:
            # the run fails (no result), and the stop ends with the fault latched.
            self.result = None
            self._fail(f"the ECU reports {seen.new_fault.name} while switching off")
        elif seen.new_fault is not None and (
            self.state is HostState.RUNNING or self.sup.reset_sent
        ):
            self._fail(f"the ECU reports {seen.new_fault.name}")
        step = self.runner.step
        opened = state is State.SWITCHED_ON and step is not None and step.OPENS_BRIDGE
        if self.state is HostState.RUNNING and state is not State.OPERATION_ENABLED and not opened:
            self._fail(f"the ECU left OPERATION_ENABLED ({state.name})")
        if not seen.changed:
            return []
        return self.sup.restart_walk()

    def _reset_latched(self, fault: Fault) -> None:
        self.log.append(f"cleared {fault.name}, latched before the start")

    def _command(self, message: Command) -> list[Frame]:
        return [self._send(message)]

    def _send(self, message: Message) -> Frame:
        self.sent += 1
        return self.tx.encode(message)

    # -- the period -------------------------------------------------------------------------

    def _track(self, raw: int, lost: int) -> None:
        count = self.runner.track(raw, lost, self.sup.k)
        self.sup.tracked += 1
        if self.state is HostState.HANDSHAKE:
            self._pre.append((self.sup.k, count))

    def _on_feedback(self, fb: Feedback, counter: int, lost: int) -> list[Frame]:
        self._track(fb.encoder_count, lost)
        out: list[Frame] = []
        u = (0.0, 0.0)
        if self.state is HostState.HANDSHAKE:
            w = self.runner.count_speed(self._pre)
            if (
                self.sup.tracked >= self.sup.config.pre_roll_periods
                and abs(rad_s_to_rpm(w)) > self.config.standstill_rpm
            ):
                self._fail(
                    f"the rotor turns ({rad_s_to_rpm(w):.0f} r/min): commissioning needs it at rest"
                )
            elif self.ecu_state is State.OPERATION_ENABLED:
                self.sup.state = HostState.RUNNING
                if self.board is None:
                    self.runner.begin()
        on_board = self.board is not None and self.state is HostState.RUNNING
        if on_board:
            self._watch_board(fb)
        elif self.state is HostState.RUNNING:
            try:
                u = self._run_step(fb)
            except (CommissionError, Stopping) as exc:
                if isinstance(exc, CommissionError):
                    self._fail(str(exc))
                u = (0.0, 0.0)
        if not on_board:
            # While the board identifies no period waits on an answer; before, one paces a
            # lockstep board.
            out.append(self._send(VoltageCommand(counter, u[0], u[1])))
        out.extend(self._power_request())
        if self.state is not HostState.RUNNING:
            out.extend(self.sup.walk())
        out.extend(self.sup.heartbeat())
        return out

    def _watch_board(self, fb: Feedback) -> None:
        """While the board identifies: its currents and speed against the limits all the same
        (the host's own check; a breach switches the power stage off)."""
        try:
            self.runner.check(fb.i_a, fb.i_b, self.ecu_state is State.OPERATION_ENABLED)
        except CommissionError as exc:
            self._fail(str(exc))

    def _power_request(self) -> list[Frame]:
        """The request that takes the power stage where the running step wants it (the
        coast-down opens the bridge and closes it again), resent like the walk's."""
        step = self.runner.step
        if step is None or self.state is not HostState.RUNNING:
            return []
        if step.power_on is (self.ecu_state is State.OPERATION_ENABLED):
            return []
        request = Request.ENABLE_OPERATION if step.power_on else Request.DISABLE_OPERATION
        pending = self.sup.pending
        if pending.request is request and pending.due(self.sup.k) is None:
            return []
        return self.sup.send_request(request)

    def _run_step(self, fb: Feedback) -> tuple[float, float]:
        powered = self.ecu_state is State.OPERATION_ENABLED
        runner = self.runner
        u = runner.period(fb.i_a, fb.i_b, self.u_dc or 0.0, powered)
        if runner.result is not None and runner.step is None:
            self.result = replace(runner.result, u_dc=self.u_dc or 0.0)
            self.sup.state = HostState.STOPPING
            self.sup.queue(Request.DISABLE_VOLTAGE)
        return u
