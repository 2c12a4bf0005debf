"""The dependency direction of docs/design.md, checked by parsing every module's imports.

cli -> (drive, sim_backend) -> can_protocol; drive never imports sim_backend or cli;
cli.web (the live view's server and loop threads) imports no other part of cli;
can_protocol imports neither drive nor sim_backend, and is pure: no python-can, no thread, no
clock. I/O has one place, ``drive.runtime``: it alone constructs python-can buses, and drive's
other modules (the cores) import neither python-can, nor threads, nor the clock, nor the
runtime; ``drive.api``, the Python face, stands above the runtime (a loop thread of its own)
and nothing in drive imports it. The simulator's devices and harnesses (sim_backend) do no
scheduling of their own: no clock, no thread, no signal. The library (drive, can_protocol,
sim_backend) imports nothing of benchmarks/, and what ``drive bench`` calls there reaches back
into cli neither by import nor by a process it starts.

A module that a process is started with (``[sys.executable, "-m", "cli.main", ...]``) counts
as imported: the dependency is the same, and an import test that missed it would let the
library drive the CLI.
"""

from __future__ import annotations

import ast
import itertools
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUNTIME = ROOT / "drive" / "runtime"
API = ROOT / "drive" / "api"
CORE_FORBIDDEN = {"can", "threading", "time", "asyncio", "multiprocessing", "socket"}
SCHEDULING = {"threading", "time", "asyncio", "multiprocessing", "socket", "signal"}
LIBRARY = ("drive", "can_protocol", "sim_backend", "cli", "benchmarks")
# python-can's bus classes: constructing one opens a bus.
BUS_CLASSES = {"Bus", "ThreadSafeBus", "VirtualBus", "BusABC"}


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


def test_the_installed_packages_leave_benchmarks_out() -> None:
    """``benchmarks/`` keeps scripts only: what ``drive bench`` runs is library code."""
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for package in ("drive", "can_protocol", "sim_backend", "cli")
        for path in modules(package)
        for name in imports_of(path)
        if top(name) == "benchmarks"
    ]
    assert not offenders, offenders
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    included = pyproject["tool"]["setuptools"]["packages"]["find"]["include"]
    assert not [p for p in included if p.startswith("benchmarks")], included


# drive's floors, bottom up: a subpackage imports its own modules and the floors below it.
DRIVE_FLOORS = {
    "drive.control": set(),
    "drive.files": {"drive.control"},
    "drive.host": {"drive.control", "drive.files"},
    "drive.commission": {"drive.control", "drive.files", "drive.host"},
    "drive.conformance": {"drive.control", "drive.files", "drive.host"},
    "drive.runtime": {"drive.control", "drive.files", "drive.host"},
    "drive.api": {"drive.control", "drive.files", "drive.host", "drive.runtime"},
}


def subpackage(name: str) -> str | None:
    """The drive subpackage (``drive.control``, ...) a module name is in, or None."""
    parts = name.split(".")
    if len(parts) < 2 or parts[0] != "drive":
        return None
    return ".".join(parts[:2])


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def test_drive_has_floors_and_nothing_outside_them() -> None:
    loose = [p.name for p in (ROOT / "drive").glob("*.py") if p.name != "__init__.py"]
    assert loose == ["conformance.py"], loose
    offenders = []
    for path in modules("drive"):
        own = subpackage(module_name(path))
        if own is None:
            continue
        for name in imports_of(path):
            other = subpackage(name)
            if other is not None and other != own and other not in DRIVE_FLOORS[own]:
                offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not offenders, offenders


FACES = (
    "drive.control",
    "drive.files",
    "drive.host",
    "drive.commission",
    "drive.runtime",
    "drive.api",
    "sim_backend.experiments",
)


def test_callers_import_a_subpackage_from_its_face() -> None:
    """Outside a subpackage, its modules are reached through its ``__all__`` (tests excepted:
    they test the modules). ``perf`` and ``echo`` are run and imported as modules."""
    offenders = []
    for package in ("drive", "sim_backend", "cli", "benchmarks"):
        for path in modules(package):
            own = module_name(path)
            for name in imports_of(path):
                face = next((f for f in FACES if name.startswith(f + ".")), None)
                if face is None or own.startswith(face + ".") or own == face:
                    continue
                if name not in {"sim_backend.experiments.perf", "sim_backend.experiments.echo"}:
                    offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not offenders, offenders


def test_the_simulated_devices_stand_below_the_harnesses() -> None:
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in (ROOT / "sim_backend").glob("*.py")
        for name in imports_of(path)
        if name.startswith("sim_backend.experiments")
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


def in_runtime(path: Path) -> bool:
    return path.is_relative_to(RUNTIME)


def does_io(path: Path) -> bool:
    """The runtime, and the Python face above it (its loop thread and the clock of its waits)."""
    return in_runtime(path) or path.is_relative_to(API)


def test_drive_cores_do_no_io() -> None:
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in modules("drive")
        if not does_io(path)
        for name in imports_of(path)
        if top(name) in CORE_FORBIDDEN or name.startswith(("drive.runtime", "drive.api"))
    ]
    assert not offenders, offenders


