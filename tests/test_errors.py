"""One error tree (``can_protocol.errors``): every exception class of the project derives from
its base, and ``cli.exitcodes`` maps its branches to exit codes in one place."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import click
import pytest
from typer.testing import CliRunner

import cli.app
from can_protocol.errors import BusError, CannotRun, DriveError, DriveFault, InvalidInput
from cli import exitcodes
from cli.exitcodes import exit_code_of
from drive.commission.steps import CommissionError
from drive.files import MotorFileError
from drive.runtime.bus import BusOff, BusOpenError
from drive.runtime.runner import LockstepStalled

PACKAGES = ("can_protocol", "drive", "sim_backend", "cli")

OUTSIDE_THE_TREE = {
    "cli.interrupts.Interrupted": "a signal, not an error: the console script takes it before"
    " it imports the application, can_protocol included",
    "drive.commission.runner.Stopping": "a way out of the step runner that never leaves its"
    " callers (the host's node, the board's identification)",
}


def project_exceptions() -> list[type[BaseException]]:
    """Every exception class defined in a module of the project's packages."""
    found = []
    for package in PACKAGES:
        root = importlib.import_module(package)
        names = [root.__name__] + [
            m.name for m in pkgutil.walk_packages(root.__path__, prefix=f"{package}.")
        ]
        for name in names:
            module = importlib.import_module(name)
            found += [
                obj
                for _, obj in inspect.getmembers(module, inspect.isclass)
                if issubclass(obj, BaseException) and obj.__module__ == name
            ]
    return found


def test_every_exception_class_of_the_project_derives_from_the_base() -> None:
    classes = project_exceptions()
    assert len(classes) >= 20  # the walk found the modules
    outside = [
        f"{c.__module__}.{c.__qualname__}"
        for c in classes
        if not issubclass(c, DriveError)
        and f"{c.__module__}.{c.__qualname__}" not in OUTSIDE_THE_TREE
    ]
    assert outside == []
    names = {f"{c.__module__}.{c.__qualname__}" for c in classes}
    assert set(OUTSIDE_THE_TREE) <= names  # no stale exemption


@pytest.mark.parametrize(
    ("exc", "code"),
    [
        (InvalidInput("x"), exitcodes.BAD_INPUT),
        (MotorFileError("motor.toml: [motor] R: missing"), exitcodes.BAD_INPUT),
        (CannotRun("x"), exitcodes.BAD_INPUT),
        (CommissionError("x"), exitcodes.BAD_INPUT),
        (BusError("x"), exitcodes.BAD_INPUT),
        (BusOpenError("x", "virtual", "c"), exitcodes.BAD_INPUT),
        (BusOff("x"), exitcodes.BAD_INPUT),
        (DriveFault("x"), exitcodes.FAULT),
        (DriveError("x"), None),  # outside the branches: a bug
        (LockstepStalled("x"), None),
        (ValueError("x"), None),
        (RuntimeError("x"), None),
        (KeyError("x"), None),
    ],
)
def test_each_branch_maps_to_its_exit_code(exc: BaseException, code: int | None) -> None:
    assert exit_code_of(exc) == code


def test_the_mixins_keep_except_value_error_and_runtime_error_working() -> None:
    assert issubclass(InvalidInput, ValueError) and issubclass(CannotRun, RuntimeError)
    assert issubclass(BusOpenError, RuntimeError) and issubclass(MotorFileError, ValueError)


@pytest.fixture
def raising(monkeypatch: pytest.MonkeyPatch) -> list[BaseException]:
    """A command ``boom`` of the application that raises what the list holds."""
    held: list[BaseException] = []

    @click.command("boom")
    def boom() -> None:
        raise held[0]

    monkeypatch.setitem(cli.app.COMMANDS, "boom", ("", "", "Raise."))
    monkeypatch.setattr(cli.app, "load_command", lambda name: boom)
    return held


def test_an_error_of_the_tree_is_one_line_and_its_exit_code(raising: list[BaseException]) -> None:
    raising.append(MotorFileError("m.toml: [motor] R: missing"))
    res = CliRunner().invoke(cli.app.app, ["boom"])
    assert res.exit_code == exitcodes.BAD_INPUT
    assert res.stderr == "error: m.toml: [motor] R: missing\n"  # no markup read in [motor]
    raising[0] = DriveFault("the drive faulted")
    res = CliRunner().invoke(cli.app.app, ["boom"])
    assert (res.exit_code, res.stderr) == (exitcodes.FAULT, "error: the drive faulted\n")


@pytest.mark.parametrize("exc", [KeyError("k"), LockstepStalled("no frame moved for 5 s")])
def test_an_unknown_exception_is_not_swallowed(
    raising: list[BaseException], exc: BaseException
) -> None:
    raising.append(exc)
    res = CliRunner().invoke(cli.app.app, ["boom"])
    assert res.exception is exc  # on to the console script, which reports a bug (exit 1)
    assert res.stderr == ""


def test_a_run_that_faults_ends_with_a_drive_fault() -> None:
    """The report first (stdout), then the one line of the ``DriveFault`` (exit 3): the feedback
    stalls 50 ms into the run, the host latches FEEDBACK_LOST."""
    res = CliRunner().invoke(
        cli.app.app,
        ["run", "--scenario", "load_step", "--duration", "0.2", "--inject", "stall_after_s=0.05"],
    )
    assert res.exit_code == exitcodes.FAULT, res.output
    assert "outcome: fault" in res.stdout
    assert res.stderr.splitlines()[-1] == (
        "error: the run ended fault: FEEDBACK_LOST: no Feedback for 50 ms"
    )
