"""The `drive` command line."""

from __future__ import annotations

import sys

import typer

# Typer carries its own copy of click; its exceptions are the ones the parser raises.
from typer._click import exceptions as click_exceptions

from cli import bench
from cli.commission import commission
from cli.dashboard import dashboard
from cli.dbc import dbc
from cli.dump import dump
from cli.plot_csv import plot
from cli.run import run
from cli.sim import sim
from cli.sweep import sweep

app = typer.Typer(
    help="PMSM drive supervisor over CAN: commission, run, supervise and observe a drive.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(bench.app, name="bench")
app.command("run")(run)
app.command("sim")(sim)
app.command("commission")(commission)
app.command("dbc")(dbc)
app.command("dump")(dump)
app.command("plot")(plot)
app.command("sweep")(sweep)
app.command("dashboard")(dashboard)


def main() -> None:
    """The console script: click's usage errors become one line and exit code 2."""
    try:
        code = app(standalone_mode=False)
    except click_exceptions.NoArgsIsHelpError:
        sys.exit(0)  # the help has been printed
    except click_exceptions.UsageError as exc:
        where = exc.ctx.command_path if exc.ctx is not None else "drive"
        print(f"error: {exc.format_message()} (see {where} --help)", file=sys.stderr)
        sys.exit(2)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
