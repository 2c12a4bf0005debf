"""The console script ``drive`` (``cli.main:main``).

This module imports only the standard library at the top: the application's imports (numpy,
scipy, matplotlib, python-can: seconds on a loaded machine) run inside ``main``, whose first act
is to take SIGINT and SIGTERM (``cli.interrupts``), so that a Ctrl-C at any moment is an
interruption like any other (the power stage off if it was on, exit 130, one line), not a
traceback or a broken import.
"""

from __future__ import annotations

import sys
from typing import Any

from cli import exitcodes, interrupts


def _line(message: str) -> None:
    print(message, file=sys.stderr)


def main() -> None:
    """Run ``drive``; every way out is one line on stderr at most and an exit code of
    ``cli.exitcodes``."""
    interrupts.install()
    try:
        code = _main()
        if interrupts.pending():  # held while the command line was parsed (``--help``)
            raise KeyboardInterrupt
    except (KeyboardInterrupt, interrupts.Interrupted):
        interrupts.ignore()
        _line("interrupted")
        code = exitcodes.INTERRUPTED
    interrupts.ignore()
    sys.exit(code)


def _main() -> int:
    # Typer carries its own copy of click; its exceptions are the ones the parser raises.
    import typer
    from typer._click import exceptions as click_exceptions

    from cli.app import app

    try:
        code = app(standalone_mode=False)
    except click_exceptions.NoArgsIsHelpError:
        return exitcodes.OK  # the help has been printed
    except click_exceptions.UsageError as exc:
        where = exc.ctx.command_path if exc.ctx is not None else "drive"
        _line(f"error: {exc.format_message()} (see {where} --help)")
        return exitcodes.BAD_INPUT
    except typer.Abort:  # end of input at a prompt
        _line("aborted")
        return exitcodes.BAD_INPUT
    except BrokenPipeError:  # `drive dbc | head`: the reader has gone, nothing to say
        return exitcodes.OK
    except interrupts.Interrupted:
        raise
    except Exception as exc:
        detail = " ".join(str(exc).split()) or "no detail"
        _line(f"internal error ({type(exc).__name__}: {detail}); please report it")
        return exitcodes.INTERNAL_ERROR
    return code if isinstance(code, int) else exitcodes.OK


def __getattr__(name: str) -> Any:
    # `from cli.main import app` (tests, typer's CliRunner) without importing it for `main`.
    if name == "app":
        from cli.app import app

        return app
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


if __name__ == "__main__":
    main()
