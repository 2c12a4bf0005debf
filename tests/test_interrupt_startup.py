"""Ctrl-C at any moment of `drive run`'s start-up: exit 130 and one line, every time.

SIGINT is sent at delays spread evenly over the start-up (the imports of numpy, scipy and
python-can, the command line, the bus, the first periods of the run), counted from the moment
the console script has taken the signals (``cli.interrupts.install``; before it, the
interpreter's own start-up, which no program controls). ``benchmarks/interrupt_startup.py``
does the same at random delays, hundreds of times.
"""

from __future__ import annotations

import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tests.udp import DRIVE, ROOT, private_udp, requires_msgpack, udp_bus_args

RUN = [*DRIVE, "run", "--speed", "300", "--duration", "60", "--quiet"]
"""A run far longer than the delays: the signal always lands before its end, however fast the
machine (a 1 s run ended before the later delays on a quiet one)."""

TAKEN_WITHIN_S = 3.0
"""How long a child may take to reach the entry point; after that the signal goes anyway."""


def taken(pid: int) -> bool:
    """Whether the process catches SIGALRM: ``cli.interrupts.install`` has run (Python itself
    catches SIGINT from its own start-up on, never SIGALRM)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = next(line for line in status.splitlines() if line.startswith("SigCgt:"))
    return bool(int(caught.split()[1], 16) >> (signal.SIGALRM - 1) & 1)


def interrupted_after(command: list[str], delay_s: float, env: dict[str, str]) -> tuple[int, str]:
    """Start ``command``, send SIGINT ``delay_s`` after it took the signals: exit code, stderr."""
    proc = subprocess.Popen(
        command,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    until = time.monotonic() + TAKEN_WITHIN_S
    while not taken(proc.pid) and time.monotonic() < until and proc.poll() is None:
        time.sleep(0.002)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


def says_once(err: str) -> bool:
    """Whether stderr ends with the one line of the interruption, the only one that says it
    (what came before it is the run's own start: the bus, the real-time set-up, a progress
    line of the way out)."""
    lines = err.strip().splitlines()
    said = [line for line in lines if line.startswith("interrupted")]
    return len(said) == 1 and lines[-1] == said[0] and "Traceback" not in err


def check_every_try(
    command: list[str], delays: list[float], env: dict[str, str], at_once: int = 2
) -> None:
    with ThreadPoolExecutor(at_once) as pool:
        ends = list(pool.map(lambda d: (d, *interrupted_after(command, d, env)), delays))
    wrong = [
        f"{d:.2f} s: exit {code}: {err.strip()[-300:]!r}"
        for d, code, err in ends
        if code != 130 or not says_once(err)
    ]
    assert not wrong, "\n".join(wrong)


def spread(n: int, until_s: float) -> list[float]:
    return [until_s * i / (n - 1) for i in range(n)]


def test_ctrl_c_during_the_start_up_of_an_embedded_run_always_exits_130_in_one_line() -> None:
    env = {"PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1", "PATH": "/usr/bin:/bin"}
    check_every_try(RUN, spread(24, 3.5), env)


@requires_msgpack
def test_ctrl_c_during_the_start_up_of_a_run_on_a_bus_always_exits_130_in_one_line() -> None:
    group, port, env = private_udp()
    bus = udp_bus_args(group, port)
    sim = subprocess.Popen(
        [*DRIVE, "sim", *bus, "--duration", "300"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        # One at a time: two hosts of one node on the bus at once are a second master (exit 3)
        check_every_try([*RUN, *bus, "--peer-timeout", "1.0"], spread(12, 3.5), env, at_once=1)
    finally:
        sim.terminate()
        sim.wait(30)


@pytest.fixture(autouse=True)
def _linux_only() -> None:
    if not Path("/proc/self/status").exists():
        pytest.skip("reads the signal masks in /proc")
