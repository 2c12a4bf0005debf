"""The exit codes of every ``drive`` command, and the one map from the error tree to them (light:
the console script reads them before the heavy imports)."""

from __future__ import annotations

from functools import cache

OK = 0
"""Completed with no fault."""
INTERNAL_ERROR = 1
"""A bug: an exception nothing expected (one line on stderr; please report it)."""
BAD_INPUT = 2
"""Bad input or cannot start: one line on stderr, nothing energised."""
FAULT = 3
"""The drive faulted or the run was unstable; the JSON's ``outcome`` says which."""
INTERRUPTED = 130
"""Interrupted (Ctrl-C, SIGTERM), the power stage switched off first."""

EPILOG = (
    "Exit codes: 0 completed with no fault; 2 bad input or cannot start (one line on stderr,"
    " nothing energised); 3 the drive faulted or the run was unstable (the JSON's outcome says"
    " which); 130 interrupted, the power stage switched off first."
)
"""The exit codes as ``--help`` shows them."""


@cache
def _exit_codes() -> dict[type[BaseException], int]:
    # Imported when an error is mapped: can_protocol is not light, and the map is only needed
    # once a command has run (and imported it).
    from can_protocol.errors import CannotRun, DriveFault, InvalidInput

    return {
        InvalidInput: BAD_INPUT,
        CannotRun: BAD_INPUT,
        DriveFault: FAULT,
    }


def exit_code_of(exc: BaseException) -> int | None:
    """The exit code of an error of the tree (``can_protocol.errors``): that of its nearest
    class in the map, walking its method resolution order; None for any other exception, and
    for a ``DriveError`` outside the branches (a bug, reported as one)."""
    codes = _exit_codes()
    return next((codes[cls] for cls in type(exc).__mro__ if cls in codes), None)
