"""The layout's figures: modules, import floors and the largest cyclomatic complexity, per package.

Run from the repository's root: ``python -m benchmarks.layout`` (radon, of the dev extra).
"""

from __future__ import annotations

import ast
import functools
import json
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from radon.complexity import cc_visit

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("drive", "can_protocol", "sim_backend", "cli", "benchmarks")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    return ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)


def _from_names(
    node: ast.ImportFrom, package: list[str], known: set[str], faces: dict[str, dict[str, str]]
) -> list[str]:
    """The modules one ``from X import a, b`` depends on."""
    base = ".".join(package[: len(package) - node.level + 1]) if node.level else ""
    module = ".".join(p for p in (base, node.module or "") if p)
    subs = [f"{module}.{a.name}" for a in node.names]
    face = faces.get(module, {})
    if all(s in known for s in subs):  # ``from pkg import mod``: the module, not the face
        return subs
    if face and all(a.name in face for a in node.names):
        return [face[a.name] for a in node.names]
    return [module, *subs]


def imported(path: Path, known: set[str], faces: dict[str, dict[str, str]]) -> set[str]:
    """The project's modules a file imports (function-level and relative imports too); a name
    taken from a package's face counts as an import of the module that defines it."""
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            found.update(_from_names(node, package, known, faces))
    return found & known


def face_of(path: Path, known: set[str]) -> dict[str, str]:
    """What a package's ``__init__`` re-exports: each name and the module it comes from."""
    if path.name != "__init__.py":
        return {}
    return {
        a.asname or a.name: node.module
        for node in ast.parse(path.read_text()).body
        if isinstance(node, ast.ImportFrom) and node.module in known
        for a in node.names
    }


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's strongly connected components of an import graph."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            out.append(comp)

    for v in graph:
        if v not in index:
            visit(v)
    return out


def figures() -> dict[str, dict[str, object]]:
    files = {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    faces = {m: face_of(p, set(files)) for m, p in files.items()}
    graph = {m: imported(p, set(files), faces) - {m} for m, p in files.items()}

    cycles = [c for c in strongly_connected(graph) if len(c) > 1]
    member = {m: frozenset(c) for c in strongly_connected(graph) for m in c}

    @functools.cache
    def floor(group: frozenset[str], package: str) -> int:
        below = {member[d] for m in group for d in graph[m] if d.split(".")[0] == package}
        return 1 + max((floor(g, package) for g in below - {group}), default=0)

    def floor_of(pkg: str, m: str) -> int:
        return floor(member[m], pkg)

    return {
        pkg: _package_figures(pkg, files, cycles, functools.partial(floor_of, pkg))
        for pkg in PACKAGES
    }


def _package_figures(
    pkg: str, files: dict[str, Path], cycles: list[set[str]], floor: Callable[[str], int]
) -> dict[str, object]:
    mods = [m for m in files if m.split(".")[0] == pkg]
    blocks = [
        (b.complexity, f"{files[m].relative_to(ROOT)}:{b.fullname}")
        for m in mods
        for b in cc_visit(files[m].read_text())
    ]
    worst = max(blocks, default=(0, ""))
    return {
        "modules": len(mods),
        "modules_per_folder": dict(
            sorted(Counter(str(files[m].parent.relative_to(ROOT)) for m in mods).items())
        ),
        "import_floors": max(floor(m) for m in mods),
        "largest_cc": worst[0],
        "largest_cc_at": worst[1],
        "import_cycles": [sorted(c) for c in cycles if next(iter(c)).split(".")[0] == pkg],
        "functions_over_15": sum(c > 15 for c, _ in blocks),
    }


if __name__ == "__main__":
    json.dump(figures(), sys.stdout, indent=1)
    print()
