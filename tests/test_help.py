"""``drive --help`` lists every command without importing any (lazy loading), ``-h`` and
``--version``."""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
from importlib import metadata

import pytest

from cli.app import COMMANDS, load_command

HEAVY = ("numpy", "scipy", "matplotlib", "cantools", "can", "drive", "sim_backend")

_PROBE = """
import json, sys
from cli.main import main
try:
    main()
except SystemExit as exc:
    code = exc.code
print(json.dumps({"code": code, "modules": sorted({m.split('.')[0] for m in sys.modules})}),
      file=sys.stderr)
"""


def _drive(*args: str) -> tuple[int, str, list[str]]:
    res = subprocess.run(
        [sys.executable, "-c", _PROBE, *args], capture_output=True, text=True, timeout=60
    )
    probe = json.loads(res.stderr.splitlines()[-1])
    return probe["code"], res.stdout, probe["modules"]


@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_help_lists_every_command_and_imports_none_of_them(flag: str) -> None:
    code, out, modules = _drive(flag)
    assert code == 0
    for name in COMMANDS:
        assert f" {name} " in out
    assert [m for m in HEAVY if m in modules] == []


def test_version_is_the_installed_distributions() -> None:
    code, out, modules = _drive("--version")
    assert code == 0
    assert out.split() == ["drive", "(pmsm-drive)", metadata.version("pmsm-drive")]
    assert [m for m in HEAVY if m in modules] == []


def test_a_command_help_imports_that_command_and_h_works_there() -> None:
    code, out, modules = _drive("dbc", "-h")
    assert code == 0
    assert "dbc [OPTIONS]" in out
    assert "matplotlib" not in modules


@pytest.mark.parametrize("name", list(COMMANDS))
def test_the_listed_summary_is_the_commands_own(name: str) -> None:
    command = load_command(name)
    assert command.name == name
    first_paragraph = " ".join(inspect.cleandoc(command.help).split("\n\n")[0].split())
    assert COMMANDS[name][2] == first_paragraph


def test_help_shows_what_to_type_flags_bare_and_repeatable_options_per_value() -> None:
    from typer.testing import CliRunner

    from cli.main import app

    runner = CliRunner()
    for args in (["--help"], ["run", "--help"], ["bench", "control", "-h"], ["dump", "-h"]):
        out = runner.invoke(app, args, terminal_width=100).output
        assert "Usage:" in out, args
        assert "<bool>" not in out and "<list[" not in out, (args, out)
    assert "<str>..." in runner.invoke(app, ["bench", "control", "-h"], terminal_width=100).output
