"""The project's one error tree, as python-can's ``can/exceptions.py``; ``cli.exitcodes`` maps
each branch to an exit code (docs/design.md, Exit codes). It lives here, in the bottom package,
because can_protocol raises from it and imports neither drive nor sim_backend::

    DriveError                  an error of this project; outside a branch, a bug (exit 1)
     +-- InvalidInput           bad input: a file, an option, a value; nothing energised (2)
     +-- CannotRun              the command cannot start or go on; the power stage off (2)
     |    +-- BusError          the bus cannot be opened, or it failed
     +-- DriveFault             the drive faulted (3)
"""

from __future__ import annotations


class DriveError(Exception):
    """Base class of every error this project raises (``except DriveError`` takes them all)."""


class InvalidInput(DriveError, ValueError):
    """Bad input: a file, an option or a value that cannot be used; the message is one line
    naming it. A ``ValueError`` too, as the validation it replaces."""


class CannotRun(DriveError, RuntimeError):
    """The command cannot start (a missing dependency) or go on (commissioning stopped); the
    power stage is off and the message says why."""


class BusError(CannotRun):
    """The bus cannot be opened, or it failed during the run."""


class DriveFault(DriveError, RuntimeError):
    """The drive faulted: reported, or found by the host."""
