"""What the cross-process tests share: the msgpack skip and a private udp_multicast bus."""

from __future__ import annotations

import importlib.util
import os
import random
import selectors
import subprocess
import sys
from pathlib import Path
from typing import IO

import pytest

ROOT = Path(__file__).resolve().parents[1]

requires_msgpack = pytest.mark.skipif(
    importlib.util.find_spec("msgpack") is None,
    reason="python-can's udp_multicast needs msgpack (pip install 'python-can[multicast]')",
)
"""Skip a test when python-can's udp_multicast cannot work."""


def private_udp() -> tuple[str, int, dict[str, str]]:
    """An interface-local group, a UDP port of its own, and the environment of a child process.

    A group of its own is not enough: Linux hands a socket bound to a port the datagrams of
    every group joined on that port, so other runs on the machine would be heard. The port goes
    to ``drive`` with ``--bus-kwargs port=N`` (``udp_bus_args``); python-can's configuration
    is cleared from the environment, so that nothing else chooses it.
    """
    rnd = random.Random()
    group = f"ff11::7079:{os.getpid() & 0xFFFF:x}:{rnd.getrandbits(16):x}"
    port = rnd.randint(40000, 59999)
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env.update({"PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)})
    return group, port, env


def udp_bus_args(group: str, port: int) -> list[str]:
    """The bus options of a ``drive`` command on that group and port."""
    return ["-i", "udp_multicast", "-c", group, "--bus-kwargs", f"port={port}"]


DRIVE = [sys.executable, "-m", "cli.main"]
"""The ``drive`` command in a process of its own."""


def run_against_sim(
    sim_args: list[str], run_args: list[str]
) -> tuple[subprocess.CompletedProcess[str], str, str]:
    """``drive sim`` in the background on a private bus (``private_udp``), ``drive run``
    against it, then the sim stopped: the host's finished process and the sim's stdout and stderr.

    Both sides wait 1 s for each other (``--lockstep-timeout``, ``--peer-timeout``): a shared
    machine can stall a process for 0.1 s, which is not the fault under test here.
    """
    group, port, env = private_udp()
    bus = udp_bus_args(group, port)
    sim = subprocess.Popen(
        [*DRIVE, "sim", *bus, "--duration", "30", "--lockstep-timeout", "1.0", *sim_args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        host = drive_run(bus, env, "--peer-timeout", "1.0", *run_args)
    finally:
        sim.terminate()
        sim_out, sim_err = sim.communicate(timeout=20)
    return host, sim_out, sim_err


def drive_run(bus: list[str], env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    """``drive run`` on ``bus`` (``udp_bus_args``) with ``args``, in a process of its own, to
    its end: the finished process, its output as text."""
    return subprocess.run(
        [*DRIVE, "run", *bus, *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=120,
    )


def wait_for(stream: IO[bytes] | IO[str], expected: str, timeout: float) -> None:
    """Read a subprocess pipe until ``expected`` shows up, failing after ``timeout`` seconds
    without output or when the process ends first (a loaded machine can take seconds to start
    a Python process). Raw reads, not ``readline``: a buffered reader may already hold the line
    asked for while ``select`` waits on an empty pipe."""
    sel = selectors.DefaultSelector()
    sel.register(stream, selectors.EVENT_READ)
    seen = b""
    try:
        while expected.encode() not in seen:
            assert sel.select(timeout), f"no {expected!r} within {timeout} s: {seen!r}"
            chunk = os.read(stream.fileno(), 4096)
            assert chunk, f"the process ended before {expected!r}: {seen!r}"
            seen += chunk
    finally:
        sel.close()