def test_the_protocol_package_is_pure() -> None:
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in modules("can_protocol")
        for name in imports_of(path)
        if top(name) in CORE_FORBIDDEN | SCHEDULING
    ]
    assert not offenders, offenders


# The loop benchmark measures time and starts processes: the one place of sim_backend that may.
MEASURING = {
    ROOT / "sim_backend" / "experiments" / m for m in ("perf.py", "echo.py", "axes_cpu.py")
}


def test_the_simulator_schedules_nothing_itself() -> None:
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in modules("sim_backend")
        if path not in MEASURING
        for name in imports_of(path)
        if top(name) in SCHEDULING
    ]
    assert not offenders, offenders


def buses_opened_by(path: Path) -> list[int]:
    """Lines that construct a python-can bus: ``can.Bus(...)``, ``can.interface.Bus(...)``,
    or a bus class imported from python-can and called."""
    tree = ast.parse(path.read_text(), filename=str(path))
    imported = {
        alias.asname or alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.module and top(node.module) == "can"
        for alias in node.names
        if alias.name in BUS_CLASSES
    }
    lines = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Attribute) and f.attr in BUS_CLASSES:
            base = f.value
            while isinstance(base, ast.Attribute):
                base = base.value
            if isinstance(base, ast.Name) and base.id == "can":
                lines.append(node.lineno)
        elif isinstance(f, ast.Name) and f.id in imported:
            lines.append(node.lineno)
    return lines


def test_only_the_runtime_opens_buses() -> None:
    offenders = [
        f"{path.relative_to(ROOT)}:{line} opens a python-can bus"
        for package in LIBRARY
        for path in modules(package)
        if not in_runtime(path)
        for line in buses_opened_by(path)
    ]
    assert not offenders, offenders
    assert buses_opened_by(RUNTIME / "bus.py"), "the checker no longer sees the runtime's own"


def test_the_checker_sees_imports(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import can\nfrom sim_backend.plant import PmsmPlant\nfrom . import x\n"
        "subprocess.run([sys.executable, '-m', 'cli.main', 'run'])\n"
        "argv = (sys.executable, '-m', 'sim_backend.experiments.echo')\n"
        "typer.Option('--message', '-m', help='x')\n"
    )
    assert imports_of(probe) == {
        "can",
        "sim_backend.plant",
        "cli.main",
        "sim_backend.experiments.echo",
    }


def test_the_checker_sees_buses_opened(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import can\nfrom can import ThreadSafeBus as T\n"
        "a = can.Bus(interface='virtual')\nb = can.interface.Bus()\nc = T()\n"
        "d = can.Message()\ne = other.Bus()\n"
    )
    assert buses_opened_by(probe) == [3, 4, 5]


def import_graph() -> dict[str, set[str]]:
    """Every module of the project and the project's modules it imports, at any level of the
    file (an import inside a function included); a package is its ``__init__``."""
    graph: dict[str, set[str]] = {}
    for package in (*LIBRARY, "tests"):
        for path in modules(package):
            graph[module_name(path)] = {
                name for name in imports_of(path) if module_file(name) is not None
            }
    return graph


def a_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (its first module repeated at the end), or None."""
    done: set[str] = set()
    path: list[str] = []
    on_path: set[str] = set()

    def visit(module: str) -> list[str] | None:
        path.append(module)
        on_path.add(module)
        for name in sorted(graph.get(module, ())):
            if name in on_path:
                return [*path[path.index(name) :], name]
            if name not in done and (found := visit(name)) is not None:
                return found
        path.pop()
        on_path.discard(module)
        done.add(module)
        return None

    for module in sorted(graph):
        if module not in done and (found := visit(module)) is not None:
            return found
    return None


def test_no_import_circle() -> None:
    cycle = a_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle or [])


def test_the_circle_finder_finds_one() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"b", "d"}, "d": set()}
    assert a_cycle(graph) == ["b", "c", "b"]
    assert a_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_plotting_is_one_module() -> None:
    """Every figure is drawn in ``cli.plots``; the commands give it data."""
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for package in ("drive", "can_protocol", "sim_backend", "cli")
        for path in modules(package)
        if path != ROOT / "cli" / "plots.py"
        for name in imports_of(path)
        if top(name) == "matplotlib"
    ]
    assert not offenders, offenders


# What builds and runs a host, below the face: `drive run` and the dashboard reach it through
# drive.api (bus_host, run_drive, the Drive's loops), as scripts do.
HOST_MACHINERY = {"build_host", "run_drive", "serve", "serve_in_lockstep", "run_realtime"}


def test_drive_run_and_the_dashboard_drive_their_hosts_through_the_face() -> None:
    offenders = [
        f"{path.relative_to(ROOT)} takes {alias.name} from {node.module}"
        for path in (ROOT / "cli" / "run.py", *modules("cli/web"))
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("drive.runtime")
        for alias in node.names
        if alias.name in HOST_MACHINERY
    ]
    assert not offenders, offenders
