"""``drive --help`` lists every command without importing any (lazy loading), ``-h`` and
``--version``."""

from __future__ import annotations

import inspect
import json
import re
import subprocess
import sys
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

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


def _help_texts(command: Any, path: tuple[str, ...]) -> Iterator[tuple[tuple[str, ...], str]]:
    for text in (command.help, command.epilog, *(getattr(p, "help", None) for p in command.params)):
        if text:
            yield path, text
    for name, sub in getattr(command, "commands", {}).items():
        yield from _help_texts(sub, (*path, name))


_BRACKETED = re.compile(r"\[[^\[\]\s\\]+\]")


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_bracketed_word_of_a_help_text_is_shown(name: str) -> None:
    """``[axes]``, ``[tuning]``: rich would read them as markup and drop them."""
    from typer.testing import CliRunner

    from cli.main import app

    wanted: dict[tuple[str, ...], set[str]] = {}
    for path, text in _help_texts(load_command(name), (name,)):
        # The source's words: a backslash rich needs before a bracket is not part of them.
        wanted.setdefault(path, set()).update(_BRACKETED.findall(text.replace("\\[", "[")))
    for path, words in wanted.items():
        out = CliRunner().invoke(app, [*path, "--help"], terminal_width=200).output
        assert "Usage:" in out, path
        for word in words:
            assert word in out, (path, word)


def _option_help(command: str, option: str) -> str:
    return next(p.help for p in load_command(command).params if option in p.opts)


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_controller_help_names_every_preset(command: str) -> None:
    from drive.control import PRESETS

    shown = _option_help(command, "--controller")
    assert [name for name in PRESETS if name not in shown] == []


def test_run_out_help_names_the_files_a_run_writes(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    res = CliRunner().invoke(
        app, ["run", "--speed", "100", "--duration", "0.01", "--out", str(tmp_path)]
    )
    assert res.exit_code == 0, res.output
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written and [n for n in written if n not in _option_help("run", "--out")] == []


def test_a_channel_name_is_printed_as_written_not_as_an_emoji() -> None:
    # rich turns ``:ab:`` into an emoji by default: an IPv6 group such as ff11::7079:ab:1
    # became "ff11::7079🆎1" on the `bus:` line
    from cli.common import stderr

    with stderr.capture() as captured:
        stderr.print("bus: udp_multicast ff11::7079:ab:1")
    assert "ff11::7079:ab:1" in captured.get()
