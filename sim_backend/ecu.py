"""The simulated ECU node: the inverter/encoder board's firmware, as a sans-I/O object.

``EcuNode`` implements, on a ``MotorBench``, what docs/protocol.md asks of the real board: the
CiA 402 state machine, the timing contract in lockstep (``EcuConfig.lockstep``, ``deadline``) and
in real time, the announcements, the watchdogs, the limits and the fault reactions, SecOC, a
host leaving, every frame through the codec's ``Transmitter`` and ``Receiver``. It also plays
the bench's dynamometer (``LoadCommand``). It holds no bus, reads no clock and starts no thread:
a runner hands it frames and the time, and puts the frames it returns on a bus.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, replace

from can_protocol import (
    CONFIG_TABLE,
    LAYOUT_OF,
    PLACEMENT_BITS,
    PROTOCOL_VERSION,
    SCHEME_BITS,
    ConfigIndex,
    ConfigRequest,
    ConfigValue,
    Control,
    CurrentScheme,
    CurrentSetpoint,
    Decoded,
    Diagnostics,
    Encoder,
    Fault,
    Feedback,
    Frame,
    FreshnessSync,
    GroupSetpoint,
    HostHeartbeat,
    IdentifyRequest,
    Identity,
    Limits,
    LoadCommand,
    Message,
    Placement,
    Receiver,
    Rejection,
    Request,
    SecuredSetpoint,
    State,
    Status,
    Transmitter,
    VoltageCommand,
    cia402,
    decode,
    frame_id,
    group_slot,
    table_crc,
)
from can_protocol.config import SETPOINT_HOLD_S, SETPOINT_RAMP_S
from can_protocol.e2e import E2EResult, E2EStatus
from can_protocol.errors import InvalidInput
from can_protocol.identify import IDENTIFY_BIT
from can_protocol.secoc import SecOC, is_authenticated
from can_protocol.values import ConfigOp, ConfigStatus
from drive.control import (
    DriveController,
    InverterParams,
    Measurement,
    RatedLimits,
    Setpoint,
    SetpointKind,
    current_loop,
    feedback_every,
    inverse_park,
    rpm_to_rad_s,
    setup_from_table,
)
from sim_backend.bench import MotorBench
from sim_backend.identify import BoardIdentification
from sim_backend.inject import DelayLine, InjectionSpec, Injector, add_counts

TWO_PI = 2.0 * math.pi


LOCKSTEP_TIMEOUT_S = 0.1
"""Lockstep: wall-clock time without an answer after which the ECU advances anyway, s (the
default of ``EcuConfig`` and of ``drive sim --lockstep-timeout``; docs/protocol.md)."""

ANNOUNCED = (Identity, Limits, Encoder)
"""The frames that tell a host who the ECU is and what it supervises, sent together."""


@dataclass(frozen=True)
class EcuConfig:
    """Configuration of the simulated ECU.

    Parameters
    ----------
    node_id : int
        CAN node id, 1..15.
    T_s : float
        Sampling (= PWM) period, s.
    lockstep : bool
        Lockstep (advance on the host's answer) or real-time (advance on the wall clock).
    status_period_s : float
        Period of the cyclic ``Status``, s of ECU time (also sent on every change).
    max_missed_deadlines : int
        Consecutive missed deadlines (power stage on) that trip ``WATCHDOG``; 20 is 2 ms at
        10 kHz.
    watchdog_max_s : float
        Upper bound of that count in time, s: at low rates the count is reduced so that
        ``watchdog_periods * T_s <= watchdog_max_s`` (at least 1 period). See ``docs/faults.md``.
    lockstep_timeout_s : float
        Wall-clock time without an answer after which a lockstep ECU advances anyway
        (``WATCHDOG`` if the power stage is on), s.
    heartbeat_timeout_s : float
        Longest gap between ``HostHeartbeat`` frames, s of ECU time (5 beats at 100 Hz).
    max_consecutive_e2e_errors : int
        Rejected frames in a row (addressed to this node) that trip ``E2E``.
    i_max : float
        Overcurrent limit, A, phase peak (2.4 times the rated 14.3 A of Table 1's motor, within
        the current sensors' +-50 A).
    overspeed_rpm : float
        Overspeed limit, r/min (mechanical). Keep it below the speed at which the line
        back-EMF reaches the DC link (4250 r/min for Table 1 on 540 V): above it the open
        inverter's diodes would conduct, which the open-terminal model does not include.
    u_dc_min, u_dc_max : float
        DC-link under- and overvoltage limits, V.
    encoder_max_jump : int or None
        Largest plausible encoder count change in one period; None derives it from
        ``overspeed_rpm`` with ``encoder_jump_margin`` (see ``max_encoder_jump``).
    encoder_jump_margin : float
        Ratio of the derived implausible jump to the count change at ``overspeed_rpm``.
    hold_speed_while_disabled : bool
        With the power stage off the dynamometer holds the present speed (the angle advances
        at it) instead of applying the load torque.
    hold_until_enabled : bool
        With ``hold_speed_while_disabled``: the dynamometer lets go once the power stage is
        first switched on (it held the speed a flying start begins at); from then on the rotor
        coasts while the power stage is off (a commissioning coast-down slows down).
    placements, schemes : int
        The capability bits ``Identity`` announces (``can_protocol.PLACEMENT_BITS``,
        ``SCHEME_BITS``).
    group_setpoint : bool
        The drive placement also takes its setpoint from its slot of ``GroupSetpoint``
        (announced in ``Encoder.group_setpoint``).
    """

    node_id: int = 1
    T_s: float = 1e-4
    lockstep: bool = True
    status_period_s: float = 0.01
    max_missed_deadlines: int = 20
    watchdog_max_s: float = 0.05
    lockstep_timeout_s: float = LOCKSTEP_TIMEOUT_S
    heartbeat_timeout_s: float = 0.05
    max_consecutive_e2e_errors: int = 10
    i_max: float = 35.0
    overspeed_rpm: float = 4000.0
    u_dc_min: float = 400.0
    u_dc_max: float = 700.0
    encoder_max_jump: int | None = None
    encoder_jump_margin: float = 2.0
    hold_speed_while_disabled: bool = False
    hold_until_enabled: bool = False
    placements: int = (
        PLACEMENT_BITS[Placement.HOST] | PLACEMENT_BITS[Placement.DRIVE] | IDENTIFY_BIT
    )
    schemes: int = SCHEME_BITS[CurrentScheme.BASELINE] | SCHEME_BITS[CurrentScheme.OBSERVER]
    group_setpoint: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.node_id, int) and 1 <= self.node_id <= 15):
            raise InvalidInput(f"node_id must be in 1..15, got {self.node_id!r}")
        positive = (
            "T_s",
            "status_period_s",
            "watchdog_max_s",
            "lockstep_timeout_s",
            "heartbeat_timeout_s",
            "i_max",
            "overspeed_rpm",
            "u_dc_min",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"{name} must be a positive finite number, got {value!r}")
        for name in ("max_missed_deadlines", "max_consecutive_e2e_errors"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise InvalidInput(f"{name} must be an integer >= 1, got {getattr(self, name)!r}")
        if not (math.isfinite(self.u_dc_max) and self.u_dc_max > self.u_dc_min):
            raise InvalidInput(f"u_dc_max must exceed u_dc_min, got {self.u_dc_max!r}")
        if not (math.isfinite(self.encoder_jump_margin) and self.encoder_jump_margin >= 1.0):
            raise InvalidInput(
                f"encoder_jump_margin must be >= 1, got {self.encoder_jump_margin!r}"
            )
        if self.encoder_max_jump is not None and self.encoder_max_jump < 1:
            raise InvalidInput(f"encoder_max_jump must be >= 1, got {self.encoder_max_jump!r}")

    @classmethod
    def sized_for(
        cls, inverter: InverterParams, limits: RatedLimits | None = None, **fields: object
    ) -> EcuConfig:
        """A configuration whose supervision limits suit the motor and drive it simulates.

        The DC-link window is 0.74-1.3 times the nominal ``u_dc`` (400-702 V at 540 V); with
        the motor's ratings, the overcurrent trip is 1.75 times its peak current (35 A for
        Table 1's 20 A) and the overspeed trip 4/3 of its top speed (4000 r/min for 3000).
        Without ratings the defaults stand. ``fields`` override any of these.
        """
        sized: dict[str, object] = {
            "u_dc_min": 0.74 * inverter.u_dc,
            "u_dc_max": 1.3 * inverter.u_dc,
        }
        if limits is not None:
            sized["i_max"] = 1.75 * limits.i_max
            sized["overspeed_rpm"] = limits.speed_max_rpm * 4.0 / 3.0
        sized.update(fields)
        return cls(**sized)  # type: ignore[arg-type]

    @property
    def watchdog_periods(self) -> int:
        """Consecutive missed deadlines that trip ``WATCHDOG``.

        ``min(max_missed_deadlines, floor(watchdog_max_s / T_s))``, at least 1: 20 periods
        (2 ms) at 10 kHz, 20 (20 ms) at 1 kHz, 5 (50 ms) at 100 Hz.
        """
        # The small epsilon keeps 0.05 / 1e-2 from flooring to 4 on binary rounding.
        by_time = math.floor(self.watchdog_max_s / self.T_s + 1e-9)
        return max(1, min(int(self.max_missed_deadlines), by_time))

    def overspeed_counts(self, counts_per_rev: int) -> float:
        """Encoder count change in one period at ``overspeed_rpm``, counts."""
        return rpm_to_rad_s(self.overspeed_rpm) * self.T_s * counts_per_rev / TWO_PI

    def max_encoder_jump(self, counts_per_rev: int) -> int:
        """Largest plausible count change in one period, counts.

        ``encoder_max_jump`` if set, else ``ceil(margin * overspeed_counts) + 1``: 220 counts
        for 4000 r/min, 16384 counts per turn and 100 us. A larger change cannot be motion
        (the drive would have tripped ``OVERSPEED`` first) and is an ``ENCODER`` fault.
        """
        if self.encoder_max_jump is not None:
            return int(self.encoder_max_jump)
        return math.ceil(self.encoder_jump_margin * self.overspeed_counts(counts_per_rev)) + 1


HOST_ENGAGED = frozenset(
    {
        State.READY_TO_SWITCH_ON,
        State.SWITCHED_ON,
        State.OPERATION_ENABLED,
        State.QUICK_STOP_ACTIVE,
    }
)
"""The states a host's requests take the drive into out of ``SWITCH_ON_DISABLED``: a host must be
there (``HOST_HEARTBEAT_LOST``). In the others a silent host has left."""

_HOST_COMMANDS = (
    Control,
    VoltageCommand,
    HostHeartbeat,
    CurrentSetpoint,
    SecuredSetpoint,
    ConfigRequest,
    IdentifyRequest,
)
"""What one host, and only one, sends to this node."""
_ACCEPTED = (*_HOST_COMMANDS, LoadCommand)
_ZERO = (0.0, 0.0)
_TORQUE = SetpointKind.TORQUE
_new_tuple = tuple.__new__


class _DriveLoop:
    """The drive placement's state: the board's current loop, the latest setpoint, the
    timeout and its ramp (docs/protocol.md, "Drive placement")."""

    def __init__(self, controller: DriveController, every: int, timeout_periods: int) -> None:
        self.controller = controller
        self.every = every
        """Periods between two ``Feedback`` frames."""
        self.timeout_periods = timeout_periods
        self.k_t = controller.motor.k_t
        self.tau = 0.0
        """The latest setpoint's torque, k_t i_q_ref + tau_ff, N m."""
        self.a_ff = 0.0
        self.setpoint_k = 0
        """The period of the latest accepted setpoint (or of the enable)."""
        self.ramp_periods = max(1, round(SETPOINT_RAMP_S / controller.T_s))
        self.hold_periods = round(SETPOINT_HOLD_S / controller.T_s)
        self.ramp_left = 0
        """Periods of the ramp and the hold after it still to run."""
        self.ramp_from = 0.0
        self.u_next: tuple[float, float] = _ZERO
        """The voltage computed at this sample, applied from the next boundary."""
        self.meas: Measurement | None = None


class EcuNode:
    """The simulated ECU: frames and time in, frames out.

    Parameters
    ----------
    bench : MotorBench
        The motor, inverter and sensors this ECU drives (and whose dynamometer it commands).
    config : EcuConfig
        Timing, limits and mode.
    secoc : SecOC or None
        The node's key and freshness state: only authenticated commands are acted on.

    Raises
    ------
    InvalidInput
        If the implausible-jump threshold is not below half a turn (a jump is then ambiguous).
    """

    def __init__(
        self, bench: MotorBench, config: EcuConfig = EcuConfig(), secoc: SecOC | None = None
    ) -> None:
        self.bench = bench
        self.config = config
        self.secoc = secoc
        cpr = bench.encoder.params.counts_per_rev
        self._cpr = cpr
        self._half_cpr = cpr // 2
        self._rad_e_per_count = 2.0 * math.pi * bench.motor.p / cpr
        self._max_jump = config.max_encoder_jump(cpr)
        if self._max_jump >= self._half_cpr:
            raise InvalidInput(
                f"encoder jump threshold {self._max_jump} must be below half a turn ({cpr // 2})"
            )
        self._overspeed_counts = config.overspeed_counts(cpr)
        self._status_every = max(1, round(config.status_period_s / config.T_s))
        self._announce_every = self._periods_of(Identity)
        self._diagnostics_every = self._periods_of(Diagnostics)
        # In whole periods: ECU time is k T_s, and an integer test has no rounding edge.
        self._heartbeat_periods = max(1, round(config.heartbeat_timeout_s / config.T_s))
        self._watchdog_periods = config.watchdog_periods
        self._catch_up = self._watchdog_periods + 1
        self._tx = Transmitter(config.node_id)
        self._rx = Receiver(config.node_id, accept=_ACCEPTED)
        node = config.node_id
        self._voltage_id = frame_id(LAYOUT_OF[VoltageCommand].message_type, node)
        # GroupSetpoint: its group's frame (another node field than ours), our slot of it.
        group, self._slot = group_slot(node)
        self._slot_bit = 1 << (self._slot - 1)
        self._group_rx = Receiver(group, accept=(GroupSetpoint,))
        self._group_id = (
            frame_id(LAYOUT_OF[GroupSetpoint].message_type, group) if config.group_setpoint else -1
        )
        # Feedback goes out from its values every period: no message built to be taken apart.
        self._send_feedback = self._tx.sender(Feedback)
        self._lockstep = config.lockstep
        # The last accepted frame of each of the host's commands: what a repeat is compared to.
        self._host_frames: dict[int, bytes] = {
            frame_id(LAYOUT_OF[c].message_type, node): b"" for c in _HOST_COMMANDS
        }
        self._answer_counter = -1  # alive counter of the accepted answer to Feedback k
        self._auth_types = tuple(LAYOUT_OF[c].message_type for c in (Control, HostHeartbeat))
        self._setpoint_type = LAYOUT_OF[SecuredSetpoint].message_type
        self._secured_id = frame_id(self._setpoint_type, node)
        # Per authenticated frame id, its MAC length; with a key, CurrentSetpoint's is 0: never
        # acted on (SecuredSetpoint takes its place).
        self._auth_mac = {
            frame_id(LAYOUT_OF[c].message_type, node): LAYOUT_OF[c].mac_bytes
            for c in (Control, HostHeartbeat, SecuredSetpoint)
        }
        if secoc is not None:
            self._auth_mac[frame_id(LAYOUT_OF[CurrentSetpoint].message_type, node)] = 0
        self._auth_ids = frozenset(self._auth_mac)
        self._syncs_sent = 0

        self._state = cia402.INITIAL_STATE
        self._fault = Fault.NONE
        self._started = False
        self._k = 0
        # A field, not a property: the lockstep reads it four times a period as its clock.
        self.t = 0.0
        """ECU time ``k * T_s``, s (set with ``k``)."""
        self._u_dc = bench.inverter.params.u_dc
        self._tau_load = 0.0
        self._hold_speed = config.hold_speed_while_disabled  # the dynamometer holds the shaft
        # Voltage in force over [t_k, t_(k+1)) and the answer to Feedback k received so far.
        self._u_apply: tuple[float, float] = _ZERO
        self._answer: tuple[float, float] | None = None
        self._last_u_applied: tuple[float, float] | None = None
        self._prev_count: int | None = None
        self._counts_moved = 0  # encoder counts the rotor moved over the last period
        self._anchor = 0.0  # wall clock of ECU time 0 (real time) ...
        self._fb_sent_at = 0.0  # ... and when Feedback k went out (lockstep timeout)
        self._missed = 0
        self._consecutive_missed = 0
        self._late = 0
        self._ignored_requests = 0
        self._e2e_streak = 0
        self._heartbeat_k: int | None = None
        self._host_present = False  # lockstep: a host has answered since the start (or it left)
        self._last_feedback: Frame | None = None  # what a lockstep ECU without a host repeats
        self._last_status_k = 0
        self._sent_status: tuple[State, Fault, bool] | None = None
        # Drive placement (protocol version 3): the configuration table as written since the
        # start, whether its last commit matched, and the current loop it configured.
        self._table: dict[ConfigIndex, int] = {}
        self._configured = False
        self._drive: _DriveLoop | None = None
        # The board's own identification (Identity.placements bit 3), from the first request.
        self._identify: BoardIdentification | None = None

    def _periods_of(self, message: type) -> int:
        """A cyclic frame's DBC cycle time in whole periods (at least 1)."""
        cycle = LAYOUT_OF[message].cycle_time_s
        assert cycle is not None, f"{message.__name__} has no cycle time in the DBC"
        return max(1, round(cycle / self.config.T_s))

    # -- read-only views ------------------------------------------------------------------

    @property
    def state(self) -> State:
        """CiA 402 state."""
        return self._state

    @property
    def fault(self) -> Fault:
        """Latched fault (``Fault.NONE`` when none)."""
        return self._fault

    @property
    def k(self) -> int:
        """Index of the last sampling instant (the last ``Feedback`` sent)."""
        return self._k

    @property
    def sampled_at(self) -> float:
        """Real time: the wall-clock boundary of the present sampling instant t_k, s (the
        schedule's, whenever the runner got there)."""
        return self._anchor + self._k * self.config.T_s

    @property
    def missed_deadlines(self) -> int:
        """Periods entered with the power stage on and no valid answer in time."""
        return self._missed

    @property
    def late_commands(self) -> int:
        """``VoltageCommand`` frames that answered an older ``Feedback`` or came too late."""
        return self._late

    @property
    def ignored_requests(self) -> int:
        """``Control`` requests not allowed in the state they arrived in."""
        return self._ignored_requests

    @property
    def rejected(self) -> dict[str, int]:
        """The receiver's rejection counts (crc, counter, length, unknown_id, value, auth); a
        copy."""
        return dict(self._rx.rejected)

    @property
    def lost_frames(self) -> int:
        """Frames known lost from the gaps of accepted alive counters."""
        return self._rx.lost + self._group_rx.lost

    def identity(self) -> tuple[Identity, Limits, Encoder]:
        """What the ECU announces of itself: protocol, timing, watchdog bounds and limits."""
        cfg = self.config
        return (
            Identity(
                PROTOCOL_VERSION,
                self._watchdog_periods,
                cfg.T_s,
                cfg.heartbeat_timeout_s,
                cfg.placements,
                cfg.schemes,
            ),
            Limits(cfg.i_max, cfg.u_dc_min, cfg.u_dc_max),
            Encoder(self._cpr, cfg.overspeed_rpm, 1 if cfg.group_setpoint else 0),
        )

    def diagnostics(self) -> Diagnostics:
        """The receiver's counters as the ``Diagnostics`` frame carries them (modulo 256)."""
        r = self._rx.rejected
        return Diagnostics(
            rejected_value=r["value"] & 0x0F,
            rejected_crc=r["crc"] & 0xFF,
            rejected_counter=r["counter"] & 0xFF,
            rejected_length=r["length"] & 0xFF,
            foreign=(self._rx.foreign["extended_id"] + self._rx.foreign["unknown_id"]) & 0xFF,
            lost_frames=self.lost_frames & 0xFF,
            late_commands=self._late & 0xFF,
        )

    @property
    def foreign(self) -> dict[str, int]:
        """Frames of other devices seen and never acted on, by kind (``FOREIGN_KEYS``); a copy."""
        return dict(self._rx.foreign)

    @property
    def tau_load(self) -> float:
        """Dynamometer load torque in force, N m."""
        return self._tau_load

    @property
    def power_stage_on(self) -> bool:
        """Whether the inverter switches (only in ``OPERATION_ENABLED``)."""
        return cia402.power_stage_on(self._state)

    @property
    def u_dc(self) -> float:
        """Measured DC-link voltage, V."""
        return self._u_dc

    @property
    def u_ab_cmd(self) -> tuple[float, float]:
        """Voltage (u_alpha, u_beta) in force over the coming period if the stage is on, V."""
        return self._u_apply

    @property
    def u_ab_applied(self) -> tuple[float, float] | None:
        """Voltage really applied over the last period (None: terminals open), V."""
        return self._last_u_applied

    # -- inputs ---------------------------------------------------------------------------

    def set_u_dc(self, u_dc: float) -> None:
        """Set the measured DC-link voltage, V (fault injection); checked at the next sample.

        This is the ECU's measurement; the bench's inverter keeps the DC link it modulates on.
        """
        self._u_dc = float(u_dc)

    def start(self, now: float) -> list[Frame]:
        """Finish initialisation at t_0: sample, and send ``Status`` and ``Feedback`` 0.

        Parameters
        ----------
        now : float
            Wall-clock time, s (the real-time schedule and the lockstep timeout start here).

        Returns
        -------
        list of (int, bytes)
            ``Feedback`` 0 and the first ``Status`` (``SWITCH_ON_DISABLED`` unless a limit
            is already violated).
        """
        if self._started:
            raise RuntimeError("EcuNode.start called twice")
        self._started = True
        self._anchor = now
        self._fb_sent_at = now
        auto = cia402.automatic_transition(self._state)
        if auto is not None:
            self._state = auto
        out: list[Frame] = []
        self._sample_and_send(out)
        if self.secoc is not None:
            for _ in self._auth_types:
                self._send_sync(out)
        self._send_status(out)
        self._announce(out)
        return out

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """Take one frame from the bus.

        Parameters
        ----------
        arbitration_id : int
            The frame's 11-bit identifier.
        data : bytes
            Its payload.
        now : float
            Wall-clock time of reception, s (decides whether a command is in time).

        Returns
        -------
        list of (int, bytes)
            A ``Status`` if the frame changed the state or the fault, else nothing.
        """
        if not self._started:  # tested here: a call spared on every frame
            self._require_started()
        rx = self._rx
        rejections = rx.rejections
        decoded: Decoded | None = None
        if arbitration_id == self._voltage_id:
            # The frame of every period: its values straight from the codec.
            fields = rx.unpack(arbitration_id, data)
            if fields is not None:
                self._e2e_streak = 0
                self._host_frames[arbitration_id] = data
                feedback_counter, u_alpha, u_beta, counter = fields
                return self._on_voltage(feedback_counter, u_alpha, u_beta, counter, now)
        elif arbitration_id == self._group_id:
            return self._on_group(arbitration_id, data)
        elif arbitration_id in self._auth_ids and not self._authentic(arbitration_id, data):
            rx.reject(Rejection.AUTH)
        else:
            decoded = rx.receive(arbitration_id, data)
        if decoded is None:
            if rx.rejections == rejections:
                return []  # other devices' traffic, never acted on: nothing changed
            return self._on_rejected(arbitration_id, data)
        self._e2e_streak = 0
        if arbitration_id in self._host_frames:
            self._host_frames[arbitration_id] = data
        return self._on_message(decoded.message)

    def _on_rejected(self, arbitration_id: int, data: bytes) -> list[Frame]:
        """A frame addressed to this ECU that its receiver rejected; returns the Status to
        send if the state changed (``E2E`` after too many in a row)."""
        last = self._rx.last
        if isinstance(last, E2EResult) and arbitration_id in self._host_frames:
            self._check_second_master(arbitration_id, data, last.status)
        self._e2e_streak += 1
        if self._e2e_streak >= self.config.max_consecutive_e2e_errors:
            self._trip(Fault.E2E)
        return self._status_if_changed()

    def _on_message(self, msg: Message) -> list[Frame]:
        """An accepted command other than VoltageCommand; returns the Status to send if it
        changed the state, and the announcement when a host (re)appears."""
        if isinstance(msg, Control):
            self._on_request(msg.request)
        elif isinstance(msg, HostHeartbeat):
            hb = self._heartbeat_k
            self._heartbeat_k = self._k
            if hb is None or self._k - hb > self._heartbeat_periods:
                # A host (re)appears: tell it at once who we are, not at the next cycle.
                return self._announce(self._status_if_changed())
        elif isinstance(msg, LoadCommand):
            self._tau_load = msg.torque_load
        elif isinstance(msg, CurrentSetpoint):
            self._on_setpoint(msg)
        elif isinstance(msg, SecuredSetpoint):
            self._take_setpoint(msg.i_q_ref, 0.0, 0.0)
        elif isinstance(msg, ConfigRequest):
            out = [self._tx.encode(self._on_config(msg))]
            if msg.op is ConfigOp.COMMIT and self.secoc is not None and self._drive is not None:
                # The host's first SecuredSetpoint must be above what this board accepted.
                self._send_sync(out, self._setpoint_type)
            return [*out, *self._status_if_changed()]
        elif isinstance(msg, IdentifyRequest) and self.config.placements & IDENTIFY_BIT:
            if self._identify is None:
                self._identify = BoardIdentification(
                    self.config.node_id, self._cpr, self.config.T_s
                )
            return [self._tx.encode(self._identify.on_request(msg, self.power_stage_on))]
        return self._status_if_changed()

    def tick(self, now: float) -> list[Frame]:
        """Let time pass: advance to the next sampling instant(s) when due (see module doc).

        Parameters
        ----------
        now : float
            Wall-clock time, s.

        Returns
        -------
        list of (int, bytes)
            For every period advanced, its ``Feedback`` and, when due or changed, a ``Status``;
            empty if no period was due.
        """
        if not self._started:  # tested here: a call spared on every tick
            self._require_started()
        out: list[Frame] = []
        if self._lockstep:
            self._tick_lockstep(now, out)
        else:
            self._tick_realtime(now, out)
        return out

    def power_off(self) -> list[Frame]:
        """The simulator stops (Ctrl-C, SIGTERM, an error, the end of its run): switch the power
        stage off as a local DISABLE_VOLTAGE would (a latched fault stays latched) and return
        the Status that says so, the last frame this node sends.

        Returns
        -------
        list of (int, bytes)
            One ``Status``, sent whether or not the state changed.
        """
        self._require_started()
        if cia402.apply_request(self._state, Request.DISABLE_VOLTAGE) is not None:
            self._on_request(Request.DISABLE_VOLTAGE)
        out: list[Frame] = []
        self._send_status(out)
        return out

    def deadline(self, now: float) -> list[Frame]:
        """Lockstep: the boundary t_(k+1) has passed and no answer will come; advance now.

        The real-time fallback, made deterministic: with the power stage on the period is a
        missed deadline (the last valid voltage is held; ``watchdog_periods`` in a row trip
        ``WATCHDOG``), with it off an open-terminal period. Does nothing in real-time mode,
        where the wall clock decides.

        Returns
        -------
        list of (int, bytes)
            What the advance sends: ``Feedback`` k+1 and, when due or changed, a ``Status``.
        """
        self._require_started()
        out: list[Frame] = []
        if self.config.lockstep:
            self._advance(self._answer, out)
            self._fb_sent_at = now
        return out

    # -- time -----------------------------------------------------------------------------

    def _tick_lockstep(self, now: float, out: list[Frame]) -> None:
        answer = self._answer
        drive = self._drive
        if self._identifying:
            self._advance_identifying(now, out)
            return
        if drive is not None and self._k % drive.every:
            # Drive placement between two Feedback frames: nothing to wait for.
            self._advance_to_feedback(drive, out)
            self._fb_sent_at = now
            return
        if answer is None:
            if now - self._fb_sent_at < self.config.lockstep_timeout_s:
                return
            if not self._host_present:
                # No host: time stands still until one answers, whenever it starts.
                assert self._last_feedback is not None
                out.append(self._last_feedback)
                self._fb_sent_at = now
                return
            if self.power_stage_on:
                if drive is None:  # in the drive placement a late setpoint is SETPOINT_TIMEOUT's
                    self._missed += 1
                    self._trip(Fault.WATCHDOG)
            elif self._state not in HOST_ENGAGED:
                self._host_left()
        if drive is not None:
            self._advance_to_feedback(drive, out)
        else:
            self._advance(answer, out)
        self._fb_sent_at = now

    def _advance_identifying(self, now: float, out: list[Frame]) -> None:
        """Board identification, lockstep: no period waits on an answer, but the board runs at
        most half the heartbeat timeout ahead of the host's last heartbeat, so that its time
        goes at the host's pace (a silent host: one period per lockstep timeout, until
        HOST_HEARTBEAT_LOST)."""
        ahead = self._heartbeat_periods // 2
        hb = self._heartbeat_k
        while self._identifying and hb is not None and self._k - hb < ahead:
            self._advance(None, out)
            self._fb_sent_at = now
        if self._identifying and now - self._fb_sent_at >= self.config.lockstep_timeout_s:
            self._advance(None, out)
            self._fb_sent_at = now

    def _advance_to_feedback(self, drive: _DriveLoop, out: list[Frame]) -> None:
        """Drive placement, lockstep: advance up to the next period that sends Feedback."""
        self._advance_drive(drive, out)
        while self._k % drive.every and self._drive is drive:
            self._advance_drive(drive, out)

    def _tick_realtime(self, now: float, out: list[Frame]) -> None:
        T_s = self.config.T_s
        drive = self._drive
        # In the drive placement no period waits on the host: behind its clock, the simulation
        # catches up as far as the setpoint timeout, the one deadline there is.
        own = drive is not None or self._identifying  # no period waits on the host
        deadline = drive.timeout_periods if drive is not None else self._heartbeat_periods
        limit = max(self._catch_up, deadline) if own else self._catch_up
        n = 0
        while now >= self._anchor + (self._k + 1) * T_s and n < limit:
            # on_frame kept only an answer that arrived before this boundary.
            self._advance(self._answer, out)
            n += 1
        behind = now - (self._anchor + (self._k + 1) * T_s)
        if behind >= 0.0:
            # Too far behind to simulate every period: drop the rest and re-anchor. With the
            # power stage on the catch-up above has already tripped the watchdog in the host
            # placement; in the drive placement the board lost its own real time.
            dropped = math.floor(behind / T_s) + 1
            if self.power_stage_on:
                if not own:
                    self._missed += dropped
                self._trip(Fault.INTERNAL if own else Fault.WATCHDOG)
                self._status_if_changed(out)
            self._anchor += dropped * T_s

    def _step_bench(self, on: bool) -> None:
        """Step the bench over [t_k, t_(k+1)): with the voltage in force (``on``, the power
        stage on) or with open terminals; then at t_(k+1), with no answer yet."""
        T_s = self.config.T_s
        if on:
            self._last_u_applied = self.bench.step(self._u_apply, self._tau_load, T_s)
        else:
            self.bench.step_open(self._tau_load, T_s, self._hold_speed)
            self._last_u_applied = None
        self._k += 1
        self.t = self._k * T_s
        self._answer = None

    def _advance(self, answer: tuple[float, float] | None, out: list[Frame]) -> None:
        """Step the bench over [t_k, t_(k+1)), take ``answer`` (to Feedback k) for the next
        period, sample at t_(k+1) and send Feedback k+1 (and Status when due or changed)."""
        drive = self._drive
        if drive is not None:
            self._advance_drive(drive, out)
            return
        if self._identifying:
            self._advance_identify(out)
            return
        on = cia402.power_stage_on(self._state)
        self._step_bench(on)
        # A transient state has had its period with the power stage off: move on, before any
        # fault found below (which must get its own period of reaction).
        auto = cia402.automatic_transition(self._state)
        if auto is not None:
            self._state = auto
        if answer is not None:
            self._u_apply = answer
            self._consecutive_missed = 0
        elif on:  # OPERATION_ENABLED has no automatic transition: the state is the same
            # Fallback: the last valid voltage held in the rotor frame, i.e. turned by the
            # angle the encoder saw the rotor move over the last period. Held in the stationary
            # frame it would slip against the rotor by w_e T_s a period, and a burst of misses
            # at speed (a stalled host) would drive the currents to OVERCURRENT.
            # inverse_park turns a vector forward by an angle.
            self._u_apply = inverse_park(*self._u_apply, self._counts_moved * self._rad_e_per_count)
            self._missed += 1
            self._consecutive_missed += 1
            if self._consecutive_missed >= self._watchdog_periods:
                self._trip(Fault.WATCHDOG)
        self._check_heartbeat()
        self._sample_and_send(out)
        self._send_cyclic(out)

    def _advance_drive(self, drive: _DriveLoop, out: list[Frame]) -> None:
        """Drive placement: step the bench over [t_k, t_(k+1)) with the voltage the board
        computed at t_k, sample at t_(k+1), compute the next voltage from the latest setpoint,
        and send Feedback every ``drive.every`` periods (and Status when due or changed)."""
        on = self._state is State.OPERATION_ENABLED or drive.ramp_left > 0
        self._step_bench(on)
        if not drive.ramp_left:  # FAULT_REACTION_ACTIVE lasts as long as its ramp
            auto = cia402.automatic_transition(self._state)
            if auto is not None:
                self._state = auto
        self._u_apply = drive.u_next if on else _ZERO
        self._check_heartbeat()
        if (
            self._state is State.OPERATION_ENABLED
            and self._k - drive.setpoint_k > drive.timeout_periods
        ):
            self._setpoint_timeout(drive)
        meas = _new_tuple(Measurement, self._sample())
        drive.meas = meas
        ctrl = drive.controller
        if self._state is State.OPERATION_ENABLED or drive.ramp_left:
            tau = drive.tau
            if drive.ramp_left:
                drive.ramp_left -= 1
                ramp_left = drive.ramp_left - drive.hold_periods
                tau = drive.ramp_from * ramp_left / drive.ramp_periods if ramp_left > 0 else 0.0
            u = ctrl.step(meas, _new_tuple(Setpoint, (_TORQUE, 0.0, tau, 0.0, drive.a_ff)))
            drive.u_next = (u.u_alpha, u.u_beta)
            if not drive.ramp_left and self._state is not State.OPERATION_ENABLED:
                drive.u_next = _ZERO  # the ramp is over: the power stage goes off
        else:
            ctrl.track(meas)
            drive.u_next = _ZERO
        if self._k % drive.every == 0:
            frame = self._last_feedback = self._send_feedback(*meas)
            out.append(frame)
        self._send_cyclic(out)

    @property
    def _identifying(self) -> bool:
        ident = self._identify
        return ident is not None and ident.running

    def _advance_identify(self, out: list[Frame]) -> None:
        """The board's own identification: step the bench over [t_k, t_(k+1)) with the voltage
        it computed at t_k (or the bridge open), sample at t_(k+1), compute the next."""
        ident = self._identify
        assert ident is not None
        on = ident.bridge_on
        self._step_bench(on)
        self._u_apply = ident.u_next if on else _ZERO
        self._check_heartbeat()
        sample = self._sample()
        if ident.running:  # a fault or a lost host ends it (``_trip``)
            ident.period(self._k, sample, self._u_dc)
            out.extend(ident.report(self._tx.encode, changed_only=True))
        self._last_feedback = self._send_feedback(*sample)
        out.append(self._last_feedback)
        self._send_cyclic(out)

    def _setpoint_timeout(self, drive: _DriveLoop) -> None:
        """No setpoint in time: latch ``SETPOINT_TIMEOUT`` and ramp the current down, the
        power stage on, before it goes off (docs/protocol.md, "Setpoints and their timeout")."""
        u = self._u_apply
        self._trip(Fault.SETPOINT_TIMEOUT)
        if self._fault is Fault.SETPOINT_TIMEOUT:
            self._u_apply = u
            drive.ramp_left = drive.ramp_periods + drive.hold_periods
            drive.ramp_from = drive.tau

    def _check_heartbeat(self) -> None:
        hb = self._heartbeat_k
        if hb is not None and self._k - hb > self._heartbeat_periods:
            if self._state in HOST_ENGAGED:
                self._trip(Fault.HOST_HEARTBEAT_LOST)
            else:
                self._host_left()

    def _send_cyclic(self, out: list[Frame]) -> None:
        """Status when due or changed, Diagnostics and the announcement when due."""
        if self._k - self._last_status_k >= self._status_every:
            if self.secoc is not None:
                self._send_sync(out)
            self._send_status(out)
            if self._identify is not None:
                out.extend(self._identify.report(self._tx.encode, changed_only=False))
        else:
            self._status_if_changed(out)
        if self._k % self._diagnostics_every == 0:
            out.append(self._tx.encode(self.diagnostics()))
        if self._k % self._announce_every == 0:
            self._announce(out)

    def _sample_and_send(self, out: list[Frame]) -> None:
        frame = self._last_feedback = self._send_feedback(*self._sample())
        out.append(frame)

    def _sample(self) -> tuple[float, float, int]:
        """Sample at t_k and check the limits: the phase currents and the encoder count."""
        # The faults of one sample in the protocol's priority (docs/protocol.md, Supervision):
        # OVERCURRENT, OVER/UNDERVOLTAGE, ENCODER, OVERSPEED, after the WATCHDOG and
        # HOST_HEARTBEAT_LOST of the period (``_advance``); ``_trip`` latches the first.
        sample = self.bench.sample()
        i_a, i_b, count = sample
        cfg = self.config
        i_max = cfg.i_max
        if abs(i_a) > i_max or abs(i_b) > i_max or abs(i_a + i_b) > i_max:
            self._trip(Fault.OVERCURRENT)
        u_dc = self._u_dc
        if u_dc > cfg.u_dc_max:
            self._trip(Fault.OVERVOLTAGE)
        elif u_dc < cfg.u_dc_min:
            self._trip(Fault.UNDERVOLTAGE)
        prev = self._prev_count
        if prev is not None:
            # Shortest signed difference on the circle of one turn.
            signed = (count - prev + self._half_cpr) % self._cpr - self._half_cpr
            delta = abs(signed)
            if delta > self._max_jump:
                self._trip(Fault.ENCODER)
            elif delta > self._overspeed_counts:
                self._trip(Fault.OVERSPEED)
            else:
                self._counts_moved = signed
        self._prev_count = count
        return sample

    # -- frames ---------------------------------------------------------------------------

    def _on_voltage(
        self, feedback_counter: int, u_alpha: float, u_beta: float, counter: int, now: float
    ) -> list[Frame]:
        """A ``VoltageCommand`` (its fields and alive counter) received at ``now``; returns the
        Status to send (only the trip below changes the state)."""
        k = self._k
        if feedback_counter != self._feedback_counter():
            self._late += 1  # answers an older Feedback
            return []
        if not self._lockstep and now >= self._anchor + (k + 1) * self.config.T_s:
            self._late += 1  # right Feedback, but after the boundary that needed it
            return []
        if self._answer is not None and counter != self._answer_counter:
            # One host answers each Feedback once: this answer comes from another sender.
            self._trip(Fault.SECOND_MASTER)
            return self._status_if_changed()
        self._answer = (u_alpha, u_beta)
        self._answer_counter = counter
        self._host_present = True
        return []

    def _feedback_counter(self) -> int:
        """The alive counter of the latest Feedback sent, which an answer names: k mod 16 while
        one goes out every period (from 0), not once a drive placement sent every Nth only."""
        latest = self._last_feedback
        return self._k % 16 if latest is None else latest[1][1] & 0x0F

    def _host_left(self) -> None:
        """The host has left (silent with nothing engaged): forget it, so that the next host's
        first frames synchronise the alive counters and its first heartbeat announces us."""
        self._heartbeat_k = None
        self._host_present = False
        # Its configuration left with it: the next host finds the host placement, which a
        # version-2 host knows alone, and configures the drive placement again if it wants it.
        self._configured = False
        self._drive = None
        self._identify = None
        if ConfigIndex.PLACEMENT in self._table:
            self._table[ConfigIndex.PLACEMENT] = int(Placement.HOST)
        self._rx.reset()
        self._group_rx.reset()
        for fid in self._host_frames:
            self._host_frames[fid] = b""
        self._answer_counter = -1

    def _authentic(self, fid: int, data: bytes) -> bool:
        """SecOC before E2E's counter: whether a command with a correct CRC may go on to the
        receiver. A frame that fails the CRC goes on too, to be counted as such."""
        if not isinstance(decode(fid, data), Decoded):
            return True
        flagged = is_authenticated(data)
        if self.secoc is None:
            # Without a key its MAC cannot be checked: rejected (``auth``), and no reason to
            # stop, since any node on the bus can send such a frame (docs/protocol.md). A
            # SecuredSetpoint is sent only with a key: never acted on without one.
            return not flagged and fid != self._secured_id
        mac_bytes = self._auth_mac[fid]
        return flagged and mac_bytes > 0 and self.secoc.verify(fid, data, mac_bytes)

    def _check_second_master(self, fid: int, data: bytes, status: E2EStatus) -> None:
        """A host command with a correct CRC was rejected on its alive counter: was it sent
        by a second master?"""
        if status is E2EStatus.REPEATED:
            # The same counter, other content. Only with the power stage on, under one host's
            # command: a host that (re)starts with it off begins its counters anew.
            if self.power_stage_on and data != self._host_frames[fid]:
                self._trip(Fault.SECOND_MASTER)
            return
        if fid != self._voltage_id or self._answer is None:
            return
        decoded = decode(fid, data)
        # Out of sequence and answering the Feedback that already has its answer.
        if (
            isinstance(decoded, Decoded)
            and isinstance(decoded.message, VoltageCommand)
            and decoded.message.feedback_counter == self._feedback_counter()
        ):
            self._trip(Fault.SECOND_MASTER)

    def _on_request(self, request: Request) -> None:
        nxt = cia402.apply_request(self._state, request)
        if nxt is None or (nxt is State.OPERATION_ENABLED and not self._may_enable()):
            self._ignored_requests += 1
            return
        was_on = self.power_stage_on
        self._state = nxt
        if request is Request.FAULT_RESET:
            self._fault = Fault.NONE
        drive = self._drive
        if self.power_stage_on and not was_on:
            self._consecutive_missed = 0
            if self.config.hold_until_enabled:
                self._hold_speed = False
            if drive is not None:
                self._enable_drive(drive)
            elif self._identify is not None:
                self._identify.enabled()
        elif was_on and not self.power_stage_on:
            self._u_apply = _ZERO
            if drive is not None:
                drive.u_next = _ZERO
            if self._identify is not None:
                self._identify.disabled()

    def _may_enable(self) -> bool:
        """Drive placement written: only once a matching commit configured it."""
        return self._configured or self._table.get(ConfigIndex.PLACEMENT) != Placement.DRIVE

    def _enable_drive(self, drive: _DriveLoop) -> None:
        """The power stage goes on in the drive placement: the current loop starts on the
        present sample at the present speed estimate, from no torque, the timeout from now."""
        if drive.meas is not None:
            drive.controller.reset(drive.meas)
        drive.tau = 0.0
        drive.a_ff = 0.0
        drive.setpoint_k = self._k
        drive.u_next = _ZERO

    def _on_group(self, fid: int, data: bytes) -> list[Frame]:
        """A ``GroupSetpoint``: this node's slot, if the frame carries one, as a
        ``CurrentSetpoint`` of no feedforward (docs/protocol.md, "Group setpoint"). Its
        rejections count with the other frames'; a slot beyond the overcurrent trip (not
        counted: the frame is valid) and any slot while SecOC is on (``auth``: the frame
        carries no MAC) are not acted on."""
        fields = self._group_rx.unpack(fid, data)
        rx = self._rx
        if fields is None:
            last = self._group_rx.last
            rx.reject(last if isinstance(last, Rejection) else Rejection.COUNTER)
            return self._on_rejected(fid, data)
        self._e2e_streak = 0
        if self.secoc is not None:
            rx.reject(Rejection.AUTH)
        elif fields[0] & self._slot_bit and abs(fields[self._slot]) <= self.config.i_max:
            self._take_setpoint(fields[self._slot], 0.0, 0.0)
        return self._status_if_changed()

    def _on_setpoint(self, msg: CurrentSetpoint) -> None:
        """A ``CurrentSetpoint``: the latest, for the next sample on (drive placement only)."""
        self._take_setpoint(msg.i_q_ref, msg.tau_ff, msg.a_ff)

    def _take_setpoint(self, i_q_ref: float, tau_ff: float, a_ff: float) -> None:
        """The latest setpoint, for the next sample on (drive placement only)."""
        drive = self._drive
        if drive is None:
            return  # host placement: not acted on
        drive.tau = drive.k_t * i_q_ref + tau_ff
        drive.a_ff = a_ff
        drive.setpoint_k = self._k
        self._answer = _ZERO  # lockstep: the answer to the latest Feedback
        self._host_present = True

    def _on_config(self, msg: ConfigRequest) -> ConfigValue:
        """One request of the configuration exchange and its answer."""
        op = msg.op
        if op is ConfigOp.COMMIT:
            return self._commit(msg.value)
        try:
            index = ConfigIndex(msg.index)
        except ValueError:
            return ConfigValue(op, msg.index, ConfigStatus.UNKNOWN_INDEX, 0)
        if op is ConfigOp.READ:
            return ConfigValue(op, index, ConfigStatus.OK, self._table.get(index, 0))
        status = self._check_write(index, msg.value)
        if status is ConfigStatus.OK:
            self._table[index] = msg.value
            self._configured = False
            self._drive = None
        return ConfigValue(op, index, status, self._table.get(index, 0))

    def _check_write(self, index: ConfigIndex, raw: int) -> ConfigStatus:
        if self.power_stage_on or (self._drive is not None and self._drive.ramp_left):
            return ConfigStatus.LOCKED
        if not CONFIG_TABLE[index].accepts(raw):
            return ConfigStatus.OUT_OF_RANGE
        cfg = self.config
        if index is ConfigIndex.PLACEMENT and not cfg.placements & PLACEMENT_BITS[Placement(raw)]:
            return ConfigStatus.UNSUPPORTED
        if index is ConfigIndex.SCHEME and not cfg.schemes & SCHEME_BITS[CurrentScheme(raw)]:
            return ConfigStatus.UNSUPPORTED
        if index is ConfigIndex.SETPOINT_PERIOD:
            period = CONFIG_TABLE[index].value(raw)
            if period is None or feedback_every(period, cfg.T_s) is None:
                return ConfigStatus.OUT_OF_RANGE
        return ConfigStatus.OK

    def _commit(self, crc: int) -> ConfigValue:
        """``COMMIT``: configure the board if the host's CRC-32 matches its table's."""
        commit = ConfigOp.COMMIT
        if self.power_stage_on or (self._drive is not None and self._drive.ramp_left):
            return ConfigValue(commit, 0, ConfigStatus.LOCKED, 0)
        if len(self._table) < len(ConfigIndex):
            return ConfigValue(commit, 0, ConfigStatus.INCOMPLETE, 0)
        own = table_crc(self._table)
        if own != crc:
            self._configured = False
            self._drive = None
            return ConfigValue(commit, 0, ConfigStatus.MISMATCH, own)
        setup = setup_from_table(self._table)
        self._configured = True
        self._drive = None
        if setup.placement is Placement.DRIVE:
            T_s = self.config.T_s
            # The board's own gate driver: its firmware knows the dead time it sets.
            inverter = InverterParams(self._u_dc, self.bench.inverter.params.t_dead)
            ctrl = current_loop(setup, self._cpr, inverter, T_s)
            every = feedback_every(setup.setpoint_period_s, T_s)
            assert every is not None  # checked on WRITE
            timeout = max(1, round(setup.setpoint_timeout_s / T_s))
            self._drive = _DriveLoop(ctrl, every, timeout)
        return ConfigValue(commit, 0, ConfigStatus.OK, own)

    def _trip(self, fault: Fault) -> None:
        drive = self._drive
        if drive is not None and drive.ramp_left:
            # Another fault during SETPOINT_TIMEOUT's ramp: the power stage goes off at once.
            drive.ramp_left = 0
            drive.u_next = _ZERO
            self._u_apply = _ZERO
        if self._fault is not Fault.NONE:
            return  # the first fault stays latched
        self._fault = fault
        self._state = cia402.on_fault(self._state)
        # Never resume with a voltage from before the fault.
        self._u_apply = _ZERO
        if self._identify is not None:
            self._identify.disabled()

    def _send_sync(self, out: list[Frame], message_type: int | None = None) -> None:
        """One FreshnessSync: of ``message_type``, else the authenticated messages in turn
        (``SecuredSetpoint`` among them in the drive placement)."""
        assert self.secoc is not None
        if message_type is None:
            types = self._auth_types
            if self._drive is not None:
                types = (*types, self._setpoint_type)
            message_type = types[self._syncs_sent % len(types)]
            self._syncs_sent += 1
        fid = frame_id(message_type, self.config.node_id)
        fv = self.secoc.accepted.get(fid, 0)
        out.append(self._tx.encode(FreshnessSync(message_type, fv)))

    def _send_status(self, out: list[Frame]) -> None:
        st = (self._state, self._fault, self._configured)
        auth = 0 if self.secoc is None else 1
        out.append(
            self._tx.encode(Status(st[0], st[1], self._u_dc, self._missed, auth, int(st[2])))
        )
        self._sent_status = st
        self._last_status_k = self._k

    def _announce(self, out: list[Frame]) -> list[Frame]:
        out.extend(self._tx.encode(m) for m in self.identity())
        return out

    def _status_if_changed(self, out: list[Frame] | None = None) -> list[Frame]:
        if out is None:
            out = []
        # ``configured`` too: a host waits on it before it enables (docs/protocol.md).
        if self._sent_status != (self._state, self._fault, self._configured):
            self._send_status(out)
        return out

    def _require_started(self) -> None:
        if not self._started:
            raise RuntimeError("EcuNode.start must be called first")


_INJECTED_RX = (Control, VoltageCommand, HostHeartbeat, CurrentSetpoint, ConfigRequest)
"""Frames the injector's receive side acts on: what the ECU consumes from its host. The
bench's ``LoadCommand`` is test equipment, not the device under test, and passes untouched;
other traffic (telemetry, other nodes) is ignored by the ECU whatever happens to it."""


class InjectedEcu:
    """An ``EcuNode`` behind fault injection in both directions; a node like the ECU itself.

    Frames the ECU sends go through one ``Injector`` (stream 1), frames it receives from its
    host through another (stream 2, without ``stall_after_s``: a silent node still listens),
    and ``encoder_glitch`` adds, with that probability per period, a quarter-turn jump to the
    next encoder reading (an implausible jump: the ECU trips ``ENCODER``).

    Time of the injectors, s since ``start``:

    Lockstep
        ECU time. A frame crosses at the sampling instant t_k of the period it is in (a frame
        from the host: when the host received the frame it answers, so a round trip adds up
        both delays) and is delivered within the period if ``deliver_at < t_(k+1)``, else in
        the period containing ``deliver_at``: a command delayed past its boundary is late
        (the ECU has applied its fallback by then). Bit-reproducible from the seed.
    Real time
        Wall clock from ``start``; frames are delivered at the first call at or after their
        time (``tick`` every period), with their own arrival time as ``now``.

    Parameters
    ----------
    ecu : EcuNode
        The ECU, not started.
    spec : InjectionSpec
        What to inject.
    """

    def __init__(self, ecu: EcuNode, spec: InjectionSpec) -> None:
        self.ecu = ecu
        self.spec = spec
        self.tx = Injector(spec, stream=1)
        self.rx = Injector(replace(spec, stall_after_s=None), stream=2)
        self._glitch_rng = random.Random(spec.seed * 64 + 3)
        self._glitch_jump = ecu.bench.encoder.params.counts_per_rev // 4
        self.encoder_glitches = 0
        self._frames = spec.on_frames
        self._lockstep = ecu.config.lockstep
        self._T_s = ecu.config.T_s
        self._tx_line = DelayLine()
        self._rx_line = DelayLine()
        self._anchor = 0.0
        self._host_at = 0.0
        self._k = 0
        node = ecu.config.node_id
        self._rx_ids = frozenset(frame_id(LAYOUT_OF[c].message_type, node) for c in _INJECTED_RX)

    @property
    def injected(self) -> dict[str, int]:
        """Injected faults per kind, both directions and the encoder together."""
        return add_counts(
            self.tx.injected, self.rx.injected, {"encoder_glitch": self.encoder_glitches}
        )

    @property
    def injected_by_direction(self) -> dict[str, dict[str, int]]:
        """Injected faults per kind on the ECU's transmit and receive sides."""
        return {"ecu_tx": dict(self.tx.injected), "ecu_rx": dict(self.rx.injected)}

    def start(self, now: float) -> list[Frame]:
        """Start the ECU (see ``EcuNode.start``)."""
        self._anchor = now
        return self._route(self.ecu.start(now), now)

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """A frame from the bus: through the receive injector, then (when due) to the ECU."""
        if not self._frames or arbitration_id not in self._rx_ids:
            return self._route(self.ecu.on_frame(arbitration_id, data, now), now)
        t = max(self.ecu.t, self._host_at) if self._lockstep else now - self._anchor
        for at, frame in self.rx.process((arbitration_id, data), t):
            self._rx_line.push(at, frame)
        return self._route([], now)

    def tick(self, now: float) -> list[Frame]:
        """Time passes (see ``EcuNode.tick``); delayed frames are delivered when due."""
        out = self._route([], now)  # frames due before the ECU looks at its boundaries
        return out + self._route(self.ecu.tick(now), now)

    def deadline(self, now: float) -> list[Frame]:
        """Lockstep: no answer will come this period (see ``EcuNode.deadline``)."""
        return self._route(self.ecu.deadline(now), now)

    def _due(self, line: DelayLine, now: float) -> list[tuple[float, Frame]]:
        if self._lockstep:
            # Within the ECU's present period [t_k, t_(k+1)).
            return line.pop_due(self.ecu.t + self._T_s, inclusive=False)
        return line.pop_due(now - self._anchor)

    def _route(self, sent: list[Frame], now: float) -> list[Frame]:
        """The ECU's frames through the transmit injector, due received frames to the ECU
        (whose answers go the same way), and the transmitted frames that are due."""
        ecu = self.ecu
        self._glitch()
        if not self._frames:
            return sent
        pending = sent
        while True:
            t = ecu.t if self._lockstep else now - self._anchor
            for frame in pending:
                for at, out in self.tx.process(frame, t):
                    self._tx_line.push(at, out)
            due = self._due(self._rx_line, now)
            if not due:
                break
            pending = []
            for at, (fid, data) in due:
                arrived = now if self._lockstep else self._anchor + at
                pending.extend(ecu.on_frame(fid, data, arrived))
        released = self._due(self._tx_line, now)
        if released and self._lockstep:
            self._host_at = released[-1][0]
        return [frame for _, frame in released]

    def _glitch(self) -> None:
        p = self.spec.encoder_glitch
        k = self.ecu.k
        while self._k < k:
            self._k += 1
            if p and self._glitch_rng.random() < p:
                self.encoder_glitches += 1
                self.ecu.bench.encoder.glitch(self._glitch_jump)
