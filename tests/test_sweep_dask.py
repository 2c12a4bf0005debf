"""`drive sweep` on Dask gives the serial results point for point.

A real scheduler and two workers run on loopback as processes of their own (``dask scheduler``,
``dask worker``), and ``drive sweep --scheduler`` runs in a subprocess against them; the default
local cluster (``--workers 2``) also runs in a subprocess. Why subprocesses: a Dask client in
this process would leave distributed's module-wide offload thread (``Dask-Offload``) running
after it closes, for the rest of the session, and the suite fails any test that leaves a thread
behind; a process of its own ends with everything it started.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from cli.main import app

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[1]
DRIVE = [sys.executable, "-m", "cli.main"]
GRID = [
    "--scenario", "inductance_2x", "-p", "L=0.5:2.0:2", "-p", "R=0.8:1.5:2",
    "--duration", "0.12", "--controller", "both", "--json",
]  # fmt: skip
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}


def wait_for(what: str, check: Any, procs: list[subprocess.Popen[bytes]], timeout: float) -> Any:
    """Poll ``check()`` until it returns something truthy; fail if a process died first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        dead = [p.args for p in procs if p.poll() is not None]
        assert not dead, f"exited while waiting for {what}: {dead}"
        time.sleep(0.1)
    raise AssertionError(f"no {what} within {timeout} s")


@pytest.fixture
def loopback_cluster(tmp_path: Path) -> Iterator[str]:
    """A Dask scheduler and two single-threaded workers on 127.0.0.1; yields the address."""
    sched_file = tmp_path / "scheduler.json"
    logs = {name: tmp_path / f"{name}.log" for name in ("scheduler", "w1", "w2")}
    procs: list[subprocess.Popen[bytes]] = []

    def start(name: str, args: list[str]) -> None:
        with logs[name].open("wb") as log:
            procs.append(
                subprocess.Popen(args, cwd=ROOT, env=ENV, stdout=log, stderr=subprocess.STDOUT)
            )

    try:
        start(
            "scheduler",
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
        )  # fmt: skip

        def address() -> str | None:
            try:
                return str(json.loads(sched_file.read_text())["address"])
            except (OSError, ValueError, KeyError):
                return None

        addr = wait_for("scheduler file", address, procs, 30)
        assert addr.startswith("tcp://127.0.0.1:")
        for name in ("w1", "w2"):
            start(
                name,
                [sys.executable, "-m", "distributed.cli.dask_worker", addr, "--host",
                 "127.0.0.1", "--nthreads", "1", "--no-dashboard", "--name", name],
            )  # fmt: skip
        wait_for(
            "two registered workers",
            lambda: all("Registered to" in logs[n].read_text() for n in ("w1", "w2")),
            procs,
            60,
        )
        yield addr
    finally:
        # workers first, so that they do not spend time reconnecting to a closed scheduler
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def drive_sweep(*args: str) -> dict[str, Any]:
    proc = subprocess.run(
        [*DRIVE, "sweep", *GRID, *args], cwd=ROOT, env=ENV, capture_output=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr.decode()
    assert b"Traceback" not in proc.stderr
    data: dict[str, Any] = json.loads(proc.stdout)
    return data


def serial_points() -> list[dict[str, Any]]:
    result = CliRunner().invoke(app, ["sweep", *GRID, "--local"])
    assert result.exit_code == 0, result.output
    points: list[dict[str, Any]] = json.loads(result.stdout)["points"]
    return points


def test_scheduler_and_two_workers_on_loopback_equal_the_serial_run(
    loopback_cluster: str,
) -> None:
    remote = drive_sweep("--scheduler", loopback_cluster)
    assert remote["executor"] == {"kind": "scheduler", "workers": 2, "scheduler": loopback_cluster}
    local = serial_points()
    assert len(remote["points"]) == len(local) == 8
    # exact equality, float for float (JSON floats round-trip), in grid order
    for r, s in zip(remote["points"], local, strict=True):
        assert r == s


def test_default_local_cluster_equals_the_serial_run() -> None:
    data = drive_sweep("--workers", "2")
    assert data["executor"]["kind"] == "local_cluster"
    assert data["executor"]["workers"] == 2
    assert data["points"] == serial_points()


def test_unreachable_scheduler_is_one_line_and_exit_2() -> None:
    with socket.socket() as s:
        # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.run(
        [*DRIVE, "sweep", *GRID, "--scheduler", f"tcp://127.0.0.1:{port}"],
        cwd=ROOT,
        env=ENV,
        capture_output=True,
        timeout=60,
    )
    err = proc.stderr.decode().strip()
    assert proc.returncode == 2, err
    assert err.startswith(f"error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port}")
    assert len(err.splitlines()) == 1
    assert proc.stdout == b""
