"""The typer application ``drive``: every command, registered once."""

from __future__ import annotations

import typer

from cli import bench
from cli.commission import commission
from cli.conformance import conformance
from cli.dashboard import dashboard
from cli.dbc import dbc
from cli.dump import dump
from cli.exitcodes import EPILOG
from cli.plot_csv import plot
from cli.run import run
from cli.sim import sim
from cli.sweep import sweep

app = typer.Typer(
    help="PMSM drive supervisor over CAN: commission, run, supervise and observe a drive.",
    epilog=EPILOG,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(bench.app, name="bench")
for name, command in (
    ("run", run),
    ("sim", sim),
    ("commission", commission),
    ("conformance", conformance),
    ("dbc", dbc),
    ("dump", dump),
    ("plot", plot),
    ("sweep", sweep),
    ("dashboard", dashboard),
):
    app.command(name, epilog=EPILOG)(command)
