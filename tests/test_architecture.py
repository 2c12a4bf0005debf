"""The dependency direction of docs/design.md, checked by parsing every module's imports.

cli -> (drive, sim_backend) -> can_protocol; drive never imports sim_backend or cli;
cli.web (the live view's server and loop threads) imports no other part of cli;
can_protocol imports neither drive nor sim_backend; drive's cores (everything but its bus
runners) import neither python-can, nor threads, nor the clock.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# drive has no runner of its own: can_protocol.runner moves frames for every node.
DRIVE_RUNNERS: set[str] = set()
CORE_FORBIDDEN = {"can", "threading", "time", "asyncio", "multiprocessing", "socket"}


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def top(name: str) -> str:
    return name.split(".")[0]


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("drive", {"sim_backend", "cli"}),
        ("can_protocol", {"drive", "sim_backend", "cli"}),
        ("sim_backend", {"cli"}),
    ],
)
def test_dependency_direction(package: str, forbidden: set[str]) -> None:
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in modules(package)
        for name in imports_of(path)
        if top(name) in forbidden
    ]
    assert not offenders, offenders


def test_the_web_view_imports_no_other_part_of_cli() -> None:
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in modules("cli/web")
        for name in imports_of(path)
        if top(name) == "cli" and not name.startswith("cli.web")
    ]
    assert not offenders, offenders


def test_drive_cores_do_no_io() -> None:
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in modules("drive")
        if path.stem not in DRIVE_RUNNERS
        for name in imports_of(path)
        if top(name) in CORE_FORBIDDEN
    ]
    assert not offenders, offenders


def test_the_checker_sees_imports(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text("import can\nfrom sim_backend.plant import PmsmPlant\nfrom . import x\n")
    assert imports_of(probe) == {"can", "sim_backend.plant"}
