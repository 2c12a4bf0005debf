"""The repository stands alone: every file a document or a docstring names is in it."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TRACKED = subprocess.run(
    ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
).stdout.split()
SELF = str(Path(__file__).resolve().relative_to(ROOT))  # its probes name missing files
TEXT = [
    p
    for p in TRACKED
    if p.endswith((".py", ".md", ".toml", ".dbc", "Makefile", "run")) and p != SELF
]
BASENAMES = {Path(p).name for p in TRACKED}
TOP = ("benchmarks", "can_protocol", "cli", "docs", "drive", "examples", "sim_backend", "tests")

MD_NAME = re.compile(r"(?<![\w/.-])([\w-]+\.md)\b")
REPO_PATH = re.compile(
    rf"(?<![\w/.-])((?:{'|'.join(TOP)})/[\w/.-]*\w\.(?:py|md|toml|dbc|png|csv))\b"
)
MD_LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
DIRECTORY = re.compile(r"`((?:[\w.-]+/)+)`")
"""A directory a document names in backticks, as `cli/web/static/`."""


def _missing() -> list[str]:
    out: list[str] = []
    for rel in TEXT:
        text = (ROOT / rel).read_text(errors="replace")
        for name in MD_NAME.findall(text):
            if name not in BASENAMES:
                out.append(f"{rel}: {name}")
        for path in REPO_PATH.findall(text):
            if not (ROOT / path).exists() and "*" not in path:
                out.append(f"{rel}: {path}")
        if rel.endswith(".md"):
            for directory in DIRECTORY.findall(text):
                if not (ROOT / directory).is_dir():
                    out.append(f"{rel}: directory {directory}")
            for link in MD_LINK.findall(text):
                if "://" in link:
                    continue
                if not (ROOT / rel).parent.joinpath(link).exists():
                    out.append(f"{rel}: link {link}")
    return out


def test_every_named_file_is_in_the_repository() -> None:
    assert _missing() == []


def test_the_check_finds_a_missing_file(tmp_path: Path) -> None:
    assert MD_NAME.findall("see the-missing-page.md, section 2") == ["the-missing-page.md"]
    assert REPO_PATH.findall("run benchmarks/plant_step.py first") == ["benchmarks/plant_step.py"]
    assert MD_LINK.findall("[x](docs/nowhere.md#top)") == ["docs/nowhere.md"]
    assert DIRECTORY.findall("the files are in `dashboard/static/`") == ["dashboard/static/"]
