"""Ctrl-C during the start-up of `drive run`, many times (a benchmark, not a test).

Each try sends SIGINT to a fresh ``drive run`` at a random moment of its first ``--window``
seconds, ``--target embedded`` or against one ``drive sim --lockstep`` over udp_multicast
(``udp``), and classifies how it ended (``classify``). The classes and the figures are in
docs/inputs.md ("Exit codes").

    .venv/bin/python benchmarks/interrupt_startup.py --tries 200 --target both
    .venv/bin/python benchmarks/interrupt_startup.py --tries 40 --window 3 --json
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

RUN_ARGS = ["run", "--speed", "300", "--duration", "1", "--quiet"]
"""What each try runs: a short held speed, so that a lost interrupt shows as a run's end."""


@dataclass(frozen=True)
class Outcome:
    """One try: the delay before SIGINT (s), the exit code, the class and stderr's last line."""

    delay_s: float
    code: int
    kind: str
    last_line: str


def drive_command() -> list[str]:
    """The ``drive`` console script beside this interpreter, or ``python -m cli.main``."""
    script = Path(sys.executable).with_name("drive")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "cli.main"]


def environment() -> dict[str, str]:
    """The environment of a child: python-can's own configuration cleared, unbuffered."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env.update({"PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)})
    return env


def default_sigint() -> None:
    """In the child before it runs: SIGINT as a terminal's foreground process gets it (a
    shell starts background jobs with SIGINT ignored, and a child inherits that)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def classify(code: int, stderr: str) -> str:
    """The class of a try's end (see the module's docstring)."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    if "Fatal Python error: init_import_site" in stderr:
        return "python_startup"
    if "Fatal Python error" in stderr or (code < 0 and code != -signal.SIGINT):
        return "fatal"
    if "Traceback (most recent call last)" in stderr or code == -signal.SIGINT:
        return "traceback"
    if code == 1:
        return "internal"
    if code in (0, 3):
        return "lost"
    if code == 130 and lines and lines[-1].startswith("interrupted"):
        return "interrupted"
    return "other"


def one_try(command: list[str], delay_s: float, env: dict[str, str]) -> Outcome:
    """Start ``command``, send SIGINT after ``delay_s``, and classify how it ended."""
    proc = subprocess.Popen(
        command,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
        preexec_fn=default_sigint,
    )
    time.sleep(delay_s)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        return Outcome(delay_s, proc.returncode, "hung", "")
    lines = [line for line in err.splitlines() if line.strip()]
    return Outcome(delay_s, proc.returncode, classify(proc.returncode, err), (lines or [""])[-1])


def start_sim(bus: list[str], env: dict[str, str]) -> subprocess.Popen[str]:
    """One ``drive sim --lockstep`` for every try, ready when it prints its first line."""
    sim = subprocess.Popen(
        [*drive_command(), "sim", *bus, "--lockstep", "--lockstep-timeout", "1.0"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
        preexec_fn=default_sigint,
    )
    assert sim.stderr is not None
    sim.stderr.readline()  # the line that says where it listens
    return sim


def stress(
    target: str, tries: int, window_s: float, jobs: int, seed: int
) -> tuple[list[Outcome], float]:
    """``tries`` tries against ``target`` (``embedded`` or ``udp``), ``jobs`` at a time; the
    outcomes and the wall clock they took, s."""
    env = environment()
    rnd = random.Random(seed)
    delays = [rnd.uniform(0.0, window_s) for _ in range(tries)]
    command = [*drive_command(), *RUN_ARGS]
    sim = None
    if target == "udp":
        group = f"ff11::7079:{os.getpid() & 0xFFFF:x}:{rnd.getrandbits(16):x}"
        bus = [
            "-i",
            "udp_multicast",
            "-c",
            group,
            "--bus-kwargs",
            f"port={rnd.randint(40000, 59999)}",
        ]
        sim = start_sim(bus, env)
        command += [*bus, "--peer-timeout", "1.0"]
    t0 = time.monotonic()
    try:
        with ThreadPoolExecutor(jobs) as pool:
            outcomes = list(pool.map(lambda d: one_try(command, d, env), delays))
    finally:
        if sim is not None:
            sim.send_signal(signal.SIGINT)
            sim.communicate(timeout=30)
    return outcomes, time.monotonic() - t0


def summary(outcomes: list[Outcome], window_s: float, wall_s: float) -> dict[str, Any]:
    """Counts by class, and a few samples of every class but ``interrupted``."""
    counts = Counter(o.kind for o in outcomes)
    samples: dict[str, list[str]] = {}
    for o in outcomes:
        if o.kind != "interrupted" and len(samples.setdefault(o.kind, [])) < 3:
            samples[o.kind].append(f"{o.delay_s:.3f} s: exit {o.code}: {o.last_line}")
    lines = Counter(o.last_line for o in outcomes if o.kind == "interrupted")
    return {
        "tries": len(outcomes),
        "window_s": window_s,
        "wall_s": round(wall_s, 1),
        "counts": dict(sorted(counts.items())),
        "interrupted_lines": dict(lines.most_common()),
        "samples": samples,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tries", type=int, default=200, help="Tries per target.")
    parser.add_argument("--window", type=float, default=1.5, help="SIGINT within S seconds.")
    parser.add_argument("--jobs", type=int, default=2, help="Tries at a time.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--target", choices=["embedded", "udp", "both"], default="embedded")
    parser.add_argument("--json", action="store_true", help="One JSON object on stdout.")
    args = parser.parse_args()
    if shutil.which("drive") is None and not Path(sys.executable).with_name("drive").exists():
        print("note: no `drive` console script; running python -m cli.main", file=sys.stderr)
    targets = ["embedded", "udp"] if args.target == "both" else [args.target]
    results: dict[str, dict[str, Any]] = {}
    for target in targets:
        outcomes, wall = stress(target, args.tries, args.window, args.jobs, args.seed)
        results[target] = summary(outcomes, args.window, wall)
    if args.json:
        print(json.dumps(results, indent=2))
        return
    for target, res in results.items():
        tries, wall, window = res["tries"], res["wall_s"], res["window_s"]
        print(f"{target}: {tries} tries in {wall} s, SIGINT within {window} s")
        for kind, n in res["counts"].items():
            print(f"  {kind:>12}: {n}")
        for line, n in res["interrupted_lines"].items():
            print(f"  {n:>5} x {line}")
        for kind, shown in res["samples"].items():
            for s in shown:
                print(f"  {kind}: {s}")


if __name__ == "__main__":
    main()
