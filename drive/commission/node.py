"""The commissioning host node: a sans-I/O protocol endpoint like ``drive.host.node.HostNode``.

Frames in, frames out; no bus, no clock, no thread. It answers every ``Feedback``, walks the
drive to OPERATION_ENABLED with the host's ``Supervisor`` (commissioning's ``SupervisorConfig``:
docs/design.md, "One supervisor"), runs the steps of ``drive.commission.steps`` one after the
other within the limits, and stops in order (DISABLE_VOLTAGE until SWITCH_ON_DISABLED). Any
error, a limit, an ECU fault, silence or ``abort`` (Ctrl-C) takes the same way out: the power
stage off first.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

from can_protocol import (
    Feedback,
    Frame,
    Identity,
    Message,
    Receiver,
    Status,
    Transmitter,
    VoltageCommand,
)
from can_protocol.values import Fault, HostState, Request, State
from drive.commission.config import CommissionConfig, CommissionLimits
from drive.commission.steps import (
    CommissionError,
    Findings,
    PeriodInput,
    Step,
    StepFactory,
    default_plan,
)
from drive.control import (
    SQRT3,
    EncoderParams,
    InverterParams,
    MotorParams,
    RatedLimits,
    SpeedEstimator,
    SpeedEstimatorTuning,
    clarke,
    rad_s_to_rpm,
)
from drive.files import MotorFile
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

SPEED_WINDOW_S = 0.01
"""Longest window of the count-difference speed, s: the speed reported and checked against the
limit besides the tracking estimate (which lags an acceleration by 2 a / w_b)."""

SPEED_WINDOW_COUNTS = 100
"""The window is the time for this many counts at the speed limit (at least two periods, at
most ``SPEED_WINDOW_S``): 1 % resolution near the limit, and short enough to follow the
inertia step's oscillation (the peak of a 10 ms mean of a 50 Hz swing is 36 % short)."""


class _Stopping(Exception):
    """Internal: leave the feedback path and stop (the reason is already recorded)."""


@dataclass(frozen=True)
class CommissionResult:
    """What commissioning found (SI units).

    Attributes
    ----------
    R, L, psi_f, J, B : float
        Phase resistance (ohm), inductance (H), flux linkage (Wb), inertia (kg m^2), viscous
        friction (N m s).
    encoder_offset : float
        Electrical angle of the encoder's zero, rad, in [-pi, pi).
    pole_pairs : int
        The pole pairs given (and confirmed).
    p_measured : float
        Pole pairs seen by the encoder during the rotation check.
    counts_per_rev : int
        Encoder counts of a mechanical turn.
    u_dc : float
        DC link reported in ``Status`` while commissioning, V (0 if never reported).
    notes : mapping of str to float
        Side results: first R, inverter drop, spread of the L steps and of the offsets, test
        speed, steady-state friction.
    """

    R: float
    L: float
    psi_f: float
    J: float
    B: float
    encoder_offset: float
    pole_pairs: int
    p_measured: float
    counts_per_rev: int
    u_dc: float = 0.0
    notes: Mapping[str, float] = field(default_factory=dict)

    def motor_file(self, limits: CommissionLimits | None = None) -> MotorFile:
        """The motor file of docs/design.md for these values (the DC link as the ECU reported
        it; no dead time: commissioning does not measure it). ``limits``, the ones
        commissioning ran under, become the file's ``[limits]``: a run with the file stays
        within what was tried, until the motor's ratings replace them."""
        return MotorFile(
            MotorParams(
                R=self.R,
                L_d=self.L,
                L_q=self.L,
                psi_f=self.psi_f,
                p=self.pole_pairs,
                J=self.J,
                B=self.B,
            ),
            EncoderParams(counts_per_rev=self.counts_per_rev, offset=self.encoder_offset),
            InverterParams(u_dc=self.u_dc) if self.u_dc > 0 else InverterParams(),
            None if limits is None else RatedLimits(limits.i_max, limits.speed_max_rpm),
        )

    def as_dict(self) -> dict[str, float]:
        """The values under the keys of docs/design.md's ``drive commission --json``."""
        return {
            "R_ohm": self.R,
            "L_h": self.L,
            "psi_f_wb": self.psi_f,
            "J_kgm2": self.J,
            "B_nms": self.B,
            "encoder_offset_rad": self.encoder_offset,
        }


