"""Ctrl-C and SIGTERM for the console script, from its first line on (standard library only).

A signal must not raise where it lands. A ``KeyboardInterrupt`` in the middle of an import
leaves a C extension half initialised (measured: "ImportError: initialization failed", and
"Fatal Python error" at exit); typer turns one raised while it parses or loads a command into
a silent exit 130. So ``install`` gives SIGINT and SIGTERM one handler: until the command starts
(``command_starts``), and inside any import, it only notes the signal (and looks again
``RECHECK_S`` later, by SIGALRM, until the import is over); elsewhere it raises
``KeyboardInterrupt`` there, which the commands' ways out turn into the power stage off, then
exit 130 and one line.
"""

from __future__ import annotations

import signal
from types import FrameType

RECHECK_S = 0.005
"""How soon a signal held during an import is looked at again, s."""

_installed: list[bool] = []
_held: list[int] = []
"""The signal held (at most one: they all mean stop)."""
_started: list[bool] = []


class Interrupted(Exception):
    """A ``KeyboardInterrupt`` that no command handled: the console script says so and exits
    130 (an ``Exception``, so that typer hands it on instead of exiting silently)."""


def install() -> None:
    """SIGINT and SIGTERM (and SIGALRM, the look again) to the handler, whatever they were."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM):
        signal.signal(signum, _handle)
    _installed[:] = [True]


def command_starts() -> None:
    """The command line is parsed and a command about to run: from here on a signal raises
    (outside imports); one held until now raises at once."""
    _started[:] = [True]
    if _held:
        _held.clear()
        raise KeyboardInterrupt


def installed() -> bool:
    """Whether ``install`` ran in this process (the console script, not a test's runner)."""
    return bool(_installed)


def pending() -> bool:
    """Whether a signal is held, not raised yet."""
    return bool(_held)


def ignore() -> None:
    """SIGINT and SIGTERM ignored from now on (the work is over: a signal could only turn the
    exit into a traceback)."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, signal.SIG_IGN)


def _importing(frame: FrameType | None) -> bool:
    """Whether ``frame`` runs inside an import (importlib's frames are among its callers)."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib."):
            return True
        frame = frame.f_back
    return False


def _handle(signum: int, frame: FrameType | None) -> None:
    if signum == signal.SIGALRM and not _held:
        return
    if not _started:
        if not _held:
            _held.append(signum)
        return  # command_starts raises it
    if _importing(frame):
        if not _held:
            _held.append(signum)
        signal.setitimer(signal.ITIMER_REAL, RECHECK_S)
        return
    _held.clear()
    raise KeyboardInterrupt
