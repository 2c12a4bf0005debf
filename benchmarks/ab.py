"""This checkout against an earlier commit, measured in alternation (``lockstep_ab``,
``lockstep_ir``): the commit is extracted to a temporary directory, and the two trees take
turns, each run in a fresh process, neither always first."""

from __future__ import annotations

import argparse
import subprocess
import tarfile
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

ROOT = Path(__file__).resolve().parents[1]

T = TypeVar("T")


def parser(doc: str, repeats: int, duration: float) -> argparse.ArgumentParser:
    """The options of an A/B script: ``--base`` REV, ``--repeats``, ``--duration`` s."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("--base", required=True, help="git revision to compare against")
    p.add_argument("--repeats", type=int, default=repeats)
    p.add_argument("--duration", type=float, default=duration, help="simulated s per run")
    return p


def alternate(base: str, repeats: int, measure: Callable[[Path], T]) -> dict[str, list[T]]:
    """``measure(tree)`` ``repeats`` times for the tree of ``base`` and for this checkout,
    in turns; the results by tree, ``"base"`` and ``"this"``."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = Path(tmp) / "base.tar"
        subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), base], check=True)
        extracted = Path(tmp) / "base"
        with tarfile.open(archive) as tar:
            tar.extractall(extracted, filter="data")
        trees = {"base": extracted, "this": ROOT}
        runs: dict[str, list[T]] = {name: [] for name in trees}
        for i in range(repeats):
            for name in trees if i % 2 == 0 else reversed(list(trees)):
                runs[name].append(measure(trees[name]))
    return runs
