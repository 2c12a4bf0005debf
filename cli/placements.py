"""``drive bench loop``'s ``placement`` key: each case of ``sim_backend.experiments.
placement_bench`` as ``drive sim --realtime`` and ``drive run`` in two processes, over
``udp_multicast`` on a group and port of its own, under a background load started here
(busy loops at nice 19) and sampled as the 1-minute load average (docs/performance.md).
"""

from __future__ import annotations

import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from can_protocol.errors import CannotRun
from sim_backend.experiments import placement_bench as pb

ROOT = Path(__file__).resolve().parents[1]
"""The repository, whose ``cli.main`` the processes run."""
DRIVE = [sys.executable, "-m", "cli.main"]
"""The ``drive`` command in a process of its own."""
SIM_READY_S = 60.0
"""How long a simulator may take to start (a loaded machine takes seconds to import)."""
BUSY_LOOP = "import os\nos.nice(19)\nwhile True:\n    pass\n"
"""One process of the background load: a core's worth of work at the lowest priority."""


@contextmanager
def background_load(processes: int, target: float, wait_s: float = 120.0) -> Iterator[None]:
    """``processes`` busy loops (``BUSY_LOOP``) for the block, which starts once the 1-minute
    load average reaches ``target`` or after ``wait_s``; the loops are killed after it."""
    started = [subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) for _ in range(processes)]
    try:
        end = time.monotonic() + wait_s
        while processes and os.getloadavg()[0] < target and time.monotonic() < end:
            time.sleep(1.0)
        yield
    finally:
        for p in started:
            p.kill()
            p.wait()


class LoadSampler:
    """The 1-minute load average, sampled every second while running (``mean``)."""

    def __init__(self) -> None:
        self.samples: list[float] = [os.getloadavg()[0]]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(1.0):
            self.samples.append(os.getloadavg()[0])

    def __enter__(self) -> LoadSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.samples.append(os.getloadavg()[0])

    @property
    def mean(self) -> float:
        """The mean of the samples."""
        return statistics.fmean(self.samples)


def child_env() -> dict[str, str]:
    """The environment of a child process: this repository on the path, python-can's own
    configuration cleared (nothing else chooses the bus)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env.update({"PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)})
    return env


def private_bus() -> list[str]:
    """The bus options of one run: an interface-local group and a UDP port of its own (Linux
    hands a socket bound to a port the datagrams of every group joined on it)."""
    rnd = random.Random()
    group = f"ff11::7079:{os.getpid() & 0xFFFF:x}:{rnd.getrandbits(16):x}"
    port = rnd.randint(40000, 59999)
    return ["-i", "udp_multicast", "-c", group, "--bus-kwargs", f"port={port}"]


def placement_args(case: pb.PlacementCase) -> list[str]:
    """``drive run``'s placement options for ``case``."""
    if case.placement == "host":
        return []
    return ["--placement", case.placement, "--host-rate", f"{case.host_rate_hz:g}"]


def wait_ready(sim: subprocess.Popen[bytes], err: Path) -> None:
    """Wait until the simulator says it runs; CannotRun (exit 2) if it ends or takes too long."""
    end = time.monotonic() + SIM_READY_S
    while "running" not in err.read_text():
        if sim.poll() is not None or time.monotonic() > end:
            last = (err.read_text().strip().splitlines() or ["no output"])[-1]
            raise CannotRun(f"the placement benchmark's drive sim did not start: {last}")
        time.sleep(0.1)


def run_case(case: pb.PlacementCase, duration_s: float, work: Path) -> pb.CaseResult:
    """One case in ``work`` (a directory of its own): the simulator started and waited for,
    the host run to its end, the simulator stopped (SIGINT) and both summaries read."""
    bus = private_bus()
    scenario = work / "scenario.toml"
    scenario.write_text(pb.scenario_toml(duration_s, pb.SPEED_RPM, pb.LOAD_NM))
    true_csv, sim_out, sim_err = work / "true.csv", work / "sim.json", work / "sim.err"
    env = child_env()
    with LoadSampler() as load, sim_out.open("w") as out, sim_err.open("w") as err:
        sim = subprocess.Popen(
            [*DRIVE, "sim", *bus, "--realtime", "--rate", f"{case.board_rate_hz:g}",
             "--initial-speed", f"{pb.SPEED_RPM:g}", "--duration", f"{duration_s + 120.0:g}",
             "--json", "--true-speed", str(true_csv)],
            stdout=out, stderr=err, env=env, cwd=ROOT,
        )  # fmt: skip
        try:
            wait_ready(sim, sim_err)
            host = subprocess.run(
                [*DRIVE, "run", *bus, "--rate", f"{case.board_rate_hz:g}", "--scenario",
                 str(scenario), "--dyno", "--json", "--quiet", *placement_args(case)],
                capture_output=True, text=True, env=env, cwd=ROOT, timeout=duration_s + 120.0,
            )  # fmt: skip
        finally:
            sim.send_signal(signal.SIGINT)
            try:
                sim.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()
    summary: dict[str, Any] = json.loads(host.stdout) if host.stdout.strip() else {}
    refused = None
    if host.returncode == 2:
        lines = host.stderr.strip().splitlines()
        refused = lines[-1].removeprefix("error: ") if lines else "exit 2"
    sim_summary = json.loads(sim_out.read_text() or "{}")
    log = pb.TrueSpeedLog.read_csv(true_csv) if true_csv.exists() else pb.TrueSpeedLog()
    return pb.case_result(case, summary, refused, sim_summary, log, load.mean)


def run_placements(
    duration_s: float, load_processes: int, cases: Sequence[pb.PlacementCase] = pb.CASES
) -> dict[str, Any]:
    """Every case for ``duration_s``, one after the other under ``load_processes`` busy loops,
    started once the load average reaches as many (or after two minutes): their JSON objects,
    and the setup."""
    out: dict[str, Any] = {}
    with background_load(load_processes, float(load_processes)):
        for case in cases:
            with tempfile.TemporaryDirectory(prefix=f"placement-{case.name}-") as work:
                out[case.name] = run_case(case, duration_s, Path(work)).to_dict()
    out["setup"] = {
        "duration_s": duration_s,
        "speed_rpm": pb.SPEED_RPM,
        "load_step_nm": pb.LOAD_NM,
        "background_processes": load_processes,
        "bus": "udp_multicast",
    }
    return out
