"""One frozen dataclass per DBC message, with the physical signals in SI units.

The E2E signals (``crc``, ``counter``) are not fields: the codec writes them on encode and
returns the counter beside the message on decode (``codec.Decoded``). Nor are the SecOC
signals of ``Control``, ``HostHeartbeat`` and ``SecuredSetpoint`` (``authenticated``,
``freshness``, ``mac``): the codec sends them as 0 and ``can_protocol.secoc`` writes and
checks them. Field names equal the DBC signal names; the codec checks that at import. Ranges
and resolutions are the DBC's; out-of-range values saturate on encode (``codec.encode``).
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, fields
from typing import Any, TypeAlias

from .values import (
    ConfigOp,
    ConfigStatus,
    Fault,
    HostState,
    IdentifyOp,
    IdentifyStatus,
    Request,
    State,
)


@dataclass(frozen=True, slots=True)
class Feedback:
    """ECU -> host, every period: the samples taken at t_k.

    Parameters
    ----------
    i_a, i_b : float
        Phase currents a and b, A (0.005 A resolution, +-163.84 A).
    encoder_count : int
        Raw encoder position, counts of one mechanical turn (0..2^20 - 1: 20 bits).
    """

    i_a: float
    i_b: float
    encoder_count: int


@dataclass(frozen=True, slots=True)
class VoltageCommand:
    """Host -> ECU, every period: the voltage to apply over [t_(k+1), t_(k+2)).

    Parameters
    ----------
    feedback_counter : int
        Alive counter of the ``Feedback`` k this command answers (0..15).
    u_alpha, u_beta : float
        Stationary-frame voltage references, V (0.02 V resolution, +-655.36 V).
    """

    feedback_counter: int
    u_alpha: float
    u_beta: float


@dataclass(frozen=True, slots=True)
class Control:
    """Host -> ECU, on event: a CiA 402 device-control command.

    Parameters
    ----------
    request : Request
        The command.
    """

    request: Request


@dataclass(frozen=True, slots=True)
class Status:
    """ECU -> host, about 100 Hz and on change.

    Parameters
    ----------
    state : State
        CiA 402 state.
    fault : Fault
        Active fault (``Fault.NONE`` when none).
    u_dc : float
        DC-link voltage, V (0.1 V resolution, 0..6553.5 V).
    missed_deadlines : int
        Periods entered with the power stage on and no valid answer in time, since start,
        saturating at 65535 (a late answer itself counts in ``Diagnostics.late_commands``).
    authentication : int
        1 when the ECU has a key and acts only on authenticated commands (SecOC), else 0.
    configured : int
        1 when a committed configuration table matches the host's (version 3), else 0.
    """

    state: State
    fault: Fault
    u_dc: float
    missed_deadlines: int
    authentication: int = 0
    configured: int = 0


@dataclass(frozen=True, slots=True)
class HostHeartbeat:
    """Host -> ECU, about 100 Hz: the host supervisor is alive.

    Parameters
    ----------
    state : HostState
        Host supervisor state.
    """

    state: HostState


@dataclass(frozen=True, slots=True)
class FreshnessSync:
    """ECU -> host, only with SecOC on: the freshness an authenticated message must exceed.

    Parameters
    ----------
    data_type : int
        Message type of the authenticated message (3 ``Control``, 5 ``HostHeartbeat``, 13
        ``SecuredSetpoint``).
    freshness_value : int
        The last freshness value the ECU accepted for it, from this node (0: none yet).
    """

    data_type: int
    freshness_value: int


@dataclass(frozen=True, slots=True)
class CurrentSetpoint:
    """Host -> ECU, drive placement, every setpoint period: the current loop's reference.

    The ECU's q reference is ``i_q_ref + tau_ff / k_t`` of its configured model; its d
    reference is its own (0, less its field weakening).

    Parameters
    ----------
    a_ff : float
        Planned mechanical acceleration, rad/s^2 (1 rad/s^2 resolution, +-32768 rad/s^2).
    i_q_ref : float
        q-axis current reference, A (0.005 A resolution, +-163.84 A).
    tau_ff : float
        Torque feedforward, N m (0.01 N m resolution, +-327.68 N m).
    """

    a_ff: float
    i_q_ref: float
    tau_ff: float


@dataclass(frozen=True, slots=True)
class GroupSetpoint:
    """Host -> ECUs, drive placement, every setpoint period: the q references of up to four
    axes in one frame (docs/protocol.md, "Group setpoint").

    Group g (the frame's node field) holds nodes 4g-3..4g, slot s node 4g-4+s
    (``group_slot``). Each reference already holds its torque feedforward (``i_q_ref +
    tau_ff / k_t``); no acceleration feedforward is carried.

    Parameters
    ----------
    slots : int
        Bit s-1 set: slot s carries a setpoint (0..15).
    i_q_ref_1, i_q_ref_2, i_q_ref_3, i_q_ref_4 : float
        q-axis current references of slots 1..4, A (1/32 A resolution, -64 .. 63.97 A).
    """

    slots: int
    i_q_ref_1: float
    i_q_ref_2: float
    i_q_ref_3: float
    i_q_ref_4: float


@dataclass(frozen=True, slots=True)
class SecuredSetpoint:
    """Host -> ECU, drive placement with SecOC on, every setpoint period: the authenticated
    current-loop reference, in place of ``CurrentSetpoint`` (docs/protocol.md,
    "Authenticated setpoint").

    Parameters
    ----------
    i_q_ref : float
        q-axis current reference with the torque feedforward folded in (``i_q_ref + tau_ff /
        k_t`` of the configured model), A (0.005 A resolution, +-163.84 A).
    """

    i_q_ref: float


GROUP_SLOTS = 4
"""Axes one ``GroupSetpoint`` carries."""


def group_slot(node_id: int) -> tuple[int, int]:
    """The group (the frame's node field, 1..4) and the slot (1..4) of a node id."""
    return (node_id - 1) // GROUP_SLOTS + 1, (node_id - 1) % GROUP_SLOTS + 1


@dataclass(frozen=True, slots=True)
class TelemetrySpeed:
    """Host telemetry, decimated: speed loop.

    Parameters
    ----------
    speed_rpm, speed_ref_rpm : float
        Mechanical speed and its reference, r/min (0.1 r/min resolution, +-3276.8 r/min).
    f_hat : float
        ADRC total-disturbance estimate, rad/s^2 (0.5 rad/s^2 resolution, +-16384 rad/s^2).
    """

    speed_rpm: float
    speed_ref_rpm: float
    f_hat: float


@dataclass(frozen=True, slots=True)
class TelemetryCurrent:
    """Host telemetry, decimated: rotor-frame currents.

    Parameters
    ----------
    i_d, i_q, i_q_ref : float
        d and q currents and the q reference, A (0.005 A resolution, +-163.84 A).
    """

    i_d: float
    i_q: float
    i_q_ref: float


@dataclass(frozen=True, slots=True)
class TelemetryVoltage:
    """Host telemetry, decimated: rotor-frame voltages and the ADRC observer bandwidth.

    Parameters
    ----------
    u_d, u_q : float
        d and q voltage references, V (0.02 V resolution, +-655.36 V).
    w_c0 : float
        ADRC extended-state observer bandwidth, rad/s (1 rad/s resolution, 0..65535 rad/s).
    """

    u_d: float
    u_q: float
    w_c0: float


@dataclass(frozen=True, slots=True)
class TelemetryObserver:
    """Host telemetry, decimated: disturbance observer outputs.

    Parameters
    ----------
    g_d_hat, g_q_hat : float
        Lumped disturbances of the d and q current equations, A/s (2 A/s resolution,
        +-65536 A/s).
    tau_load_hat : float
        Load-torque estimate, N m (0.01 N m resolution, +-327.68 N m).
    """

    g_d_hat: float
    g_q_hat: float
    tau_load_hat: float


@dataclass(frozen=True, slots=True)
class TelemetryThermal:
    """Host telemetry, decimated, only while the host tracks temperature: the sensorless
    temperature (docs/thermal.md).

    Parameters
    ----------
    r_hat_ratio : float
        Tracked R over the motor file's (its value at ``t_ref_c``) (0.0005 resolution, 0.13 K
        of copper; 0..2.0475).
    psi_f_hat_ratio : float
        Tracked psi_f over the motor file's (0.0001 resolution, 0..6.5535).
    t_winding_hat, t_magnet_hat_c : float
        Estimated winding and magnet temperatures, deg C (1 C resolution, -40..215 C; the
        ratios carry the finer figure).
    current_limit_share : float
        Derated share of the current limit, 1 when not derated (0.005 resolution, 0..1.275).
    """

    r_hat_ratio: float
    psi_f_hat_ratio: float
    t_winding_hat_c: float
    t_magnet_hat_c: float
    current_limit_share: float


@dataclass(frozen=True, slots=True)
class Identity:
    """ECU -> host, at start, on a host's first ``HostHeartbeat`` and every 1 s: who it is.

    Parameters
    ----------
    protocol_version : int
        Protocol version the ECU implements (``PROTOCOL_VERSION``), 0..255.
    watchdog_periods : int
        Consecutive missed deadlines, power stage on, that trip ``WATCHDOG`` (0..63).
    T_s : float
        Control (sampling) period, s (1 us resolution, up to 65.535 ms).
    heartbeat_timeout : float
        Longest ``HostHeartbeat`` gap before ``HOST_HEARTBEAT_LOST``, s (0.1 ms resolution).
    placements : int
        Capability bits (version 3): bit 0 host placement, bit 1 drive placement, bit 3 the
        board identifies the motor on its own clock (``IdentifyRequest``).
    schemes : int
        Capability bits of the drive placement's current loop (version 3): bit 0 baseline
        deadbeat, bit 1 deadbeat with the adaptive disturbance observer.
    """

    protocol_version: int
    watchdog_periods: int
    T_s: float
    heartbeat_timeout: float
    placements: int = 0
    schemes: int = 0


@dataclass(frozen=True, slots=True)
class Limits:
    """ECU -> host, with ``Identity``: the electrical trip thresholds the ECU supervises.

    Parameters
    ----------
    i_max : float
        Overcurrent trip, A phase peak (0.01 A resolution, up to 655.35 A).
    u_dc_min, u_dc_max : float
        Under- and overvoltage trips of the measured DC link, V (0.1 V resolution).
    """

    i_max: float
    u_dc_min: float
    u_dc_max: float


@dataclass(frozen=True, slots=True)
class Encoder:
    """ECU -> host, with ``Identity``: encoder resolution and the overspeed trip.

    Parameters
    ----------
    counts_per_rev : int
        Encoder counts of one mechanical turn (``Feedback.encoder_count`` < this).
    speed_max_rpm : float
        Overspeed trip, r/min mechanical (1 r/min resolution).
    group_setpoint : int
        1 when the ECU also takes its drive-placement setpoint from ``GroupSetpoint``
        (version 3), else 0.
    """

    counts_per_rev: int
    speed_max_rpm: float
    group_setpoint: int = 0


@dataclass(frozen=True, slots=True)
class Diagnostics:
    """ECU -> host, every 100 ms: the ECU receiver's counters since start, each modulo 256.

    Parameters
    ----------
    rejected_value : int
        Frames with a correct CRC whose enumerated signal is outside its value table, modulo 16.
    rejected_crc, rejected_counter, rejected_length : int
        Frames rejected, by reason (``codec.Rejection``), modulo 256.
    foreign : int
        Frames with an extended identifier or a standard identifier outside the DBC, seen and
        never acted on (``Receiver.foreign``), modulo 256.
    lost_frames : int
        Frames known lost from accepted alive-counter gaps.
    late_commands : int
        ``VoltageCommand`` frames that answered an older ``Feedback`` or came after their
        deadline.
    """

    rejected_value: int
    rejected_crc: int
    rejected_counter: int
    rejected_length: int
    foreign: int
    lost_frames: int
    late_commands: int


@dataclass(frozen=True, slots=True)
class ConfigRequest:
    """Host -> ECU, on event before enable: read, write or commit the configuration table.

    Parameters
    ----------
    op : ConfigOp
        ``READ``, ``WRITE`` or ``COMMIT``.
    index : int
        Table index (``can_protocol.config.ConfigIndex``); ignored by ``COMMIT``.
    value : int
        The value in the index's table unit (``WRITE``), the table's CRC-32 as a
        two's-complement int32 (``COMMIT``), 0 (``READ``).
    """

    op: ConfigOp
    index: int
    value: int


@dataclass(frozen=True, slots=True)
class ConfigValue:
    """ECU -> host, the answer to each ``ConfigRequest``.

    Parameters
    ----------
    op : ConfigOp
        The request's op.
    index : int
        The request's index.
    status : ConfigStatus
        ``OK`` or why the request was refused.
    value : int
        The index's value as held (``READ``, ``WRITE``); the ECU's CRC-32 of its table
        (``COMMIT``).
    """

    op: ConfigOp
    index: int
    status: ConfigStatus
    value: int


@dataclass(frozen=True, slots=True)
class IdentifyRequest:
    """Host -> ECU, on event: the board's own identification (docs/protocol.md, "Board
    identification"): read or write one index, or start.

    Parameters
    ----------
    op : IdentifyOp
        ``READ``, ``WRITE`` or ``START``.
    index : int
        Index (``can_protocol.identify.IdentifyIndex``); ignored by ``START``.
    value : int
        ``WRITE``: the value's IEEE 754 binary32 bits as a two's-complement int32; else 0.
    """

    op: IdentifyOp
    index: int
    value: int


@dataclass(frozen=True, slots=True)
class IdentifyValue:
    """ECU -> host, the answer to each ``IdentifyRequest``, and (``op`` ``REPORT``) the board's
    progress on each change and with every ``Status``.

    Parameters
    ----------
    op : IdentifyOp
        The request's op, or ``REPORT``.
    index : int
        The request's index; ``REPORT``: the step running (from 0), the plan's length once done.
    status : IdentifyStatus
        The outcome; ``REPORT``: ``OK``, or why the identification stopped.
    value : int
        The index's value as held (binary32 bits); ``REPORT``: the steps in the plan.
    """

    op: IdentifyOp
    index: int
    status: IdentifyStatus
    value: int


@dataclass(frozen=True, slots=True)
class LoadCommand:
    """Bench -> simulated ECU, on event: dynamometer load torque. No E2E protection.

    Parameters
    ----------
    torque_load : float
        Load torque, N m (0.01 N m resolution, +-327.68 N m).
    """

    torque_load: float


Message: TypeAlias = (
    Feedback
    | VoltageCommand
    | Control
    | Status
    | HostHeartbeat
    | FreshnessSync
    | CurrentSetpoint
    | GroupSetpoint
    | SecuredSetpoint
    | TelemetrySpeed
    | TelemetryCurrent
    | TelemetryVoltage
    | TelemetryObserver
    | TelemetryThermal
    | Identity
    | Limits
    | Encoder
    | Diagnostics
    | ConfigRequest
    | ConfigValue
    | IdentifyRequest
    | IdentifyValue
    | LoadCommand
)
"""Any message of the protocol."""

MESSAGE_CLASSES: tuple[type[Message], ...] = (
    Feedback,
    VoltageCommand,
    Control,
    Status,
    HostHeartbeat,
    FreshnessSync,
    CurrentSetpoint,
    GroupSetpoint,
    SecuredSetpoint,
    TelemetrySpeed,
    TelemetryCurrent,
    TelemetryVoltage,
    TelemetryObserver,
    TelemetryThermal,
    Identity,
    Limits,
    Encoder,
    Diagnostics,
    ConfigRequest,
    ConfigValue,
    IdentifyRequest,
    IdentifyValue,
    LoadCommand,
)
"""Every message class; each class name is its DBC message name."""


def _direct_init(cls: type) -> None:
    """Replace a frozen slotted dataclass's ``__init__`` with one that stores each field
    through its slot descriptor, with the same parameters and defaults.

    The dataclass's own ``__init__`` goes through ``object.__setattr__`` per field (that is how
    a frozen class gets past its own ``__setattr__``) and costs about 1.6x as much; a message is
    built for every frame sent. The classes have no ``__post_init__``: the object is the same.
    """
    params, body = [], []
    namespace: dict[str, Any] = {}
    for f in fields(cls):
        namespace[f"_set_{f.name}"] = getattr(cls, f.name).__set__
        if f.default is MISSING:
            params.append(f.name)
        else:
            namespace[f"_default_{f.name}"] = f.default
            params.append(f"{f.name}=_default_{f.name}")
        body.append(f"    _set_{f.name}(self, {f.name})")
    source = f"def __init__(self, {', '.join(params)}):\n" + "\n".join(body) + "\n"
    exec(compile(source, f"<can_protocol.messages:{cls.__name__}>", "exec"), namespace)
    init = namespace["__init__"]
    original = vars(cls)["__init__"]
    init.__qualname__ = original.__qualname__
    init.__doc__ = original.__doc__
    init.__annotations__ = dict(original.__annotations__)
    cls.__init__ = init  # type: ignore[misc]


for _cls in MESSAGE_CLASSES:
    _direct_init(_cls)
