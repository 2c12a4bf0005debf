"""The typer application ``drive``: every command, registered once, each loaded when used.

A command's module (numpy, scipy, matplotlib, python-can, cantools: seconds on a loaded machine)
is imported only when that command runs or shows its own help; ``drive --help`` lists the
commands from the summaries below, which ``tests/test_help.py`` checks against each command's
docstring.
"""

from __future__ import annotations

import importlib
import re
from importlib import metadata
from typing import Annotated, Any

import typer
from typer.core import TyperGroup
from typer.main import get_command

from cli import interrupts
from cli.exitcodes import EPILOG, exit_code_of

COMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("cli.run", "run", "Run the control loop for a scenario and report its metrics."),
    "sim": (
        "cli.sim",
        "sim",
        "Run the simulated ECU and dynamometer on a bus until stopped (Ctrl-C or --duration).",
    ),
    "commission": (
        "cli.commission",
        "commission",
        "Identify R, L, psi_f, J, B and the encoder offset over the bus; write the motor file.",
    ),
    "conformance": (
        "cli.conformance",
        "conformance",
        "Test an ECU against docs/protocol.md; exit 0 only when every check passes.",
    ),
    "dbc": (
        "cli.dbc",
        "dbc",
        "Print the DBC describing every frame on the bus, or write it with --out.",
    ),
    "dump": (
        "cli.dump",
        "dump",
        "Listen to a bus and decode every frame: live table, CSV of signals, raw log.",
    ),
    "decode": (
        "cli.decode",
        "decode",
        "Decode a python-can log file (.log, .asc, .blf, ...) through the DBC into a CSV.",
    ),
    "plot": (
        "cli.plot_csv",
        "plot",
        "Plot a dump CSV, a run's trace.csv or a python-can log over time.",
    ),
    "sweep": (
        "cli.sweep",
        "sweep",
        "Run a scenario over a grid of plant/model parameter ratios and map the results.",
    ),
    "dashboard": (
        "cli.dashboard",
        "dashboard",
        "Serve a live dashboard of the drive on 127.0.0.1 (the URL is printed on stdout).",
    ),
    "bench": ("cli.bench", "app", "Benchmarks: the paper's experiments and the stack's speed."),
}
"""name -> (module, attribute: a command function or a typer sub-application, summary)."""


def load_command(name: str) -> Any:
    """The click command ``name``, importing its module."""
    module, attribute, _ = COMMANDS[name]
    obj = getattr(importlib.import_module(module), attribute)
    if not isinstance(obj, typer.Typer):
        # A typer application of one command and no callback is that command itself.
        single = typer.Typer(pretty_exceptions_enable=False, add_completion=False)
        single.command(name, epilog=EPILOG)(obj)
        obj = single
    command = get_command(obj)
    command.name = name
    _plain_metavars(command)
    _literal_brackets(command)
    return command


def _literal_brackets(command: Any) -> None:
    """Help shown as written: rich would read ``[axes]`` or ``[tuning]`` in a help text as
    markup and drop it, so every square bracket of a help text is escaped for rich."""
    from rich.markup import escape

    command.help = escape(command.help) if command.help else command.help
    command.epilog = escape(command.epilog) if command.epilog else command.epilog
    for param in command.params:
        if getattr(param, "help", None):
            param.help = escape(param.help)
    for sub in getattr(command, "commands", {}).values():
        _literal_brackets(sub)


def _plain_metavars(command: Any) -> None:
    """Help that says what to type: a flag takes no value (typer would show ``<bool>``), and a
    repeatable option one value each time (``<str>...``, not ``<list[str]>``)."""
    ctx = command.context_class(command)
    show_help_bare(command)
    for param in command.params:
        if not isinstance(param, typer.core.TyperOption) or param.metavar is not None:
            continue
        if param.is_flag:
            param.metavar = ""
        elif param.multiple:
            shown = param.display_type_rich(ctx) or ""
            param.metavar = re.sub(r"^<list\[(.*)\]>$", r"<\1>...", shown)
    for sub in getattr(command, "commands", {}).values():
        _plain_metavars(sub)


def show_help_bare(command: Any) -> None:
    """``--help``/``-h`` shown as a flag: click makes that option when help is asked for,
    with the context's names, so it is marked as it is made."""
    made = command.get_help_option

    def get_help_option(ctx: Any) -> Any:
        option = made(ctx)
        if option is not None:
            option.metavar = ""
        return option

    command.get_help_option = get_help_option


class _Summary(typer.core.TyperCommand):
    """What the command list of ``drive --help`` needs of a command: its name and summary."""


class LazyGroup(TyperGroup):
    """A group whose commands are imported when one is looked up to run, not to be listed."""

    _listing = False

    def list_commands(self, ctx: Any) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        if cmd_name not in COMMANDS:
            return None
        if self._listing:
            return _Summary(name=cmd_name, help=COMMANDS[cmd_name][2])
        return load_command(cmd_name)

    def invoke(self, ctx: Any) -> Any:
        """Run the command: signals raise from here on (``cli.interrupts``), and one that no
        command handled reaches the console script, not typer (which would exit silently). An
        error of the tree is one line on stderr and its exit code (``cli.exitcodes.exit_code_of``):
        here, so that typer's test runner, which calls the application, sees it as well."""
        try:
            interrupts.command_starts()
            return super().invoke(ctx)
        except KeyboardInterrupt as exc:
            if interrupts.installed():
                raise interrupts.Interrupted() from exc
            raise
        except Exception as exc:
            code = exit_code_of(exc)
            if code is None:
                raise
            from cli.common import error_line

            error_line(str(exc))
            raise typer.Exit(code) from exc

    def get_help_option(self, ctx: Any) -> Any:
        option = super().get_help_option(ctx)
        if option is not None:
            option.metavar = ""  # a flag, as every command's (``show_help_bare``)
        return option

    def format_help(self, ctx: Any, formatter: Any) -> None:
        self._listing = True
        try:
            super().format_help(ctx, formatter)
        finally:
            self._listing = False


def _version(value: bool) -> None:
    if value:
        typer.echo(f"drive (pmsm-drive) {metadata.version('pmsm-drive')}")
        raise typer.Exit()


app = typer.Typer(
    cls=LazyGroup,
    epilog=EPILOG,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_version,
            is_eager=True,
            metavar="",
            help="Print the version and exit.",
        ),
    ] = False,
) -> None:
    """PMSM drive supervisor over CAN: commission, run, supervise and observe a drive."""
