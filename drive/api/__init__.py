"""The Python face of a drive, for scripts and notebooks (docs/api.md).

``Drive`` drives one axis synchronously from any thread, its host's loop in a thread of its
own; ``Drive.on_bus`` opens a bus ECU, ``sim_backend.embedded.embedded_drive`` a simulated one.
``make_torque``, ``make_velocity`` and ``make_move`` build the mode commands, pure.
``run_drive`` runs hosts of a scenario to its end in the caller's thread (`drive run`).
"""

from drive.api.batch import (
    DriveRun,
    Embedded,
    run_drive,
)
from drive.api.commands import (
    ModeCommand,
    MoveCommand,
    MoveFromMotion,
    TorqueCommand,
    VelocityCommand,
    make_move,
    make_torque,
    make_velocity,
    mode_source,
)
from drive.api.drive import Drive, DriveState, bus_host, read_state, switch
from drive.api.loops import BusLoop, CommandedHost, DriveLoop, PacedLockstep, PaceStats, idle_host

__all__ = [
    "BusLoop",
    "CommandedHost",
    "Drive",
    "DriveLoop",
    "DriveRun",
    "DriveState",
    "Embedded",
    "ModeCommand",
    "MoveCommand",
    "MoveFromMotion",
    "PaceStats",
    "PacedLockstep",
    "TorqueCommand",
    "VelocityCommand",
    "bus_host",
    "idle_host",
    "make_move",
    "make_torque",
    "make_velocity",
    "mode_source",
    "read_state",
    "run_drive",
    "switch",
]
