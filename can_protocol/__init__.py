"""The drive's CAN protocol: the DBC, the codec, E2E protection, bus opening and the bus budget.

``drive.dbc`` (in this package) is the single source of truth for every frame; ``codec`` is a
fast encoder/decoder generated from it at import and proved byte-identical to cantools;
``e2e`` holds the CRC8H2F and alive-counter rules; ``bus`` opens python-can buses; ``budget``
computes bus load. Nothing here imports ``drive`` or ``sim_backend``. See ``docs/protocol.md``.
"""

from __future__ import annotations

from .budget import (
    BusBudgetError,
    BusTraffic,
    FrameBits,
    bus_load_percent,
    check_bus_budget,
    frame_bits,
    max_control_rate_hz,
)
from .bus import (
    UDP_MULTICAST_GROUP,
    BusOpenError,
    open_bus,
    resolve_config,
    unique_virtual_channel,
)
from .codec import (
    DATABASE,
    LAYOUT_OF,
    LAYOUTS,
    NO_COUNTER,
    REJECTION_KEYS,
    Decoded,
    MessageLayout,
    Receiver,
    Rejection,
    SignalLayout,
    Transmitter,
    decode,
    encode,
)
from .dbc import (
    DEFAULT_NODE,
    dbc_for_node,
    dbc_text,
    dbc_text_for_node,
    frame_id,
    load_database,
    message_type_of,
    node_of,
)
from .e2e import AliveCounter, CounterCheck, E2EChecker, E2EResult, E2EStatus, crc8, e2e_crc
from .messages import (
    MESSAGE_CLASSES,
    Control,
    Feedback,
    HostHeartbeat,
    LoadCommand,
    Message,
    Status,
    TelemetryCurrent,
    TelemetryObserver,
    TelemetrySpeed,
    TelemetryVoltage,
    VoltageCommand,
)
from .values import Fault, HostState, Request, State

__all__ = [
    "DATABASE",
    "DEFAULT_NODE",
    "LAYOUTS",
    "LAYOUT_OF",
    "MESSAGE_CLASSES",
    "NO_COUNTER",
    "REJECTION_KEYS",
    "UDP_MULTICAST_GROUP",
    "AliveCounter",
    "BusBudgetError",
    "BusOpenError",
    "BusTraffic",
    "Control",
    "CounterCheck",
    "Decoded",
    "E2EChecker",
    "E2EResult",
    "E2EStatus",
    "Fault",
    "Feedback",
    "FrameBits",
    "HostHeartbeat",
    "HostState",
    "LoadCommand",
    "Message",
    "MessageLayout",
    "Receiver",
    "Rejection",
    "Request",
    "SignalLayout",
    "State",
    "Status",
    "TelemetryCurrent",
    "TelemetryObserver",
    "TelemetrySpeed",
    "TelemetryVoltage",
    "Transmitter",
    "VoltageCommand",
    "bus_load_percent",
    "check_bus_budget",
    "crc8",
    "dbc_for_node",
    "dbc_text",
    "dbc_text_for_node",
    "decode",
    "e2e_crc",
    "encode",
    "frame_bits",
    "frame_id",
    "load_database",
    "max_control_rate_hz",
    "message_type_of",
    "node_of",
    "open_bus",
    "resolve_config",
    "unique_virtual_channel",
]