@dataclass
class CommissionStats:
    """Extremes the host saw while the power stage was on (for the limit checks).

    Attributes
    ----------
    u_max : float
        Largest voltage vector magnitude commanded, V.
    i_max : float
        Largest measured current vector magnitude, A.
    speed_max_rpm : float
        Largest |speed| estimated, r/min.
    enabled_periods : int
        Periods served with the power stage on.
    """

    u_max: float = 0.0
    i_max: float = 0.0
    speed_max_rpm: float = 0.0
    enabled_periods: int = 0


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
        self.plan = list(plan if plan is not None else default_plan())
        self.tx = Transmitter(config.node_id)
        self.rx = Receiver(config.node_id, accept=(Feedback, Status, Identity))
        self.findings = Findings(config)
        self.result: CommissionResult | None = None
        self.error: str | None = None
        self.stats = CommissionStats()
        self.log: list[str] = []
        self.sup = Supervisor(self._supervisor_config(), self._command, self._reset_latched)
        self.u_dc: float | None = None
        self.sent = 0
        self.received = 0
        self._step: Step | None = None
        self._step_index = -1
        self._gave_up = False
        self._count: int | None = None
        self._raw_count = 0
        self._half = config.counts_per_rev // 2
        self._estimator = SpeedEstimator(
            SpeedEstimatorTuning(bandwidth=config.speed_estimate_bandwidth), config.T_s
        )
        counts_per_s = config.limits.speed_max / (2.0 * math.pi) * config.counts_per_rev
        window_s = min(SPEED_WINDOW_S, max(2 * config.T_s, SPEED_WINDOW_COUNTS / counts_per_s))
        self._window: deque[tuple[int, int]] = deque(maxlen=config.periods(window_s) + 1)
        self._pre: deque[tuple[int, int]] = deque(maxlen=config.periods(PRE_ROLL_S) + 1)
        self._limits = config.limits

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
        if self._step is not None:
            return self._step_index, total, self._step.title
        if self.state is HostState.HANDSHAKE:
            return 0, total, "switching the power stage on"
        return min(max(self._step_index, 0), total), total, "switching the power stage off"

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
            return []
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

    def tick(self, now: float) -> list[Frame]:
        """Time passes: a silent ECU for ``feedback_timeout_s`` ends the run as an error."""
        silent = self.sup.silence(now)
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
            self._step = None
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
        opened = state is State.SWITCHED_ON and self._step is not None and self._step.OPENS_BRIDGE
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
        cpr = self.config.counts_per_rev
        if self._count is None:
            self._count = raw
            theta = 2.0 * math.pi * raw / cpr
            self._estimator.reset(theta)
        else:
            # Shortest way round: the count moves far less than half a turn per period.
            self._count += (raw - self._raw_count + self._half) % cpr - self._half
            for _ in range(lost):
                self._estimator.predict()
            self._estimator.update(2.0 * math.pi * raw / cpr)
        self._raw_count = raw
        self.sup.tracked += 1
        self._window.append((self.sup.k, self._count))
        if self.state is HostState.HANDSHAKE:
            self._pre.append((self.sup.k, self._count))

    def _count_speed(self, record: deque[tuple[int, int]]) -> float:
        """Mean speed over a record of (period, count), rad/s (0 before two entries)."""
        (k0, c0), (k1, c1) = record[0], record[-1]
        if k1 == k0:
            return 0.0
        return (
            2.0 * math.pi * (c1 - c0) / self.config.counts_per_rev / ((k1 - k0) * self.config.T_s)
        )

    def _on_feedback(self, fb: Feedback, counter: int, lost: int) -> list[Frame]:
        self._track(fb.encoder_count, lost)
        out: list[Frame] = []
        u = (0.0, 0.0)
        if self.state is HostState.HANDSHAKE:
            w = self._count_speed(self._pre)
            if (
                self.sup.tracked >= self.sup.config.pre_roll_periods
                and abs(rad_s_to_rpm(w)) > self.config.standstill_rpm
            ):
                self._fail(
                    f"the rotor turns ({rad_s_to_rpm(w):.0f} r/min): commissioning needs it at rest"
                )
            elif self.ecu_state is State.OPERATION_ENABLED:
                self.sup.state = HostState.RUNNING
                self._next_step()
        if self.state is HostState.RUNNING:
            try:
                u = self._run_step(fb)
            except (CommissionError, _Stopping) as exc:
                if isinstance(exc, CommissionError):
                    self._fail(str(exc))
                u = (0.0, 0.0)
        out.append(self._send(VoltageCommand(counter, u[0], u[1])))
        out.extend(self._power_request())
        if self.state is not HostState.RUNNING:
            out.extend(self.sup.walk())
        out.extend(self.sup.heartbeat())
        return out

    def _power_request(self) -> list[Frame]:
        """The request that takes the power stage where the running step wants it (the
        coast-down opens the bridge and closes it again), resent like the walk's."""
        step = self._step
        if step is None or self.state is not HostState.RUNNING:
            return []
        if step.power_on is (self.ecu_state is State.OPERATION_ENABLED):
            return []
        request = Request.ENABLE_OPERATION if step.power_on else Request.DISABLE_OPERATION
        pending = self.sup.pending
        if pending.request is request and pending.due(self.sup.k) is None:
            return []
        return self.sup.send_request(request)

    def _u_lim(self) -> float:
        u_dc = self.u_dc or 0.0
        # The inscribed circle of the hexagon: every direction realisable, so the voltage
        # commanded is the voltage applied, which the identification relies on.
        return min(self._limits.u_max, 0.95 * u_dc / SQRT3)

    def _run_step(self, fb: Feedback) -> tuple[float, float]:
        lim = self._limits
        i_alpha, i_beta = clarke(fb.i_a, fb.i_b)
        i_mag = math.hypot(i_alpha, i_beta)
        w_m = self._estimator.w_m
        w_seen = max(abs(w_m), abs(self._count_speed(self._window)))
        st = self.stats
        powered = self.ecu_state is State.OPERATION_ENABLED
        st.enabled_periods += powered
        st.i_max = max(st.i_max, i_mag)
        st.speed_max_rpm = max(st.speed_max_rpm, abs(rad_s_to_rpm(self._count_speed(self._window))))
        if i_mag > lim.i_max:
            raise CommissionError(f"current {i_mag:.2f} A beyond the limit of {lim.i_max:g} A")
        if w_seen > lim.speed_max:
            raise CommissionError(
                f"speed {rad_s_to_rpm(w_seen):.0f} r/min beyond the limit of {lim.speed_max_rpm:g}"
            )
        step = self._step
        if step is None:
            raise _Stopping
        u_lim = self._u_lim()
        assert self._count is not None
        u_a, u_b = step.update(PeriodInput(i_alpha, i_beta, self._count, w_m, u_lim, powered))
        if step.n > self.config.periods(step.max_s):
            raise CommissionError(f"{step.title}: not finished within {step.max_s:g} s")
        mag = math.hypot(u_a, u_b)
        if not math.isfinite(mag):
            raise CommissionError(f"{step.title}: a command that is not a number")
        if mag > u_lim:
            # Every command is clipped here whatever the step asked: the limit is the node's.
            k = u_lim / mag
            u_a, u_b, mag = u_a * k, u_b * k, u_lim
        st.u_max = max(st.u_max, mag)
        if step.done:
            summary = step.summary()
            self.log.append(f"{step.title}: {summary or 'done'}")
            self._next_step()
        return u_a, u_b

    def _next_step(self) -> None:
        self._step_index += 1
        if self._step_index < len(self.plan):
            _, factory = self.plan[self._step_index]
            self._step = factory(self.findings)
            return
        self._step = None
        self.result = self._build_result()
        self.sup.state = HostState.STOPPING
        self.sup.queue(Request.DISABLE_VOLTAGE)

    def _build_result(self) -> CommissionResult:
        f = self.findings
        cfg = self.config
        return CommissionResult(
            R=f.need("R", f.R),
            L=f.need("L", f.L),
            psi_f=f.need("psi_f", f.psi_f),
            J=f.need("J", f.J),
            B=f.need("B", f.B),
            encoder_offset=f.need("offset", f.offset),
            pole_pairs=cfg.pole_pairs,
            p_measured=f.need("p_measured", f.p_measured),
            counts_per_rev=cfg.counts_per_rev,
            u_dc=self.u_dc or 0.0,
            notes=dict(f.notes),
        )
