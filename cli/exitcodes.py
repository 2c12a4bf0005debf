"""The exit codes of every ``drive`` command (light: the console script reads them before the
heavy imports)."""

from __future__ import annotations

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
