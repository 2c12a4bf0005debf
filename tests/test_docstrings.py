"""Module docstrings are short and the file formats are written out once, in docs/.

A module's docstring says what the module is in at most ``MAX_LINES`` lines; the narrative (why,
how, the format of a file) lives in a page of docs/, where it is written once and linked from
elsewhere.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from drive.files.motor_file import ENCODER_RANGES, INVERTER_RANGES, LIMITS_RANGES, MOTOR_RANGES
from drive.files.tuning_file import KEYS as TUNING_KEYS

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("drive", "can_protocol", "sim_backend", "cli", "benchmarks")
MAX_LINES = 10
LONG_ALLOWED = {
    # The project's conventions (units, symbols, frames, time, parameters, cores) are written
    # once, there, where every module of drive is read against them.
    "drive/__init__.py",
}
MOTOR_KEYS = {*MOTOR_RANGES, *ENCODER_RANGES, *INVERTER_RANGES, *LIMITS_RANGES}


def docstring_lines(path: Path) -> int:
    doc = ast.get_docstring(ast.parse(path.read_text(), filename=str(path)), clean=False)
    return 0 if doc is None else len(doc.strip("\n").splitlines())


def module_paths() -> list[Path]:
    return sorted(p for package in PACKAGES for p in (ROOT / package).rglob("*.py"))


def test_module_docstrings_are_short() -> None:
    long = [
        f"{rel}: {n} lines"
        for path in module_paths()
        if (rel := path.relative_to(ROOT).as_posix()) not in LONG_ALLOWED
        and (n := docstring_lines(path)) > MAX_LINES
    ]
    assert not long, long


def test_the_exception_is_still_needed() -> None:
    """An entry of LONG_ALLOWED that became short is one to remove."""
    assert all(docstring_lines(ROOT / rel) > MAX_LINES for rel in LONG_ALLOWED)


def keys_written_out(text: str, keys: set[str]) -> set[str]:
    """The keys a text lists as a format: as a Markdown table's cell (`` | `key` | ``, also
    `` `L` (or `L_d` and `L_q`) ``) or as a TOML assignment at the start of a line."""
    rows = (line for line in text.splitlines() if line.lstrip().startswith("|"))
    cells = {key for row in rows for key in re.findall(r"\|\s*`(\w+)`", row)}
    assignments = set(re.findall(r"^\s*(\w+)\s*=", text, flags=re.MULTILINE))
    return (cells | assignments) & keys


def formats_written_out(keys: set[str]) -> list[str]:
    """Every doc page and module docstring that writes out more than half of the keys."""
    texts = {p.relative_to(ROOT).as_posix(): p.read_text() for p in (ROOT / "docs").glob("*.md")}
    for path in module_paths():
        doc = ast.get_docstring(ast.parse(path.read_text()))
        texts[path.relative_to(ROOT).as_posix()] = doc or ""
    return sorted(
        rel for rel, text in texts.items() if len(keys_written_out(text, keys)) * 2 > len(keys)
    )


def test_the_motor_file_format_is_written_once_in_inputs_md() -> None:
    assert formats_written_out(MOTOR_KEYS) == ["docs/inputs.md"]


def test_the_tuning_file_format_is_written_once_in_tuning_md() -> None:
    assert formats_written_out(set(TUNING_KEYS)) == ["docs/tuning.md"]


def test_the_checks_see_a_copy(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text('"""One.\n\n2\n3\n4\n5\n6\n7\n8\n9\n10\n11\n"""\n')
    assert docstring_lines(probe) == 12
    toml = "[motor]\nR = 1.0\n  L = 2.0 # H\npsi_f = 0.1\n"
    table = "| `[motor]` | `R` | ohm |\n| | `L` (or `L_d` and `L_q`) | H |\nsee `psi_f`\n"
    assert keys_written_out(toml, MOTOR_KEYS) == {"R", "L", "psi_f"}
    assert keys_written_out(table, MOTOR_KEYS) == {"R", "L"}
