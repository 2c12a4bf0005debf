"""The package's metadata: a license a tool can read, who wrote it, what it is for, optional
formats as extras, and `make run` installing the package without the test tools."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]


def test_license_authors_and_classifiers() -> None:
    assert PROJECT["license"] == "MIT"  # an SPDX expression, not a free-text table
    assert all((ROOT / f).is_file() for f in PROJECT["license-files"])
    assert "MIT License" in (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert PROJECT["authors"] and all(a.get("name") for a in PROJECT["authors"])
    classifiers = PROJECT["classifiers"]
    # a license classifier beside an SPDX expression is refused by current setuptools
    assert not any(c.startswith("License ::") for c in classifiers)
    assert any(c.startswith("Programming Language :: Python :: 3.11") for c in classifiers)


def test_optional_formats_are_extras_and_the_tools_are_not_dependencies() -> None:
    extras = PROJECT["optional-dependencies"]
    assert any(d.startswith("pyarrow") for d in extras["parquet"])
    assert any(d.startswith("asammdf") for d in extras["mf4"])
    tools = {"pytest", "hypothesis", "ruff", "mypy", "selenium", "dask"}
    names = {re.split(r"[\[<>=! ]", d, maxsplit=1)[0] for d in PROJECT["dependencies"]}
    assert not names & tools


def test_make_run_installs_the_package_alone() -> None:
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    assert re.search(r"^run: \$\(RUN_STAMP\)$", makefile, re.MULTILINE)
    recipe = makefile.split("$(RUN_STAMP): pyproject.toml", 1)[1].split("\n\n", 1)[0]
    assert re.search(r"pip install -q -e \.$", recipe, re.MULTILINE), recipe
