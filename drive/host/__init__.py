"""The host side of a drive: the host node on the bus, its supervisor and CiA 402 handshake,
several axes under one supervisor, and the trace a run records.
"""

from drive.host.axes import AxesSupervisor, OnFault, faulted, group_hosts, group_sizes
from drive.host.cia402 import PendingRequest, next_request_towards
from drive.host.group import SetpointGroup
from drive.host.node import (
    FAULT_STOP_FRAMES,
    CommandRefused,
    HostConfig,
    HostNode,
    HostReport,
    Refusal,
)
from drive.host.supervisor import (
    Command,
    FaultPolicy,
    Heard,
    LossCount,
    Supervisor,
    SupervisorConfig,
)
from drive.host.trace import (
    DIGITS,
    POSITION_COLUMNS,
    POSITION_DIGITS,
    SIGNALS,
    TORQUE_COLUMNS,
    Trace,
    TraceRecorder,
)

__all__ = [
    "DIGITS",
    "FAULT_STOP_FRAMES",
    "POSITION_COLUMNS",
    "POSITION_DIGITS",
    "SIGNALS",
    "TORQUE_COLUMNS",
    "AxesSupervisor",
    "Command",
    "CommandRefused",
    "FaultPolicy",
    "Heard",
    "HostConfig",
    "HostNode",
    "HostReport",
    "LossCount",
    "OnFault",
    "PendingRequest",
    "Refusal",
    "SetpointGroup",
    "Supervisor",
    "SupervisorConfig",
    "Trace",
    "TraceRecorder",
    "faulted",
    "group_hosts",
    "group_sizes",
    "next_request_towards",
]
