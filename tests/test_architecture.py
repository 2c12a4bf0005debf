"""The dependency direction of docs/design.md, checked by parsing every module's imports.

cli -> (drive, sim_backend) -> can_protocol; drive never imports sim_backend or cli;
cli.web (the live view's server and loop threads) imports no other part of cli;
can_protocol imports neither drive nor sim_backend; drive's cores (everything but its bus
runners) import neither python-can, nor threads, nor the clock. The library (drive,
can_protocol, sim_backend) imports nothing of benchmarks/, and what ``drive bench`` calls
there reaches back into cli neither by import nor by a process it starts.

A module that a process is started with (``[sys.executable, "-m", "cli.main", ...]``) counts
as imported: the dependency is the same, and an import test that missed it would let the
library drive the CLI.
"""

from __future__ import annotations

import ast
import itertools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# drive has no runner of its own: can_protocol.runner moves frames for every node.
DRIVE_RUNNERS: set[str] = set()
CORE_FORBIDDEN = {"can", "threading", "time", "asyncio", "multiprocessing", "socket"}


def imports_of(path: Path) -> set[str]:
    """Absolute imports, and the modules run with ``-m`` in an argument list."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.List | ast.Tuple):
            names.update(spawned_modules(node.elts))
    return names


def spawned_modules(elements: list[ast.expr]) -> set[str]:
    """The X of every ``"-m", "X"`` pair of string constants in an argument list."""
    return {
        b.value
        for a, b in itertools.pairwise(elements)
        if isinstance(a, ast.Constant)
        and a.value == "-m"
        and isinstance(b, ast.Constant)
        and isinstance(b.value, str)
    }


def module_file(name: str) -> Path | None:
    """The file of a module of this repository, or None."""
    base = ROOT.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def benchmark_modules_of(path: Path) -> set[Path]:
    """The files of benchmarks/ that a module imports (``from benchmarks import perf`` too)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = {n for n in imports_of(path) if top(n) == "benchmarks"}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and top(node.module) == "benchmarks":
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return {f for f in map(module_file, names) if f is not None}


def bench_harness() -> set[Path]:
    """The modules of benchmarks/ that cli imports, and the ones they import in turn."""
    seen: set[Path] = set()
    todo = [f for path in modules("cli") for f in benchmark_modules_of(path)]
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            todo += benchmark_modules_of(f)
    return seen


def modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def top(name: str) -> str:
    return name.split(".")[0]


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("drive", {"sim_backend", "cli", "benchmarks"}),
        ("can_protocol", {"drive", "sim_backend", "cli", "benchmarks"}),
        ("sim_backend", {"cli", "benchmarks"}),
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


def test_what_drive_bench_calls_reaches_back_into_cli_neither_by_import_nor_process() -> None:
    harness = bench_harness()
    assert ROOT / "benchmarks" / "perf.py" in harness
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in sorted(harness)
        for name in imports_of(path)
        if top(name) == "cli"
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
    probe.write_text(
        "import can\nfrom sim_backend.plant import PmsmPlant\nfrom . import x\n"
        "subprocess.run([sys.executable, '-m', 'cli.main', 'run'])\n"
        "argv = (sys.executable, '-m', 'benchmarks.echo')\n"
        "typer.Option('--message', '-m', help='x')\n"
    )
    assert imports_of(probe) == {"can", "sim_backend.plant", "cli.main", "benchmarks.echo"}
