"""No function of the project above cyclomatic complexity 15, as radon counts it.

Every module of drive, can_protocol, sim_backend, cli and benchmarks; methods, nested classes
and closures included (radon does not add a closure's complexity to the function that holds
it). The codec's generated functions are in no file, so nothing is exempt.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from radon.complexity import cc_visit
from radon.visitors import Class, Function

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("drive", "can_protocol", "sim_backend", "cli", "benchmarks")
MAX_COMPLEXITY = 15


def functions(block: Function | Class, prefix: str = "") -> Iterator[tuple[str, int]]:
    """(qualified name, complexity) of every function in a block, nested ones included."""
    name = f"{prefix}{block.name}"
    if isinstance(block, Class):
        for inner in (*block.methods, *block.inner_classes):
            yield from functions(inner, f"{name}.")
        return
    yield name, block.complexity
    for closure in block.closures:
        yield from functions(closure, f"{name}.")


def over_the_limit(source: str) -> list[str]:
    """``name (complexity)`` of each function of a module above ``MAX_COMPLEXITY``."""
    # cc_visit lists a class's methods after the class as well: walk from the top level only
    top = [b for b in cc_visit(source) if not (isinstance(b, Function) and b.is_method)]
    return [f"{n} ({cc})" for b in top for n, cc in functions(b) if cc > MAX_COMPLEXITY]


def nested(branches: int) -> str:
    """A module whose one function, of complexity ``branches + 1``, is a method's closure in
    a nested class."""
    body = "".join(f"{' ' * 16}if x == {i}:\n{' ' * 20}return {i}\n" for i in range(branches))
    return (
        "class Outer:\n"
        "    class Inner:\n"
        "        def method(self, x):\n"
        "            def closure(x):\n"
        f"{body}"
        "                return -1\n"
        "            return closure(x)\n"
    )


def test_the_walk_finds_methods_nested_classes_and_closures() -> None:
    assert over_the_limit(nested(15)) == ["Outer.Inner.method.closure (16)"]
    assert over_the_limit(nested(14)) == []


def test_no_function_above_the_limit() -> None:
    over = []
    for package in PACKAGES:
        modules = sorted((ROOT / package).rglob("*.py"))
        assert modules, package
        for path in modules:
            found = over_the_limit(path.read_text(encoding="utf-8"))
            over += [f"{path.relative_to(ROOT)}: {f}" for f in found]
    assert not over, f"cyclomatic complexity above {MAX_COMPLEXITY}:\n" + "\n".join(over)
