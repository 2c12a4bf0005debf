"""Value tables of the protocol: CiA 402 states and commands, fault codes.

These numbers are on the wire (DBC ``VAL_`` tables); their names are contracts (docs/design.md).
"""

from __future__ import annotations

from enum import IntEnum


class State(IntEnum):
    """CiA 402 power drive system states, as sent in ``Status.state``."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


class Request(IntEnum):
    """CiA 402 device-control commands, as sent in ``Control.request``."""

    SHUTDOWN = 0
    SWITCH_ON = 1
    ENABLE_OPERATION = 2
    DISABLE_VOLTAGE = 3
    QUICK_STOP = 4
    FAULT_RESET = 5
    DISABLE_OPERATION = 6


class Fault(IntEnum):
    """Fault codes, as sent in ``Status.fault``."""

    NONE = 0
    OVERCURRENT = 1
    OVERSPEED = 2
    OVERVOLTAGE = 3
    UNDERVOLTAGE = 4
    WATCHDOG = 5
    E2E = 6
    ENCODER = 7
    HOST_HEARTBEAT_LOST = 8
    FEEDBACK_LOST = 9
    INTERNAL = 10
    SECOND_MASTER = 11
    """Another node sends this node's host commands (VoltageCommand, Control, HostHeartbeat)."""
    SETPOINT_TIMEOUT = 12
    """Drive placement: no valid ``CurrentSetpoint`` for the configured timeout while enabled."""


class HostState(IntEnum):
    """Host supervisor states, as sent in ``HostHeartbeat.state``."""

    STARTING = 0
    HANDSHAKE = 1
    RUNNING = 2
    STOPPING = 3
    STOPPED = 4
    FAULT = 5


class ConfigOp(IntEnum):
    """What a ``ConfigRequest`` asks of the ECU's configuration table."""

    READ = 0
    WRITE = 1
    COMMIT = 2


class IdentifyOp(IntEnum):
    """What an ``IdentifyRequest`` asks of a board that identifies the motor on its own clock;
    ``REPORT`` is the board's own ``IdentifyValue`` (docs/protocol.md, "Board identification")."""

    READ = 0
    WRITE = 1
    START = 2
    REPORT = 3


class IdentifyStatus(IntEnum):
    """The board's answer in ``IdentifyValue.status``: a request's outcome, or (``REPORT``)
    how the identification stands."""

    OK = 0
    UNKNOWN_INDEX = 1
    OUT_OF_RANGE = 2
    LOCKED = 3
    """A write or start with the power stage on, or while an identification runs."""
    NOT_READY = 4
    """A result read before the identification has finished."""
    STEP_FAILED = 5
    """The running step's own check failed."""
    CURRENT_LIMIT = 6
    SPEED_LIMIT = 7
    STEP_TIMEOUT = 8
    STOPPED = 9
    """The power stage went off (a request, a fault) before the last step finished."""


class ConfigStatus(IntEnum):
    """The ECU's answer to a ``ConfigRequest``, as sent in ``ConfigValue.status``."""

    OK = 0
    UNKNOWN_INDEX = 1
    OUT_OF_RANGE = 2
    LOCKED = 3
    """A write or commit while the power stage is on."""
    MISMATCH = 4
    """A commit whose CRC-32 differs from the ECU's over its table."""
    INCOMPLETE = 5
    """A commit with indexes not written since the last commit."""
    UNSUPPORTED = 6
    """A placement or scheme outside the board's capability bits."""
