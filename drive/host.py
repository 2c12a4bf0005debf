"""The host node: the supervisor and the control loop as a sans-I/O protocol endpoint.

Frames in, frames out; no bus, no clock, no thread. A runner (real-time, on any python-can bus)
or the lockstep scheduler feeds it every frame it receives and calls ``tick`` for time.

What it does, in order:

1. answers every ``Feedback`` with a ``VoltageCommand`` (zero while not running: the ECU
   ignores the voltage while its power stage is off, and in lockstep it advances only on an
   answer), and tracks the encoder angle from the first Feedback on;
2. once it has seen the ECU's ``Status``, walks the CiA 402 states to OPERATION_ENABLED with
   ``Control`` requests, resending a request that does not show up in Status, clearing a fault
   latched from before it started with one FAULT_RESET, and asking for ENABLE_OPERATION only
   after ``pre_roll_s`` of angle tracking, so the speed estimate has converged (flying start);
3. runs the control law for ``duration_s`` of ECU time from the first Feedback after
   OPERATION_ENABLED (scenario time t = 0), sends decimated ``Telemetry*`` frames and a
   ``HostHeartbeat`` every ``heartbeat_period_s``;
4. stops in order: DISABLE_VOLTAGE and zero voltage until the ECU reports SWITCH_ON_DISABLED.

A fault reported by the ECU while running stops the run (the ECU has already switched its
power stage off); the host records it and walks the ECU back to SWITCH_ON_DISABLED.

Robustness (``docs/faults.md``):

- a Feedback that never arrived (a gap in its alive counter, which the host follows itself,
  so a gap that the E2E check rejected one frame over is still counted right) is coasted
  over: ``DriveController.coast`` advances the loops with what the ECU applied (its
  fallback held the last voltage), then the Feedback at hand is handled normally;
- ``tick(now)`` supervises the peer: no accepted Feedback for ``feedback_timeout_s`` of
  ``now``, or no Status for ``status_timeout_s`` of ECU time while Feedback flows (or none at
  all within ``connect_timeout_s``), is ``FEEDBACK_LOST``: recorded in the report, a
  DISABLE_VOLTAGE is sent (the ECU may still hear), and the host is done.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from can_protocol import (
    Control,
    Feedback,
    HostHeartbeat,
    Receiver,
    Status,
    TelemetryCurrent,
    TelemetryObserver,
    TelemetrySpeed,
    TelemetryVoltage,
    Transmitter,
    VoltageCommand,
)
from can_protocol.values import Fault, HostState, Request, State
from drive.cia402 import PendingRequest, apply_request, next_request_towards
from drive.controller import ControllerConfig, ControlOutput, DriveController, Measurement, Scheme
from drive.params import rpm_to_rad_s
from drive.trace import TraceRecorder

Frame = tuple[int, bytes]
"""(arbitration_id, data) of a classic CAN frame."""


@dataclass(frozen=True)
class HostConfig:
    """Supervision settings of the host.

    Parameters
    ----------
    node_id : int
        Node id of the axis (1..15).
    T_s : float
        Sampling period of the ECU, s.
    telemetry_decimation : int
        One set of the four Telemetry frames every this many periods (0 disables telemetry).
    heartbeat_period_s : float
        HostHeartbeat period, s of ECU time.
    pre_roll_s : float
        Angle tracking before ENABLE_OPERATION is requested, s.
    resend_after_s : float
        A Control request not reflected in Status after this long is sent again, s.
    feedback_timeout_s : float
        No accepted Feedback for this long of ``now`` (the runner's clock) is
        ``FEEDBACK_LOST``, s.
    status_timeout_s : float
        No accepted Status for this long of ECU time (counted in Feedback periods, so that a
        lockstep ECU slower than real time is judged fairly) is ``FEEDBACK_LOST``, s.
    connect_timeout_s : float
        Time from the first ``tick`` or frame within which the first Feedback and Status must
        come, s.
    """

    node_id: int = 1
    T_s: float = 1e-4
    telemetry_decimation: int = 10
    heartbeat_period_s: float = 0.01
    pre_roll_s: float = 0.02
    resend_after_s: float = 0.005
    feedback_timeout_s: float = 0.05
    status_timeout_s: float = 0.05
    connect_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("T_s", "feedback_timeout_s", "status_timeout_s", "connect_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value!r}")
        if self.telemetry_decimation < 0:
            raise ValueError("telemetry_decimation must be >= 0")


class CommandRefused(ValueError):
    """A command of ``HostNode``'s command API that the supervisor refuses; one line why."""


@dataclass
class HostReport:
    """What the host saw of a run, for the summary of ``drive run --json``."""

    final_state: State | None = None
    faults: list[str] = field(default_factory=list)
    sent: int = 0
    received: int = 0
    feedback_periods: int = 0
    running_periods: int = 0
    missed_deadlines: int = 0
    coasted_periods: int = 0
    host_fault: str | None = None


class HostNode:
    """One axis of the host: supervisor, control loop and telemetry.

    Parameters
    ----------
    controller : DriveController
        The control law (baseline or improved) with the controller's motor model.
    speed_ref_rpm : callable
        Mechanical speed reference over scenario time, r/min.
    duration_s : float
        How long to run once enabled, s.
    config : HostConfig
        Supervision settings.
    record : bool
        Keep a per-period trace of the controller's signals.
    """

    def __init__(
        self,
        controller: DriveController,
        speed_ref_rpm: Callable[[float], float],
        duration_s: float,
        config: HostConfig | None = None,
        record: bool = True,
    ) -> None:
        self.config = config or HostConfig(T_s=controller.T_s)
        self.controller = controller
        self.speed_ref_rpm = speed_ref_rpm
        self.duration_s = duration_s
        self.tx = Transmitter(self.config.node_id)
        self.rx = Receiver(self.config.node_id, accept=(Feedback, Status))
        self.recorder = TraceRecorder() if record else None
        self.report = HostReport()
        self.state = HostState.HANDSHAKE
        self.ecu_state: State | None = None
        self.ecu_fault = Fault.NONE
        self._k = -1  # ECU period of the last Feedback, counted with the E2E losses
        self._k0 = -1  # period of scenario time zero
        self._tracked = 0
        self._pending = PendingRequest(round(self.config.resend_after_s / self.config.T_s))
        self._reset_sent = False
        self._started = False
        self._heartbeat_every = max(1, round(self.config.heartbeat_period_s / self.config.T_s))
        self._pre_roll = round(self.config.pre_roll_s / self.config.T_s)
        self._is_improved = controller.config.scheme is Scheme.IMPROVED
        self._fb_counter = -1  # alive counter of the last Feedback acted on
        self._t0: float | None = None
        self._fb_at: float | None = None
        self._status_k: int | None = None
        self._status_periods = max(1, round(self.config.status_timeout_s / self.config.T_s))
        self._lost: str | None = None

    @property
    def done(self) -> bool:
        """The run is over and the ECU's power stage is off, or the ECU fell silent."""
        return self._lost is not None or (
            self.state in (HostState.STOPPED, HostState.FAULT)
            and self.ecu_state in (State.SWITCH_ON_DISABLED, State.FAULT, None)
        )

    @property
    def t(self) -> float:
        """Scenario time of the last Feedback, s (negative before the start)."""
        if self._k0 < 0:
            return -1.0
        return (self._k - self._k0) * self.config.T_s

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """Take one received frame; return the frames to send."""
        if self._t0 is None:
            self._t0 = now
        self.report.received += 1
        decoded = self.rx.receive(arbitration_id, data)
        if decoded is None or self._lost is not None:
            return []
        msg = decoded.message
        if isinstance(msg, Feedback):
            self._fb_at = now
            counter = decoded.counter
            # Periods whose Feedback never reached us: from our own last counter, so that a
            # frame the E2E check rejected (two losses in a row) is counted as well.
            gap = 0 if self._fb_counter < 0 else (counter - self._fb_counter - 1) & 0x0F
            self._fb_counter = counter
            self._k += 1 + gap
            if gap:
                self._coast(gap)
            return self._on_feedback(msg, counter)
        assert isinstance(msg, Status)
        self._status_k = self._k
        return self._on_status(msg)

    def abort(self) -> None:
        """Stop now (Ctrl-C, an error): DISABLE_VOLTAGE goes out with the next Feedback."""
        if self.state in (HostState.HANDSHAKE, HostState.RUNNING):
            self.state = HostState.STOPPING
            self._pending.queue(Request.DISABLE_VOLTAGE, self._k)

    def stop_request(self) -> list[Frame]:
        """Stop at once and return a DISABLE_VOLTAGE request to send now, without waiting for
        a Feedback (the bus is failing: one best-effort frame before giving up)."""
        self.abort()
        return [self._send(Control(Request.DISABLE_VOLTAGE))]

    def tick(self, now: float) -> list[Frame]:
        """Time passes: supervise the ECU (see ``HostConfig``'s timeouts).

        Returns
        -------
        list of (int, bytes)
            A DISABLE_VOLTAGE request when the ECU has just been found silent, else nothing.
        """
        if self._t0 is None:
            self._t0 = now
        if self._lost is not None or self.done:
            return []
        cfg = self.config
        if self._fb_at is None:
            if now - self._t0 > cfg.connect_timeout_s:
                return self._peer_lost(f"no Feedback within {cfg.connect_timeout_s:g} s")
        elif now - self._fb_at > cfg.feedback_timeout_s:
            return self._peer_lost(f"no Feedback for {1e3 * (now - self._fb_at):.0f} ms")
        if self._status_k is None:
            if now - self._t0 > cfg.connect_timeout_s:
                return self._peer_lost(f"no Status within {cfg.connect_timeout_s:g} s")
        elif self._k - self._status_k > self._status_periods:
            ms = 1e3 * (self._k - self._status_k) * cfg.T_s
            return self._peer_lost(f"no Status for {ms:.0f} ms of ECU time")
        return []

    def _peer_lost(self, why: str) -> list[Frame]:
        self._lost = why
        self.report.faults.append(Fault.FEEDBACK_LOST.name)
        self.report.host_fault = f"{Fault.FEEDBACK_LOST.name}: {why}"
        self.state = HostState.FAULT
        # The ECU may still hear us (only its transmit path may be gone): ask it to stop.
        return [self._send(Control(Request.DISABLE_VOLTAGE))]

    def _coast(self, gap: int) -> None:
        if self.state is HostState.RUNNING:
            for _ in range(gap):
                self.controller.coast()
            self.report.coasted_periods += gap
        else:
            for _ in range(gap):
                self.controller.estimator.predict()

    # -- supervision -----------------------------------------------------------------------

    def _on_status(self, msg: Status) -> list[Frame]:
        state = State(msg.state)
        changed = state is not self.ecu_state
        self.ecu_state = state
        self.report.final_state = state
        self.report.missed_deadlines = msg.missed_deadlines
        fault = Fault(msg.fault)
        if fault is not Fault.NONE and fault is not self.ecu_fault:
            if self._started or self._reset_sent:
                self.report.faults.append(fault.name)
            self.ecu_fault = fault
        elif fault is Fault.NONE:
            self.ecu_fault = Fault.NONE
        if state in (State.FAULT, State.FAULT_REACTION_ACTIVE) and self.state is HostState.RUNNING:
            self.state = HostState.FAULT
        if not changed:
            return []  # a periodic Status: a request in flight is resent on its own timer
        self._pending.clear()
        return self._request_next()

    def _target(self) -> State | None:
        if self.state is HostState.HANDSHAKE:
            if self._tracked < self._pre_roll and self.ecu_state is State.SWITCHED_ON:
                return None  # wait for the speed estimate before enabling
            return State.OPERATION_ENABLED
        if self.state in (HostState.STOPPING, HostState.FAULT):
            return State.SWITCH_ON_DISABLED
        return None

    def _request_next(self) -> list[Frame]:
        state = self.ecu_state
        if state is None:
            return []
        if state is State.FAULT:
            if self.state is HostState.HANDSHAKE and not self._reset_sent:
                self._reset_sent = True
                self.report.faults.append(f"{self.ecu_fault.name} (latched before start, reset)")
                return self._send_request(Request.FAULT_RESET)
            if self.state is HostState.HANDSHAKE:
                # Latched again after our one reset: the cause persists (a DC link out of
                # range, say). Resetting in a loop would hide it; stop and report.
                self.state = HostState.FAULT
            if self.state is HostState.FAULT:
                return []  # latched: a person decides to reset, not the host
        if self.state is HostState.STOPPING and state is State.SWITCH_ON_DISABLED:
            self.state = HostState.STOPPED
            return []
        target = self._target()
        if target is None or state is target:
            return []
        request = next_request_towards(state, target)
        return [] if request is None else self._send_request(request)

    def _send_request(self, request: Request) -> list[Frame]:
        self._pending.sent(request, self._k)
        return [self._send(Control(request))]

    def _send(self, message: object) -> Frame:
        self.report.sent += 1
        return self.tx.encode(message)  # type: ignore[arg-type]

    # -- control ---------------------------------------------------------------------------

    def _on_feedback(self, fb: Feedback, counter: int) -> list[Frame]:
        self.report.feedback_periods += 1
        meas = Measurement(fb.i_a, fb.i_b, fb.encoder_count)
        out: list[Frame] = []
        running = self.state is HostState.RUNNING
        if self.state is HostState.HANDSHAKE and self.ecu_state is State.OPERATION_ENABLED:
            self.controller.reset(meas)
            self._k0 = self._k
            self._started = True
            self.state = HostState.RUNNING
            running = True
        if running and self.ecu_state is not State.OPERATION_ENABLED:
            running = False
        if running and self.t >= self.duration_s:
            self.state = HostState.STOPPING
            running = False
            out.extend(self._request_next())
        if running:
            t = self.t
            ctrl = self.controller.step(meas, rpm_to_rad_s(self.speed_ref_rpm(t)))
            self.report.running_periods += 1
            out.append(self._send(VoltageCommand(counter, ctrl.u_alpha, ctrl.u_beta)))
            if self.recorder is not None:
                self.recorder.append(t, ctrl)
            dec = self.config.telemetry_decimation
            if dec and (self._k - self._k0) % dec == 0:
                out.extend(self._telemetry(ctrl))
        else:
            self.controller.track(meas)
            self._tracked += 1
            out.append(self._send(VoltageCommand(counter, 0.0, 0.0)))
            if (again := self._pending.due(self._k)) is not None:
                out.extend(self._send_request(again))
            elif self._pending.request is None and self.state is HostState.HANDSHAKE:
                out.extend(self._request_next())
        if self._k % self._heartbeat_every == 0:
            out.append(self._send(HostHeartbeat(self.state)))
        return out

    def _telemetry(self, c: ControlOutput) -> list[Frame]:
        m = self.controller.motor
        # The ESO's f = -(tau_load + B w) / J (eq. 4) gives a load estimate; the PI has none.
        tau_hat = -m.J * c.f_hat - m.B * rpm_to_rad_s(c.speed_rpm) if self._is_improved else 0.0
        return [
            self._send(TelemetrySpeed(c.speed_rpm, c.speed_ref_rpm, c.f_hat)),
            self._send(TelemetryCurrent(c.i_d, c.i_q, c.i_q_ref)),
            self._send(TelemetryVoltage(c.u_d, c.u_q, c.w_c0)),
            self._send(TelemetryObserver(c.g_d_hat, c.g_q_hat, tau_hat)),
        ]

    # -- command API (an operator at a console or a dashboard) ------------------------------
    #
    # Every command changes what the supervisor aims for; the CiA 402 requests go out through
    # the same path as the handshake's (with the next Feedback, resent until Status shows
    # them). A command that is not safe or not valid now raises CommandRefused and changes
    # nothing.

    speed_limit_rpm: float = math.inf
    """Largest speed setpoint ``set_speed_ref_rpm`` accepts, r/min (both directions)."""

    @property
    def enabled(self) -> bool:
        """The host is walking the drive to, or running in, OPERATION_ENABLED."""
        return self.state in (HostState.HANDSHAKE, HostState.RUNNING)

    def _refuse_if_lost(self) -> None:
        if self._lost is not None:
            raise CommandRefused(f"the ECU fell silent ({self._lost}); reset the fault first")

    def request_enable(self) -> None:
        """Walk the drive to OPERATION_ENABLED and run the loops (from a stop, or at once).

        Scenario time starts again at 0 when the drive reports OPERATION_ENABLED.
        """
        self._refuse_if_lost()
        if self.enabled:
            return
        if self.ecu_state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            raise CommandRefused(f"the drive is in {self.ecu_state.name}; reset the fault first")
        self.state = HostState.HANDSHAKE
        self._k0 = -1
        self._pending.clear()

    def request_disable(self) -> None:
        """Switch the power stage off with DISABLE_VOLTAGE and stay stopped."""
        self._stop_with(Request.DISABLE_VOLTAGE)

    def request_quick_stop(self) -> None:
        """QUICK_STOP: the ECU inhibits the pulses at once, then goes to SWITCH_ON_DISABLED."""
        self._stop_with(Request.QUICK_STOP)

    def _stop_with(self, request: Request) -> None:
        if self.state in (HostState.STOPPED, HostState.FAULT) and self._pending.request is None:
            return  # already stopped (or latched): nothing is switching
        state = self.ecu_state
        self.state = HostState.STOPPING
        if state is None:
            self._pending.clear()  # the first Status decides what to send (_request_next)
        elif apply_request(state, request) is not None:
            self._pending.queue(request, self._k)
        elif state is State.SWITCH_ON_DISABLED:
            # Stopped, unless a SHUTDOWN is in flight: then the next Status walks back.
            in_flight = self._pending.request is not None
            self.state = HostState.STOPPING if in_flight else HostState.STOPPED
            self._pending.clear()
        else:
            # A transient state (QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE) moves on by itself;
            # the next Status walks the rest.
            self._pending.clear()

    def request_fault_reset(self) -> None:
        """FAULT_RESET a latched fault (the ECU's or the host's own FEEDBACK_LOST); the host
        then stays stopped until enabled."""
        if self._lost is not None:
            self._lost = None
            self.report.host_fault = None
            self._fb_at = None
            self._status_k = None
            self._t0 = None
            self.state = HostState.STOPPING
            self._pending.queue(Request.FAULT_RESET, self._k)
            return
        if self.ecu_state is not State.FAULT:
            raise CommandRefused(f"no fault latched (the drive is in {self._ecu_state_name})")
        self.state = HostState.STOPPING
        self._pending.queue(Request.FAULT_RESET, self._k)

    @property
    def _ecu_state_name(self) -> str:
        return "no state yet" if self.ecu_state is None else self.ecu_state.name

    def set_speed_ref_rpm(self, speed_rpm: float) -> None:
        """Hold a new mechanical speed reference from now on, r/min.

        Raises
        ------
        CommandRefused
            Not a finite number, or beyond ``speed_limit_rpm``.
        """
        if not math.isfinite(speed_rpm):
            raise CommandRefused(f"speed setpoint must be a finite number, got {speed_rpm!r}")
        if abs(speed_rpm) > self.speed_limit_rpm:
            raise CommandRefused(
                f"speed setpoint {speed_rpm:g} r/min beyond the limit of "
                f"+-{self.speed_limit_rpm:g} r/min"
            )
        value = float(speed_rpm)
        self.speed_ref_rpm = lambda t: value

    def set_controller(self, config: ControllerConfig) -> None:
        """Replace the control law (another preset or tuning); only with the drive stopped.

        The loops' states (observers, integrators) belong to one tuning; swapping them under a
        running motor would step the current reference, so the switch waits for a stop.
        """
        if self.state not in (HostState.STOPPED, HostState.FAULT) or self.ecu_state in (
            State.OPERATION_ENABLED,
            State.QUICK_STOP_ACTIVE,
        ):
            raise CommandRefused("the controller can be changed only with the drive disabled")
        c = self.controller
        self.controller = DriveController(c.motor, c.encoder, c.inverter, config, c.T_s)
        self._is_improved = config.scheme is Scheme.IMPROVED
        self._tracked = 0  # the new speed estimator converges before the next enable

    def set_speed_kp(self, kp: float) -> float:
        """Change the speed loop's bandwidth (ADRC kp of eq. 8, 1/s), also while running.

        kp multiplies only the speed error in eq. 8; the ESO's states do not depend on it, so
        the change is bumpless. It is capped as at start-up (0.15 of the speed estimator's
        bandwidth, ``rate_limited``).

        Returns
        -------
        float
            The kp in force.

        Raises
        ------
        CommandRefused
            The baseline PI is running (its gains are changed with the drive stopped, through
            ``set_controller``), or kp is not a positive number within the cap.
        """
        speed = self.controller.speed
        if not self._is_improved:
            raise CommandRefused("the speed bandwidth is ADRC's kp; the baseline has none")
        cap = 0.15 * self.controller.config.estimator.bandwidth
        if not (math.isfinite(kp) and 0.0 < kp <= cap):
            raise CommandRefused(f"speed kp must lie in (0, {cap:g}] 1/s, got {kp!r}")
        speed.tuning = replace(speed.tuning, kp=float(kp))
        return float(kp)
