"""The `drive` command line."""

from __future__ import annotations

import typer

from cli import bench
from cli.commission import commission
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


if __name__ == "__main__":
    app()
