"""The host node: the supervisor and the control loop as a sans-I/O protocol endpoint.

Frames in, frames out; no bus, no clock, no thread: a runner feeds it every frame received and
calls ``tick`` for time. The CiA 402 walk, the resend, the heartbeat, the count of lost Feedback
and the silence check are ``drive.host.supervisor.Supervisor``'s; the host adds the control
loop, the identity check, SecOC, the one-master rule and the coasting over a lost Feedback.
What it sends and when is docs/protocol.md's ("Start-up", "The host's walk", "Supervision",
SecOC); its faults and refusals are in docs/faults.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from enum import Enum
from typing import TYPE_CHECKING

from can_protocol import (
    COMPATIBLE_VERSIONS,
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
    Diagnostics,
    Encoder,
    Feedback,
    Frame,
    FreshnessSync,
    HostHeartbeat,
    Identity,
    Limits,
    Message,
    Placement,
    Receiver,
    SecuredSetpoint,
    Status,
    TelemetryCurrent,
    TelemetryObserver,
    TelemetrySpeed,
    TelemetryThermal,
    TelemetryVoltage,
    Transmitter,
    VoltageCommand,
    decode,
    frame_id,
    table_crc,
)
from can_protocol.cia402 import apply_request
from can_protocol.codec import Rejection
from can_protocol.errors import InvalidInput
from can_protocol.monitor import DiagnosticsTally
from can_protocol.secoc import SecOC
from can_protocol.values import ConfigOp, ConfigStatus, Fault, HostState, Request, State
from drive.control import (
    FOLLOWING_ERROR,
    OVERTEMPERATURE,
    RPM_PER_RAD_S,
    AdrcSpeedController,
    ControllerConfig,
    ControlOutput,
    CurrentLoopSetup,
    DriveController,
    LatchingLoop,
    Measurement,
    PositionLoop,
    RateOuterLoop,
    Setpoint,
    SetpointKind,
    SetpointSource,
    rpm_to_rad_s,
    speed_loop_of,
    table_of,
)
from drive.host.supervisor import (
    Command,
    FaultPolicy,
    Heard,
    LossCount,
    Supervisor,
    SupervisorConfig,
)
from drive.host.trace import TraceRecorder

if TYPE_CHECKING:
    from drive.host.group import SetpointGroup

_new_tuple = tuple.__new__

# Enum members read with every Feedback, bound once: on Python 3.11 a member read through its
# class (``HostState.RUNNING``) goes through a descriptor, ten times a global's cost.
_RUNNING, _HANDSHAKE = HostState.RUNNING, HostState.HANDSHAKE
_ENABLED = State.OPERATION_ENABLED

_MASTER_COMMANDS = (
    VoltageCommand,
    Control,
    HostHeartbeat,
    CurrentSetpoint,
    SecuredSetpoint,
    ConfigRequest,
)
"""What only this host sends to its node."""

FAULT_STOP_FRAMES = 3
"""DISABLE_VOLTAGE requests a host sends when a Status tells it of a fault after the drive was
switched on: the first at once, one with each of the next Feedback frames. A real fault has
switched the power stage off already (the requests change nothing in FAULT); a Status that
lied (another node's, or a corrupted one that passed the CRC) would otherwise leave the drive
energised with nobody commanding it until the ECU's watchdog."""

SECOND_MASTER_FV_MARGIN = 256
"""With a key, a command of this node heard on the bus and not sent by this host is a second
master only if its MAC verifies with a FV above this host's last sent one less this margin (its
frames the ECU may not have accepted yet); any other one is an ``auth`` rejection, which the ECU
rejects as well."""

_FAULTED = (State.FAULT, State.FAULT_REACTION_ACTIVE)
_SWITCHED_OFF = (State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED, *_FAULTED)
"""Where a drive stands with nothing switched on by this host."""

_ECHO_DEPTH = 256
"""Frames of each command remembered as sent. A bus that echoes (udp_multicast) queues the echo
behind whatever was already waiting: a host working off a backlog of Feedback frames may send
dozens of commands before their echoes come back."""


class _RecentFrames:
    """The last ``depth`` payloads sent on one identifier, with constant-time membership.

    Each payload maps to the number of the last add that sent it: it is among the last
    ``depth`` while that number is. One dict store per add (the VoltageCommand of every
    period); the payloads that fell out are dropped in one pass every few ``depth`` adds.
    """

    __slots__ = ("_depth", "_last", "_limit", "_n")

    def __init__(self, depth: int) -> None:
        self._last: dict[bytes, int] = {}
        self._depth = depth
        self._limit = 4 * depth
        self._n = 0

    def add(self, data: bytes) -> None:
        n = self._n = self._n + 1
        last = self._last
        last[data] = n
        if len(last) > self._limit:
            depth = self._depth
            self._last = {d: i for d, i in last.items() if n - i < depth}

    def __contains__(self, data: object) -> bool:
        i = self._last.get(data)  # type: ignore[call-overload]
        return i is not None and self._n - i < self._depth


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
        One set of the four Telemetry frames (five with ``TelemetryThermal`` while the
        controller tracks temperature) every this many periods (0 disables telemetry).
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
    placement : Placement
        Where the current loop runs: ``HOST`` (a VoltageCommand every ECU period) or ``DRIVE``
        (the board's, from a CurrentSetpoint every ``setpoint_period_s``; docs/protocol.md,
        "Drive placement").
    setpoint_period_s : float or None
        The drive placement's setpoint period, a whole number of ``T_s``; None: ``T_s``.
    setpoint_timeout_s : float
        The drive placement's setpoint timeout the board is configured with, s.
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
    placement: Placement = Placement.HOST
    setpoint_period_s: float | None = None
    setpoint_timeout_s: float = 0.05

    @property
    def period_s(self) -> float:
        """The host's period, s: ``T_s``, or the drive placement's setpoint period."""
        if self.placement is Placement.HOST or self.setpoint_period_s is None:
            return self.T_s
        return self.setpoint_period_s

    def __post_init__(self) -> None:
        for name in ("T_s", "feedback_timeout_s", "status_timeout_s", "connect_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"{name} must be positive, got {value!r}")
        if self.telemetry_decimation < 0:
            raise InvalidInput("telemetry_decimation must be >= 0")

    def supervisor(self, period_s: float | None = None) -> SupervisorConfig:
        """The supervisor's settings: periods of ``T_s`` (or ``period_s``, the drive placement's
        setpoint period once the board is configured) as the host has always rounded them;
        lost Feedback counted from its alive counter (the coasting needs every period); an
        accepted Feedback and a periodic Status show the ECU alive; a fault latched again after
        the one reset before the start stops the run (``FaultPolicy.RESET_ONCE``)."""
        T_s = self.T_s if period_s is None else period_s
        return SupervisorConfig(
            T_s=T_s,
            resend_periods=max(1, round(self.resend_after_s / T_s)),
            heartbeat_periods=max(1, round(self.heartbeat_period_s / T_s)),
            pre_roll_periods=max(0, round(self.pre_roll_s / T_s)),
            silence_timeout_s=self.feedback_timeout_s,
            connect_timeout_s=self.connect_timeout_s,
            status_timeout_periods=max(1, round(self.status_timeout_s / T_s)),
            heard=Heard.FEEDBACK,
            loss_count=LossCount.ALIVE_COUNTER,
            fault_policy=FaultPolicy.RESET_ONCE,
        )


_IDLE = ControlOutput(*(0.0,) * len(ControlOutput._fields))
"""The record of a drive-placement period with the outer loop idle (never recorded)."""


class Refusal(Enum):
    """What the host's refusal to enable the ECU is about (``HostReport.refusal``)."""

    IDENTITY = "identity"
    """The ECU announced a protocol version, control period or encoder resolution other than
    this host's, or did not announce them."""
    KEY = "key"
    """A mixed SecOC configuration: one end has a key, the other none."""
    NO_ECU = "no_ecu"
    """No ECU answered: no Feedback of this node came within ``connect_timeout_s`` (nothing
    on the bus, or not on this bus, channel, bitrate or node id)."""


class CommandRefused(InvalidInput):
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
    late_commands: int = 0
    """Commands the ECU counted late while this host ran (its ``Diagnostics``, 10 Hz)."""
    coasted_periods: int = 0
    host_fault: str | None = None
    refused: str | None = None
    """Why the host refused to enable the ECU (its identity does not match, or a mixed SecOC
    configuration), or None."""
    refusal: Refusal | None = None
    """What ``refused`` is about, or None."""
    warnings: list[str] = field(default_factory=list)
    """Where the host's configuration will run into the ECU's announced limits, and a fault
    found latched before the start and reset (not this run's fault)."""
    first_feedback_at: float | None = None
    """When the first Feedback came, s of the runner's clock (``now``)."""
    identity_at: float | None = None
    """When the ECU's Identity, Limits and Encoder were all in and checked, s (``now``)."""


class HostNode:
    """One axis of the host: supervisor, control loop and telemetry.

    Parameters
    ----------
    controller : DriveController
        The control law (baseline or improved) with the controller's motor model.
    setpoint : callable
        The setpoint over scenario time (s), of the controller's outer-loop kind
        (``drive.control.speed_setpoints`` makes speed setpoints of a profile in r/min).
    duration_s : float
        How long to run once enabled, s.
    config : HostConfig
        Supervision settings.
    record : bool
        Keep a per-period trace of the controller's signals.
    secoc : SecOC or None
        The node's key and freshness state: authenticate Control and HostHeartbeat.
    current_loop : CurrentLoopSetup or None
        The drive placement (``config.placement``): the board's current loop to configure;
        ``controller`` then runs at the setpoint period, its outer loop on every decimated
        Feedback (``RateOuterLoop``).

    Raises
    ------
    InvalidInput
        A drive placement without its current loop, or a controller not at its period.
    """

    def __init__(
        self,
        controller: DriveController,
        setpoint: Callable[[float], Setpoint],
        duration_s: float,
        config: HostConfig | None = None,
        record: bool = True,
        secoc: SecOC | None = None,
        current_loop: CurrentLoopSetup | None = None,
    ) -> None:
        self.config = config or HostConfig(T_s=controller.T_s)
        self.controller = controller
        self._period = self.config.period_s
        self._outer: RateOuterLoop | None = None
        """The drive placement's outer loop (None: the host placement)."""
        self._table: dict[ConfigIndex, int] = {}
        self._writes: list[ConfigIndex] = []  # indexes still to write, in order
        self._configured = False
        if self.config.placement is Placement.DRIVE:
            if current_loop is None or abs(controller.T_s - self._period) > 1e-9:
                raise InvalidInput(
                    "the drive placement needs the board's current loop and a controller at"
                    " the setpoint period"
                )
            self._table = table_of(current_loop)
            self._outer = RateOuterLoop(
                controller.outer_loop,
                controller.motor,
                controller.encoder,
                controller.config.estimator,
                self._period,
            )
        self.setpoint = setpoint
        self.duration_s = duration_s
        self.tx = Transmitter(self.config.node_id)
        self.rx = Receiver(
            self.config.node_id,
            accept=(
                Feedback,
                Status,
                Identity,
                Limits,
                Encoder,
                FreshnessSync,
                Diagnostics,
                ConfigValue,
            ),
        )
        self._diagnostics = DiagnosticsTally()
        self._missed_before: int | None = None  # the ECU's count at this host's first Status
        self._identity: Identity | None = None
        self._limits: Limits | None = None
        self._encoder: Encoder | None = None
        self.secoc = secoc
        self._synced: set[int] = set()  # authenticated messages whose FreshnessSync came
        self._protected: set[int] = set()  # authenticated messages this host has sent
        self._ecu_authentication: int | None = None  # Status.authentication, from the first
        # Per authenticated frame id of this node, its MAC length.
        self._authenticated = {
            frame_id(LAYOUT_OF[c].message_type, self.config.node_id): LAYOUT_OF[c].mac_bytes
            for c in (Control, HostHeartbeat, SecuredSetpoint)
        }
        if secoc is not None:
            # With a key the ECU never acts on a CurrentSetpoint: another's commands nothing.
            self._authenticated[
                frame_id(LAYOUT_OF[CurrentSetpoint].message_type, self.config.node_id)
            ] = 0
        self.recorder = TraceRecorder() if record else None
        self.output: ControlOutput | None = None
        """The last period's control output while running (currents, references)."""
        self.report = HostReport()
        self.sup = Supervisor(self.config.supervisor(), self._command, self._reset_latched)
        self.sup.may_start = False  # until the ECU's identity is in and matches
        self._k0 = -1  # period of scenario time zero
        self._k0_ecu = -1  # its ECU period (the drive placement's, ``started_period``)
        self._started = False
        self._watch_outer_loop()
        self._mode: SetpointSource | None = None  # the mode switch_mode put in, if any
        self._mode_setpoint: Callable[[float], Setpoint] | None = None
        self._lost: str | None = None
        self._off_left = 0  # DISABLE_VOLTAGE requests still to send after a fault Status
        node = self.config.node_id
        # What this host sent of each command, to tell a bus's echo from a second master.
        self._sent_recently: dict[int, _RecentFrames] = {
            frame_id(LAYOUT_OF[c].message_type, node): _RecentFrames(_ECHO_DEPTH)
            for c in _MASTER_COMMANDS
        }
        # The frames of every period, bound once: Feedback in, VoltageCommand and telemetry out
        # from their values (no message built only to be taken apart).
        self._feedback_id = frame_id(LAYOUT_OF[Feedback].message_type, node)
        self._decimation = self.config.telemetry_decimation
        self._voltage_sent = self._sent_recently[
            frame_id(LAYOUT_OF[VoltageCommand].message_type, node)
        ]
        self._send_voltage = self.tx.sender(VoltageCommand)
        self._send_setpoint = self.tx.sender(CurrentSetpoint)
        self._secured_id = frame_id(LAYOUT_OF[SecuredSetpoint].message_type, node)
        self.group: SetpointGroup | None = None
        """The drive placement's shared ``GroupSetpoint`` (``drive.host.group_hosts``), or
        None: its setpoints go out in its slot (the torque feedforward folded into the q
        reference, no acceleration feedforward), and a board that does not take it is
        refused."""
        self._setpoint_sent = self._sent_recently[
            frame_id(LAYOUT_OF[CurrentSetpoint].message_type, node)
        ]
        self._send_speed = self.tx.sender(TelemetrySpeed)
        self._send_current = self.tx.sender(TelemetryCurrent)
        self._send_voltages = self.tx.sender(TelemetryVoltage)
        self._send_observer = self.tx.sender(TelemetryObserver)
        self._send_thermal = self.tx.sender(TelemetryThermal)

    @property
    def state(self) -> HostState:
        """The host's phase (the supervisor's)."""
        return self.sup.state

    @property
    def ecu_state(self) -> State | None:
        """The drive's state in its last Status, None before the first."""
        return self.sup.ecu_state

    @property
    def ecu_fault(self) -> Fault:
        """The drive's fault in its last Status."""
        return self.sup.ecu_fault

    @property
    def done(self) -> bool:
        """The run is over and the ECU's power stage is off, or the ECU fell silent."""
        if self._lost is not None or self.report.refused is not None:
            return True
        return self.sup.stopped and not self._off_left

    @property
    def t(self) -> float:
        """Scenario time of the last Feedback, s (negative before the start)."""
        if self._k0 < 0:
            return -1.0
        return (self.sup.k - self._k0) * self._period

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """Take one received frame; return the frames to send."""
        sup = self.sup
        sup.seen(now)
        self.report.received += 1
        if arbitration_id == self._feedback_id:
            fields = self.rx.unpack(arbitration_id, data)
            if fields is None or self._lost is not None:
                return []
            i_a, i_b, encoder_count, counter = fields
            if sup.feedback_at is None:
                self.report.first_feedback_at = now
            gap = sup.on_feedback(counter, self.rx.last, now)
            if gap:
                self._coast(gap)
            # tuple.__new__ skips NamedTuple's Python-level __new__; the order is Measurement's.
            return self._on_feedback(_new_tuple(Measurement, (i_a, i_b, encoder_count)), counter)
        if arbitration_id in self._sent_recently:
            return self._heard_command(arbitration_id, data)
        decoded = self.rx.receive(arbitration_id, data)
        if decoded is None or self._lost is not None:
            return []
        return self._on_message(decoded.message, now)

    def _on_message(self, msg: Message, now: float) -> list[Frame]:
        """An accepted frame other than Feedback (the Receiver's ``accept``)."""
        if isinstance(msg, FreshnessSync):
            if self.secoc is not None:
                self._on_sync(msg)
            return []
        if isinstance(msg, (Identity, Limits, Encoder)):
            return self._on_announced(msg, now)
        if isinstance(msg, ConfigValue):
            return self._on_config_value(msg)
        if isinstance(msg, Diagnostics):
            self._diagnostics.feed(asdict(msg))
            self.report.late_commands = self._diagnostics.counts["late_commands"]
            return []
        assert isinstance(msg, Status)
        return self._on_status_frame(msg)

    def _on_status_frame(self, msg: Status) -> list[Frame]:
        """A Status: first the SecOC configuration it announces, then the supervision."""
        if self._ecu_authentication is None:
            self._ecu_authentication = msg.authentication
        elif msg.authentication != self._ecu_authentication:
            # An ECU does not change its configuration while it runs: another node's Status.
            self.rx.reject(Rejection.AUTH)
            return []
        if bool(msg.authentication) != (self.secoc is not None):
            return self._refuse(
                "mixed configuration: this host has a SecOC key but the ECU does not"
                " authenticate commands"
                if self.secoc is not None
                else "mixed configuration: the ECU authenticates commands (SecOC) but this host"
                " has no key",
                Refusal.KEY,
            )
        return self._on_status(msg)

    def _on_sync(self, msg: FreshnessSync) -> None:
        """The ECU's last accepted FV of one authenticated message: send above it from now on.

        Once this host has sent that message, the ECU can only have accepted a FV this host
        sent (it accepts only what verifies with the key): a sync above this host's own last
        FV is another node's, which would otherwise push the freshness out of the ECU's window
        and lock this host out. It is counted as ``auth`` and ignored.
        """
        assert self.secoc is not None
        fid = frame_id(msg.data_type, self.config.node_id)
        if not self._authenticated.get(fid, 0):
            self.rx.reject(Rejection.AUTH)
            return
        if fid in self._protected and msg.freshness_value > self.secoc.sent.get(fid, 0):
            self.rx.reject(Rejection.AUTH)
            return
        self.secoc.sync(fid, msg.freshness_value)
        self._synced.add(fid)

    def check_identity(self, identity: Identity, encoder: Encoder) -> str | None:
        """Why this host must not enable the ECU that announced these frames, or None.

        The protocol version must be one the host takes (``COMPATIBLE_VERSIONS``), the control
        period (to the frame's 1 us) and the encoder's counts per turn must equal the host's:
        with any of them wrong the control law computes with wrong numbers.
        """
        T_s = self.config.T_s
        if identity.protocol_version not in COMPATIBLE_VERSIONS:
            return (
                f"protocol version: the ECU speaks {identity.protocol_version},"
                f" this host {PROTOCOL_VERSION}"
            )
        if self._outer is not None:
            why = self._drive_capability(identity)
            if why is not None:
                return why
            if self.group is not None and not encoder.group_setpoint:
                return (
                    "group setpoint: the ECU takes no GroupSetpoint (Encoder.group_setpoint is"
                    " 0), which every axis of a group sharing a setpoint rate needs; without it"
                    " each axis sends its own CurrentSetpoint, see the bus budget"
                    ' (docs/protocol.md, "Group setpoint")'
                )
        if abs(identity.T_s - T_s) > 1e-6:
            return (
                f"control period: the ECU runs at {1.0 / identity.T_s:.0f} Hz"
                f" ({identity.T_s * 1e6:.0f} us), this host at {1.0 / T_s:.0f} Hz"
                f" ({T_s * 1e6:.0f} us)"
            )
        cpr = self.controller.encoder.counts_per_rev
        if encoder.counts_per_rev != cpr:
            return (
                f"encoder: the ECU counts {encoder.counts_per_rev} per turn, the motor file {cpr}"
            )
        return None

    def _drive_capability(self, identity: Identity) -> str | None:
        """Why the board cannot take the drive placement with this host's scheme, or None."""
        if identity.protocol_version < PROTOCOL_VERSION:
            return (
                f"drive placement: the ECU speaks protocol version {identity.protocol_version},"
                f" which has no drive placement (version {PROTOCOL_VERSION} has)"
            )
        if not identity.placements & PLACEMENT_BITS[Placement.DRIVE]:
            return "drive placement: the ECU does not offer it (Identity.placements bit 1 is 0)"
        scheme = CurrentScheme(self._table[ConfigIndex.SCHEME])
        if not identity.schemes & SCHEME_BITS[scheme]:
            return f"drive placement: the ECU has no {self.controller.config.scheme} current loop"
        return None

    def _on_config_value(self, msg: ConfigValue) -> list[Frame]:
        """The board's answer in the configuration exchange: the next write, the commit, or
        the start once the commit matched; a refusal on any other answer."""
        if self._outer is None or self._configured:
            return []
        if msg.op is ConfigOp.COMMIT:
            crc = table_crc(self._table)
            if msg.status is not ConfigStatus.OK or msg.value != crc:
                return self._refuse(
                    f"configuration: the ECU answered the commit {msg.status.name} (its CRC-32"
                    f" 0x{msg.value & 0xFFFFFFFF:08X}, this host's 0x{crc & 0xFFFFFFFF:08X})"
                )
            self._configured = True
            # From here on the board sends Feedback every setpoint period.
            self.sup.retime(self.config.supervisor(self._period))
            self.sup.may_start = True
            return []
        if not self._writes or msg.index != self._writes[0]:
            return []  # not the answer awaited (another host's, or a repeat)
        index = self._writes[0]
        wrote = self._table[index]
        if msg.status is not ConfigStatus.OK or msg.value != wrote:
            return self._refuse(
                f"configuration: the ECU answered {index.name} = {msg.value}"
                f" ({msg.status.name}), this host wrote {wrote}"
            )
        self._writes.pop(0)
        return [self._next_config()]

    def _next_config(self) -> Frame:
        """The exchange's next request: a write, then the commit."""
        if self._writes:
            index = self._writes[0]
            return self._send(ConfigRequest(ConfigOp.WRITE, index, self._table[index]))
        return self._send(ConfigRequest(ConfigOp.COMMIT, 0, table_crc(self._table)))

    def check_limits(self, limits: Limits) -> list[str]:
        """Where the host's configuration will run into the ECU's trips (warnings, not refusals:
        the ECU protects itself, and these faults are what a bench may want to see).

        The controller's current limit should lie below the overcurrent trip, and the nominal
        DC link of the host's inverter model inside the ECU's window.
        """
        ctrl = self.controller
        warnings = []
        i_q_max = ctrl.config.limits.i_q_max
        if i_q_max >= limits.i_max:
            warnings.append(
                f"current limit: the controller may ask {i_q_max:g} A, the ECU trips at"
                f" {limits.i_max:g} A"
            )
        u_dc = ctrl.inverter.u_dc
        if not limits.u_dc_min <= u_dc <= limits.u_dc_max:
            warnings.append(
                f"DC link: the motor file's {u_dc:g} V is outside the ECU's"
                f" {limits.u_dc_min:g}..{limits.u_dc_max:g} V window"
            )
        return warnings

    def _on_announced(self, msg: Identity | Limits | Encoder, now: float) -> list[Frame]:
        if isinstance(msg, Identity):
            self._identity = msg
        elif isinstance(msg, Limits):
            self._limits = msg
        else:
            self._encoder = msg
        identity, limits, encoder = self._identity, self._limits, self._encoder
        if self.sup.may_start or identity is None or limits is None or encoder is None:
            return []
        if self.report.identity_at is not None and self._outer is not None:
            return []  # checked; the configuration exchange is under way
        why = self.check_identity(identity, encoder)
        self.report.warnings.extend(self.check_limits(limits))
        self.report.identity_at = now
        if why is not None:
            if self.state is HostState.HANDSHAKE:
                self._refuse(why)
            return []
        if self._outer is None:
            self.sup.may_start = True
            return []
        # Drive placement: configure the board before any request (docs/protocol.md).
        self._writes = list(self._table)
        return [self._next_config()]

    def abort(self) -> None:
        """Stop now (Ctrl-C, an error): DISABLE_VOLTAGE goes out with the next Feedback.

        A drive in FAULT (a latched fault whose reset has not gone out yet) has its power
        stage off and ignores DISABLE_VOLTAGE: the stop is over at once, the fault left latched.
        """
        if self.state not in (HostState.HANDSHAKE, HostState.RUNNING):
            return
        if self.ecu_state is State.FAULT:
            self.sup.state = HostState.FAULT
            self.sup.pending.clear()
            return
        self.sup.state = HostState.STOPPING
        self.sup.queue(Request.DISABLE_VOLTAGE)

    def stop_request(self) -> list[Frame]:
        """Stop at once and return a DISABLE_VOLTAGE request to send now, without waiting for
        a Feedback (the bus is failing: one best-effort frame before giving up)."""
        self.abort()
        return self.sup.send_once(Request.DISABLE_VOLTAGE)

    def tick(self, now: float) -> list[Frame]:
        """Time passes: supervise the ECU (see ``HostConfig``'s timeouts).

        Returns
        -------
        list of (int, bytes)
            A DISABLE_VOLTAGE request when the ECU has just been found silent, else nothing.
        """
        sup = self.sup
        silent = sup.silence(now)
        if self.done:
            return []
        if silent is not None:
            return self._peer_lost(silent)
        if sup.may_start:
            return []
        cfg = self.config
        t0 = sup.t0
        assert t0 is not None  # set by silence()
        if now - t0 > cfg.connect_timeout_s and self.report.identity_at is not None:
            # The drive placement's configuration exchange did not end.
            self._refuse(
                f"configuration: no answer from the ECU within {cfg.connect_timeout_s:g} s"
                f" (at {self._writes[0].name if self._writes else 'the commit'})"
            )
        elif now - t0 > cfg.connect_timeout_s:
            announced = (
                (Identity, self._identity),
                (Limits, self._limits),
                (Encoder, self._encoder),
            )
            missing = ", ".join(c.__name__ for c, m in announced if m is None)
            self._refuse(
                f"no {missing} from the ECU within {cfg.connect_timeout_s:g} s"
                f" (protocol version {PROTOCOL_VERSION} announces them)"
            )
        return []

    def _heard_command(self, fid: int, data: bytes) -> list[Frame]:
        """One of this node's host commands on the bus: our own echo, or a second master."""
        if data in self._sent_recently[fid]:
            return []  # the bus hands our own frame back
        decoded = decode(fid, data)
        if isinstance(decoded, Rejection):
            return []  # noise, which no receiver acts on
        if self.secoc is not None and fid in self._authenticated and not self._could_act(fid, data):
            # With a key the ECU acts only on what verifies: this frame commands nothing.
            self.rx.reject(Rejection.AUTH)
            return []
        name = type(decoded.message).__name__
        return self._second_master(f"another node sends this node's {name} (ID 0x{fid:03X})")

    def _could_act(self, fid: int, data: bytes) -> bool:
        """Whether the ECU could accept this frame of one of the host's authenticated commands,
        which the host did not send: its MAC verifies with a FV the ECU may not have seen yet
        (above the host's own, less what may still be in flight)."""
        assert self.secoc is not None
        mac_bytes = self._authenticated[fid]
        last = max(0, self.secoc.sent.get(fid, 0) - SECOND_MASTER_FV_MARGIN)
        return mac_bytes > 0 and self.secoc.fresh_fv(fid, data, last, mac_bytes) is not None

    def _second_master(self, why: str) -> list[Frame]:
        """Stop the drive as for a fault: someone else commands it too."""
        if self._lost is not None or Fault.SECOND_MASTER.name in self.report.faults:
            return []
        self.report.faults.append(Fault.SECOND_MASTER.name)
        self.report.host_fault = f"{Fault.SECOND_MASTER.name}: {why}"
        if self.state is not HostState.STOPPED:
            self.sup.state = HostState.FAULT
        self.sup.pending.clear()
        return self.sup.request_next()

    def _refuse(self, why: str, refusal: Refusal = Refusal.IDENTITY) -> list[Frame]:
        """A board or configuration this host must not run with (an identity that does not
        match, a mixed SecOC set-up): say why, enable nothing, send nothing more."""
        self.report.refused = why
        self.report.refusal = refusal
        self.report.host_fault = f"REFUSED: {why}"
        self._lost = why
        self.sup.state = HostState.FAULT
        # Nothing more of its own; its group's frame, if it waited only for this axis.
        return [] if self.group is None else self.group.leave(self.config.node_id)

    def _peer_lost(self, why: str) -> list[Frame]:
        if self.sup.feedback_at is None:
            # Never heard: no ECU to lose, nothing requested or energised (the walk waits for
            # the identity, which comes after the first Feedback).
            return self._refuse(
                f"no Feedback from node {self.config.node_id} within"
                f" {self.config.connect_timeout_s:g} s",
                Refusal.NO_ECU,
            )
        self._lost = why
        self.report.faults.append(Fault.FEEDBACK_LOST.name)
        self.report.host_fault = f"{Fault.FEEDBACK_LOST.name}: {why}"
        self.sup.state = HostState.FAULT
        # The ECU may still hear us (only its transmit path may be gone): ask it to stop.
        return self.sup.send_once(Request.DISABLE_VOLTAGE)

    def _host_fault(self, name: str, why: str) -> list[Frame]:
        """The control latched a fault of the host (the outer loop's following error, the
        winding's overtemperature): the host's fault, and the power stage off."""
        self.report.faults.append(name)
        self.report.host_fault = why
        self.sup.state = HostState.FAULT
        return self.sup.send_once(Request.DISABLE_VOLTAGE)

    def _latched(self) -> list[Frame]:
        """A fault the control latched this period (the outer loop's following error, the
        tracker's overtemperature): the host's fault."""
        latching = self._latching
        if latching is not None and latching.fault is not None:
            return self._host_fault(FOLLOWING_ERROR, latching.fault)
        thermal = self._thermal
        if thermal is not None and thermal.fault is not None:
            return self._host_fault(OVERTEMPERATURE, thermal.fault)
        return []

    def _coast(self, gap: int) -> None:
        if self._outer is not None:
            for _ in range(gap):
                self._outer.estimator.predict()
            self.report.coasted_periods += gap
            return
        if self.state is HostState.RUNNING:
            for _ in range(gap):
                self.controller.coast()
            self.report.coasted_periods += gap
        else:
            for _ in range(gap):
                self.controller.estimator.predict()

    # -- supervision -----------------------------------------------------------------------

    def _on_status(self, msg: Status) -> list[Frame]:
        sup = self.sup
        state = State(msg.state)
        seen = sup.on_status(state, Fault(msg.fault))
        self.report.final_state = state
        # Status counts from the ECU's start: this run's are those since its first Status
        if self._missed_before is None:
            self._missed_before = msg.missed_deadlines
        self.report.missed_deadlines = msg.missed_deadlines - self._missed_before
        self.controller.set_u_dc(msg.u_dc)
        if seen.new_fault is not None and (self._started or sup.reset_sent):
            self.report.faults.append(seen.new_fault.name)
        if state in _FAULTED and sup.state is HostState.RUNNING:
            sup.state = HostState.FAULT
        if not seen.changed:
            return []  # a periodic Status: a request in flight is resent on its own timer
        if state in _FAULTED and seen.previous not in (None, *_SWITCHED_OFF):
            self._off_left = FAULT_STOP_FRAMES
        if seen.unexplained:
            assert seen.previous is not None
            return self._second_master(
                f"Status went from {seen.previous.name} to {state.name} without a request of"
                " this host"
            )
        return [*self._fault_stop(), *sup.restart_walk()]

    def _fault_stop(self) -> list[Frame]:
        """One of the DISABLE_VOLTAGE requests due after a fault Status (``FAULT_STOP_FRAMES``)."""
        if not self._off_left:
            return []
        self._off_left -= 1
        return self.sup.send_once(Request.DISABLE_VOLTAGE)

    def _reset_latched(self, fault: Fault) -> None:
        # Not this run's fault: a warning. Latched again, it is reported as the run's own.
        self.report.warnings.append(f"{fault.name} was latched before the start; reset")

    def _command(self, message: Command) -> list[Frame]:
        """A command to the ECU, authenticated with a key (once its freshness is synced)."""
        secoc = self.secoc
        if secoc is None:
            return [self._send(message)]
        fid = frame_id(LAYOUT_OF[type(message)].message_type, self.config.node_id)
        if fid not in self._synced:
            return []
        return [self._send(message, secoc)]

    def _send(self, message: Message, secoc: SecOC | None = None) -> Frame:
        self.report.sent += 1
        return self._frame(message, secoc)

    def _frame(self, message: Message, secoc: SecOC | None) -> Frame:
        """A message's frame, authenticated with ``secoc``, remembered as this host's own."""
        frame = self.tx.encode(message)
        if secoc is not None:
            frame = (frame[0], secoc.protect(*frame, self._authenticated[frame[0]]))
            self._protected.add(frame[0])
        sent = self._sent_recently.get(frame[0])
        if sent is not None:
            sent.add(frame[1])
        return frame

    # -- control ---------------------------------------------------------------------------

    @property
    def started_period(self) -> int:
        """ECU period of scenario time zero (the first controlled Feedback), -1 before it.

        In the drive placement, whose Feedback frames are not one per ECU period, it is the
        runner's clock at that Feedback over ``T_s``: the ECU's period in lockstep, whose
        clock is the ECU's time.
        """
        return self._k0 if self._outer is None or self._k0 < 0 else self._k0_ecu

    def _on_feedback(self, meas: Measurement, counter: int) -> list[Frame]:
        report = self.report
        report.feedback_periods += 1
        out: list[Frame] = []
        sup = self.sup
        running = sup.state is _RUNNING
        if sup.state is _HANDSHAKE and sup.ecu_state is _ENABLED:
            self._start_loop(meas)
            running = True
        running = running and sup.ecu_state is _ENABLED
        t = 0.0
        if running:
            t = self.t
            if t >= self.duration_s:
                sup.state = HostState.STOPPING
                running = False
                out.extend(sup.request_next())
        outer = self._outer
        if outer is not None:
            ctrl, setpoint = self._drive_period(outer, meas, counter, running, t, out)
        else:
            if running:
                setpoint = self.setpoint(t)
                ctrl = self.output = self.controller.step(meas, setpoint)
                report.running_periods += 1
                frame = self._send_voltage(counter, ctrl.u_alpha, ctrl.u_beta)
            else:
                self.controller.track(meas)
                sup.tracked += 1
                frame = self._send_voltage(counter, 0.0, 0.0)
            report.sent += 1
            self._voltage_sent.add(frame[1])
            out.append(frame)
        if running:
            out += self._latched()
            if self.recorder is not None:
                self.recorder.append(t, ctrl, math.nan, setpoint, self._position, self._thermal)
            dec = self._decimation
            if dec and (sup.k - self._k0) % dec == 0:
                out += self._telemetry(ctrl)
        else:
            out += sup.walk()
        if self._off_left:
            out += self._fault_stop()
        out += sup.heartbeat()
        return out

    def _start_loop(self, meas: Measurement) -> None:
        """The ECU is enabled: the loops start on this Feedback, scenario time from now."""
        if self._outer is None:
            self.controller.reset(meas)
        else:
            self._outer.reset(meas)
        self._k0 = self.sup.k
        self._k0_ecu = round((self.sup.feedback_at or 0.0) / self.config.T_s)
        self._started = True
        self.sup.state = _RUNNING

    def _drive_period(
        self,
        outer: RateOuterLoop,
        meas: Measurement,
        counter: int,
        running: bool,
        t: float,
        out: list[Frame],
    ) -> tuple[ControlOutput, Setpoint]:
        """The drive placement's answer to a Feedback: a CurrentSetpoint from the outer loop
        (running), or none of torque (else; before the board is configured, a zero
        VoltageCommand, as a host-placement ECU expects), and the period's record."""
        self.report.sent += 1
        setpoint = self.setpoint(t if running else 0.0)
        if not running:
            outer.track(meas)
            self.sup.tracked += 1
            if self._configured:
                out += self._setpoint(0.0, 0.0, 0.0)
            else:
                frame = self._send_voltage(counter, 0.0, 0.0)
                self._voltage_sent.add(frame[1])
                out.append(frame)
            return _IDLE, setpoint
        r = outer.step(meas, setpoint)
        self.report.running_periods += 1
        out += self._setpoint(r.a_ff, r.i_q_ref, r.tau_ff)
        ctrl = self.output = _new_tuple(
            ControlOutput,
            (
                0.0,
                0.0,
                r.w_m * RPM_PER_RAD_S,
                setpoint.w_m * RPM_PER_RAD_S,
                r.i_d,
                r.i_q,
                r.i_q_ref,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                r.f_hat,
                r.theta_e,
            ),
        )
        return ctrl, setpoint

    def _setpoint(self, a_ff: float, i_q_ref: float, tau_ff: float) -> list[Frame]:
        """The drive placement's setpoint: a CurrentSetpoint, or this axis's slot of its
        group's frame (sent once the group is complete)."""
        group = self.group
        if group is not None:
            return group.put(self.config.node_id, i_q_ref + tau_ff / self.controller.motor.k_t)
        if self.secoc is not None:
            # The board acts on an authenticated setpoint alone, once its freshness is synced
            # (its FreshnessSync comes with the commit's answer).
            if self._secured_id not in self._synced:
                return []
            secured = SecuredSetpoint(i_q_ref + tau_ff / self.controller.motor.k_t)
            return [self._frame(secured, self.secoc)]
        frame = self._send_setpoint(a_ff, i_q_ref, tau_ff)
        self._setpoint_sent.add(frame[1])
        return [frame]

    def _telemetry(self, c: ControlOutput) -> list[Frame]:
        m = self.controller.motor
        # The ESO's f gives a load estimate (eq. 4); the PI and torque mode have none.
        tau_hat = m.load_torque(c.f_hat, rpm_to_rad_s(c.speed_rpm)) if self._has_eso else 0.0
        frames = [
            self._send_speed(c.speed_rpm, c.speed_ref_rpm, c.f_hat),
            self._send_current(c.i_d, c.i_q, c.i_q_ref),
            self._send_voltages(c.u_d, c.u_q, c.w_c0),
            self._send_observer(c.g_d_hat, c.g_q_hat, tau_hat),
        ]
        thermal = self.controller.thermal
        if thermal is not None:  # only while tracking: other runs' frames stay as they were
            r_ratio, psi_ratio = thermal.ratios
            frames.append(
                self._send_thermal(
                    r_ratio, psi_ratio, thermal.t_winding_c, thermal.t_magnet_c, thermal.share
                )
            )
        self.report.sent += len(frames)
        return frames

    # -- command API (an operator at a console or a dashboard) ------------------------------
    #
    # Every command changes what the supervisor aims for; the CiA 402 requests go out through
    # the same path as the handshake's (with the next Feedback, resent until Status shows
    # them). A command that is not safe or not valid now raises CommandRefused and changes
    # nothing.

    speed_limit_rpm: float = math.inf
    """Largest speed ``set_setpoint`` accepts, r/min (both directions)."""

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
        self.sup.state = HostState.HANDSHAKE
        self._k0 = -1
        self.sup.pending.clear()
        if self._mode_setpoint is not None:  # a switched mode's time starts with the enable
            self.setpoint = self._mode_setpoint

    def request_disable(self) -> None:
        """Switch the power stage off with DISABLE_VOLTAGE and stay stopped."""
        self._stop_with(Request.DISABLE_VOLTAGE)

    def request_quick_stop(self) -> None:
        """QUICK_STOP: the ECU inhibits the pulses at once, then goes to SWITCH_ON_DISABLED."""
        self._stop_with(Request.QUICK_STOP)

    def _stop_with(self, request: Request) -> None:
        sup = self.sup
        if sup.state in (HostState.STOPPED, HostState.FAULT) and sup.pending.request is None:
            return  # already stopped (or latched): nothing is switching
        state = sup.ecu_state
        sup.state = HostState.STOPPING
        if state is None:
            sup.pending.clear()  # the first Status decides what to send (request_next)
        elif apply_request(state, request) is not None:
            sup.queue(request)
        elif state is State.SWITCH_ON_DISABLED:
            # Stopped, unless a SHUTDOWN is in flight: then the next Status walks back.
            in_flight = sup.pending.request is not None
            sup.state = HostState.STOPPING if in_flight else HostState.STOPPED
            sup.pending.clear()
        else:
            # A transient state (QUICK_STOP_ACTIVE, FAULT_REACTION_ACTIVE) moves on by itself;
            # the next Status walks the rest.
            sup.pending.clear()

    def request_fault_reset(self) -> None:
        """FAULT_RESET a latched fault (the ECU's or the host's own FEEDBACK_LOST); the host
        then stays stopped until enabled."""
        if self._lost is not None:
            self._lost = None
            self.report.host_fault = None
            self.sup.forget_peer()
            self.sup.state = HostState.STOPPING
            self.sup.queue(Request.FAULT_RESET)
            return
        if self.ecu_state is not State.FAULT:
            raise CommandRefused(f"no fault latched (the drive is in {self._ecu_state_name})")
        self.sup.state = HostState.STOPPING
        self.sup.queue(Request.FAULT_RESET)

    @property
    def _ecu_state_name(self) -> str:
        return "no state yet" if self.ecu_state is None else self.ecu_state.name

    def set_setpoint(self, setpoint: Setpoint) -> None:
        """Hold a new setpoint from now on.

        Raises
        ------
        CommandRefused
            Not of the controller's outer-loop kind, not finite numbers, or a speed beyond
            ``speed_limit_rpm``.
        """
        kind = self.controller.outer_loop.kind
        if setpoint.kind is not kind:
            raise CommandRefused(f"a {setpoint.kind} setpoint, but the controller takes {kind}")
        bad = [
            f"{n}={x!r}"
            for n, x in setpoint._asdict().items()
            if n != "kind" and not math.isfinite(x)
        ]
        if bad:
            raise CommandRefused(f"{kind} setpoint must be finite numbers, got {', '.join(bad)}")
        speed_rpm = setpoint.w_m * RPM_PER_RAD_S
        if abs(speed_rpm) > self.speed_limit_rpm:
            raise CommandRefused(
                f"speed setpoint {speed_rpm:g} r/min beyond the limit of "
                f"+-{self.speed_limit_rpm:g} r/min"
            )
        self.setpoint = lambda t: setpoint
        self._mode_setpoint = None  # held from now on, across an enable too

    def switch_mode(self, source: SetpointSource) -> None:
        """Run ``source``'s mode from now on (torque, velocity, position), also while enabled.

        The mode's outer loop replaces the controller's own (``switch_outer_loop``): enabled,
        it starts from the running state (a speed loop from the present current, a position
        loop counting from the present angle), so the current does not step; the estimator
        and the current loop run on. The mode's setpoints count their time from the switch
        (from the enable when stopped). docs/api.md, "Switching modes".
        """
        c = self.controller
        mode = source.controller(c.motor, c.encoder, c.inverter, c.requested, c.T_s)
        setpoint = source.setpoints(mode)
        running = self.state is HostState.RUNNING
        first = setpoint(0.0)
        # A torque setpoint's tau is its reference; the other kinds' a feedforward.
        tau_ff = 0.0 if first.kind is SetpointKind.TORQUE else first.tau
        c.switch_outer_loop(mode.outer_loop, running, tau_ff)
        self._mode = source
        self._mode_setpoint = setpoint
        t_switch = self.t
        self.setpoint = (lambda t: setpoint(t - t_switch)) if running else setpoint
        self._watch_outer_loop()

    def _watch_outer_loop(self) -> None:
        """What the periods read of the controller's outer loop, bound once per loop: whether
        an ESO gives the load estimate, the loop whose fault latches, the position loop."""
        c = self.controller
        self._has_eso = _has_eso(c)
        self._latching = _latching_loop(c)
        self._position = _position_loop(c)
        self._thermal = c.thermal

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
        self.controller = self.controller.with_config(config)
        if self._mode is not None:  # a switched mode keeps its outer loop with the new tuning
            self.switch_mode(self._mode)
        self._watch_outer_loop()
        self.sup.tracked = 0  # the new speed estimator converges before the next enable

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
        speed = self.controller.outer_loop
        if not isinstance(speed, AdrcSpeedController):
            raise CommandRefused("the speed bandwidth is ADRC's kp; the baseline has none")
        cap = 0.15 * self.controller.config.estimator.bandwidth
        if not (math.isfinite(kp) and 0.0 < kp <= cap):
            raise CommandRefused(f"speed kp must lie in (0, {cap:g}] 1/s, got {kp!r}")
        speed.tuning = replace(speed.tuning, kp=float(kp))
        return float(kp)


def _has_eso(controller: DriveController) -> bool:
    """Whether the speed loop (alone, or under a loop that wraps it) is ADRC's, whose ESO's
    f_hat gives the load estimate."""
    return isinstance(speed_loop_of(controller.outer_loop), AdrcSpeedController)


def _latching_loop(controller: DriveController) -> LatchingLoop | None:
    """The controller's outer loop if it latches a fault the host watches (a position loop's
    or velocity mode's following error)."""
    outer = controller.outer_loop
    return outer if isinstance(outer, LatchingLoop) else None


def _position_loop(controller: DriveController) -> PositionLoop | None:
    """The controller's position loop, whose count and limit the trace records."""
    outer = controller.outer_loop
    return outer if isinstance(outer, PositionLoop) else None
