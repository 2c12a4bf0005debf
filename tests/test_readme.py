"""Every ``drive`` line of the command blocks of the README and of the pages that hold its depth
(``PAGES``) runs as written (on the embedded simulated ECU), with the exit code and the error
line the page shows; the ones that need a real interface, a second process or minutes are
listed, with why, in ``SKIPPED``. The README's speed-step figures are the true speed's."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = ("README.md", "docs/running.md", "docs/axes.md")
"""The pages whose commands are run, in order: a later line may read an earlier's output."""

SKIPPED: dict[str, str] = {
    "drive run -i socketcan -c can0 --rate 2000 --speed 100": "needs a 10 kHz board on can0",
    "drive sim -i socketcan -c vcan0 --initial-speed 300": "needs vcan0 (root)",
    "drive run -i socketcan -c vcan0 --rate 2000 --scenario load_step --dyno": "needs vcan0",
    "drive sim -i udp_multicast -c ff11:7079:7468:6f6e:6465:6d6f:6d63:6173 --bus-kwargs"
    " port=47311 --initial-speed 300": "a background process (tests/test_isolation_process.py)",
    "drive run -i udp_multicast -c ff11:7079:7468:6f6e:6465:6d6f:6d63:6173 --bus-kwargs"
    " port=47311 --scenario load_step --dyno --json": "needs the drive sim above",
    "drive dump -i socketcan -c can0 --out telemetry.csv --log frames.blf --duration 10": (
        "needs can0"
    ),
    "drive plot telemetry.csv": "plots the CSV of the dump above",
    "drive dashboard": "serves until Ctrl-C (tests/test_dashboard.py runs it with --duration)",
    "drive run --axes examples/axes/rig.toml -i socketcan -c can0 -b 1000000 --rate 1000 --json": (
        "needs can0"
    ),
}
"""README command -> why it is not run here."""


def readme_commands() -> list[tuple[str, int, str | None]]:
    """(command, exit code, error line) of every ``drive`` line of the ``` blocks of ``PAGES``.

    A line shown as ``$ drive ...`` followed by ``error: ...`` must exit 2 with that line last
    on stderr; any other must exit 0. ``.venv/bin/`` prefixes, ``&`` and comments are dropped.
    """
    found = []
    text = "\n".join((ROOT / page).read_text(encoding="utf-8") for page in PAGES)
    for block in re.findall(r"^```[^\n]*\n(.*?)^```", text, re.S | re.M):
        lines = block.splitlines()
        for i, line in enumerate(lines):
            command = line.split(" #")[0].strip().removeprefix("$ ").removesuffix("&").strip()
            command = command.removeprefix(".venv/bin/")
            if not command.startswith("drive "):
                continue
            shown = lines[i + 1] if i + 1 < len(lines) else ""
            error = shown if shown.startswith("error:") else None
            found.append((command, 2 if error else 0, error))
    return found


COMMANDS = readme_commands()


def test_the_skip_list_names_readme_commands_only() -> None:
    assert set(SKIPPED) <= {command for command, _, _ in COMMANDS}
    assert len(COMMANDS) > len(SKIPPED)


@pytest.fixture(scope="module")
def cwd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One directory for every page, in order (a later line may read an earlier's output), with
    the repository's examples where the pages find them."""
    where = tmp_path_factory.mktemp("readme")
    (where / "examples").symlink_to(ROOT / "examples")
    return where


@pytest.mark.parametrize(
    ("command", "code", "error"),
    [c for c in COMMANDS if c[0] not in SKIPPED],
    ids=[c[0][:60] for c in COMMANDS if c[0] not in SKIPPED],
)
def test_readme_command_runs_as_written(
    command: str, code: int, error: str | None, cwd: Path
) -> None:
    args = shlex.split(command)[1:]
    env = {**os.environ, "COLUMNS": "100"}
    res = subprocess.run(
        [sys.executable, "-m", "cli.main", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert res.returncode == code, res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    if error is not None:
        assert res.stderr.splitlines()[-1] == error


def _row(page: str, metric: str) -> list[float]:
    """The four presets' figures of a metric row of the speed-step table of ``page``."""
    text = (ROOT / page).read_text(encoding="utf-8")
    line = next(ln for ln in text.splitlines() if f"| {metric} |" in ln)
    return [float(cell) for cell in line.strip("|").split("|")[2:]]


def test_the_speed_step_overshoot_quoted_is_the_true_speeds() -> None:
    """The README and docs/measurements.md quote the plant's speed, not the host's estimate:
    the speed step's overshoot, the load step's dip and recovery, with the load step's
    i_q_ref noise beside them."""
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli.main",
            "bench",
            "control",
            "--scenario",
            "speed_step",
            "--scenario",
            "load_step",
            "--json",
            "--no-modes",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    scenarios = json.loads(res.stdout)["scenarios"]
    measured = scenarios["speed_step"]
    presets = ["baseline", "improved", "baseline_paper", "improved_paper"]
    true = [round(measured[c]["overshoot_true_rpm"], 2) for c in presets]
    host = [round(measured[c]["overshoot_rpm"], 2) for c in presets]
    assert _row("README.md", "overshoot, true speed (r/min)") == true
    assert _row("docs/measurements.md", "overshoot, true speed (r/min)") == true
    assert _row("docs/measurements.md", "overshoot, host estimate (r/min)") == host
    load = scenarios["load_step"]
    rows = {
        "dip, true speed (r/min)": [round(load[c]["dip_true_rpm"], 1) for c in presets],
        "recovery to +-2 r/min, true speed (ms)": [
            round(1e3 * load[c]["recovery_true_s"], 1) for c in presets
        ],
        "i_q_ref noise, steady at 300 r/min (mA rms)": [
            round(1e3 * load[c]["iq_ref_rms_a"], 1) for c in presets
        ],
    }
    for metric, figures in rows.items():
        assert _row("README.md", metric) == figures, metric
        assert _row("docs/measurements.md", metric) == figures, metric
