"""The placements side by side: ``drive sim --realtime`` and ``drive run`` in two processes.

Each case holds a speed against a load step from the dynamometer, the host in the ``host`` or
the ``drive`` placement at its rate, over ``udp_multicast`` on a group and port of its own,
with a background load this harness starts; the speed is judged on the simulated plant's true
shaft speed (``drive sim --true-speed``). See docs/performance.md for what was measured.
"""

from __future__ import annotations

import csv
import json
import math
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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

ROOT = Path(__file__).resolve().parents[2]
"""The repository, whose ``cli.main`` the processes run."""

SPEED_RPM = 300.0
"""The speed held (the paper's load step, Fig. 10)."""
LOAD_NM = 5.0
"""The dynamometer's load step."""
BOARD_RATE_HZ = 4000.0
"""The simulated board's rate in the ``drive`` placement. At 10 kHz the simulated ECU does not
keep real time in Python on a loaded 2-core machine (docs/performance.md)."""
SIM_READY_S = 60.0
"""How long a simulator may take to start (a loaded machine takes seconds to import)."""


@dataclass(frozen=True)
class PlacementCase:
    """One run: the placement, the host's rate and the simulated board's, Hz."""

    name: str
    placement: str
    host_rate_hz: float
    board_rate_hz: float


CASES = (
    PlacementCase("host_1000", "host", 1000.0, 1000.0),
    PlacementCase("drive_1000", "drive", 1000.0, BOARD_RATE_HZ),
    PlacementCase("drive_250", "drive", 250.0, BOARD_RATE_HZ),
)
"""The cases of ``drive bench loop``'s ``placement`` key: in the ``host`` placement the host
runs every board period, so its board runs at the host's rate."""


class _Ecu(Protocol):
    """What ``TrueSpeedLog`` reads of a simulated ECU (``sim_backend.ecu.EcuNode``)."""

    @property
    def k(self) -> int: ...
    @property
    def t(self) -> float: ...
    @property
    def tau_load(self) -> float: ...
    @property
    def power_stage_on(self) -> bool: ...


@dataclass
class TrueSpeedLog:
    """The plant's true shaft speed, the load in force and whether the power stage is on, as
    a simulated ECU's bench has them, every ``every`` periods (``drive sim --true-speed``)."""

    every: int = 1
    t_s: list[float] = field(default_factory=list)
    w_m_rpm: list[float] = field(default_factory=list)
    tau_load_nm: list[float] = field(default_factory=list)
    powered: list[bool] = field(default_factory=list)
    _next_k: int = 0

    def sample(self, ecu: _Ecu, w_m: float) -> None:
        """Note the ECU's present period if one is due (``w_m``: its plant's speed, rad/s)."""
        if ecu.k < self._next_k:
            return
        self._next_k = ecu.k + self.every
        self.t_s.append(ecu.t)
        self.w_m_rpm.append(w_m * 30.0 / math.pi)
        self.tau_load_nm.append(ecu.tau_load)
        self.powered.append(ecu.power_stage_on)

    def write_csv(self, path: Path) -> None:
        """Columns ``t_s``, ``w_m_rpm``, ``tau_load_nm``, ``power_stage_on`` (0 or 1)."""
        with path.open("w", newline="") as f:
            out = csv.writer(f, lineterminator="\n")
            out.writerow(("t_s", "w_m_rpm", "tau_load_nm", "power_stage_on"))
            rows = zip(self.t_s, self.w_m_rpm, self.tau_load_nm, self.powered, strict=True)
            out.writerows((f"{t:.6f}", f"{w:.4f}", f"{tau:.4f}", int(on)) for t, w, tau, on in rows)

    @classmethod
    def read_csv(cls, path: Path) -> TrueSpeedLog:
        """A log that ``write_csv`` wrote."""
        log = cls()
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                log.t_s.append(float(row["t_s"]))
                log.w_m_rpm.append(float(row["w_m_rpm"]))
                log.tau_load_nm.append(float(row["tau_load_nm"]))
                log.powered.append(row["power_stage_on"] == "1")
        return log


@dataclass(frozen=True)
class TrueFigures:
    """A hold and load step judged on the true speed, over the samples with the power on.

    ``speed_error_true_percent`` is the mean of |w_m - w_ref| over the powered hold, load step
    included, in percent of w_ref; ``dip_true_rpm`` the largest fall below w_ref while the
    load is on. The load's times are the simulator's own (its clock), NaN without a step.
    """

    speed_error_true_percent: float
    dip_true_rpm: float
    load_on_s: float
    load_off_s: float


def true_figures(log: TrueSpeedLog, ref_rpm: float, load_nm: float) -> TrueFigures:
    """The figures of ``TrueFigures`` from a simulator's log (NaN where it has no sample)."""
    columns = zip(log.t_s, log.w_m_rpm, log.tau_load_nm, log.powered, strict=True)
    rows = [(t, w, tau) for t, w, tau, on in columns if on]
    if not rows:
        return TrueFigures(math.nan, math.nan, math.nan, math.nan)
    error = 100.0 * statistics.fmean(abs(w - ref_rpm) for _, w, _ in rows) / abs(ref_rpm)
    loaded = [(t, w) for t, w, tau in rows if abs(tau) >= 0.5 * abs(load_nm)]
    if not loaded:
        return TrueFigures(error, math.nan, math.nan, math.nan)
    on_s = loaded[0][0]
    off_s = next((t for t, _, tau in rows if t > on_s and abs(tau) < 0.5 * abs(load_nm)), math.nan)
    dip = ref_rpm - min(w for _, w in loaded)
    return TrueFigures(error, dip, on_s, off_s)


@dataclass(frozen=True)
class CaseResult:
    """One case of ``placement`` (docs/json.md)."""

    rate_hz: float
    board_rate_hz: float
    placement: str
    outcome: str
    periods: int
    missed_deadlines: int
    late_commands: int
    host_over_period: int
    faults: list[str]
    speed_error_true_percent: float
    dip_true_rpm: float
    load_on_s: float
    load_off_s: float
    load_average: float
    refused: str | None

    def to_dict(self) -> dict[str, Any]:
        """The case's JSON object."""
        return asdict(self)


def busy_loop() -> None:
    """One process of the background load: a core's worth of work at the lowest priority."""
    os.nice(19)
    while True:
        pass


@contextmanager
def background_load(processes: int, target: float, wait_s: float = 120.0) -> Iterator[None]:
    """``processes`` busy loops (``busy_loop``, nice 19) for the block, which starts once the
    1-minute load average reaches ``target`` or after ``wait_s``; the loops are killed after."""
    started = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                "from sim_backend.experiments.placement_bench import busy_loop; busy_loop()",
            ],
            env=child_env(),
            cwd=ROOT,
        )
        for _ in range(processes)
    ]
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


def scenario_toml(duration_s: float, ref_rpm: float, load_nm: float) -> str:
    """The hold: ``ref_rpm`` throughout, ``load_nm`` on at a third of the run, off at two."""
    on, off = duration_s / 3.0, 2.0 * duration_s / 3.0
    return (
        'name = "placement_hold"\n'
        f'description = "hold {ref_rpm:g} r/min, {load_nm:g} N m on and off"\n'
        f'duration = {duration_s!r}\nkind = "load_step"\nevents = [{on!r}, {off!r}]\n'
        f"[speed_ref_rpm]\npoints = [[0.0, {ref_rpm!r}]]\n"
        f"[tau_load]\npoints = [[0.0, 0.0], [{on!r}, {load_nm!r}], [{off!r}, 0.0]]\n"
    )


DRIVE = [sys.executable, "-m", "cli.main"]
"""The ``drive`` command in a process of its own."""


def run_case(case: PlacementCase, duration_s: float, work: Path) -> CaseResult:
    """One case in ``work`` (a directory of its own): the simulator started and waited for,
    the host run to its end, the simulator stopped (SIGINT) and both summaries read."""
    bus = private_bus()
    scenario = work / "scenario.toml"
    scenario.write_text(scenario_toml(duration_s, SPEED_RPM, LOAD_NM))
    true_csv, sim_out, sim_err = work / "true.csv", work / "sim.json", work / "sim.err"
    env = child_env()
    with LoadSampler() as load, sim_out.open("w") as out, sim_err.open("w") as err:
        sim = subprocess.Popen(
            [*DRIVE, "sim", *bus, "--realtime", "--rate", f"{case.board_rate_hz:g}",
             "--initial-speed", f"{SPEED_RPM:g}", "--duration", f"{duration_s + 120.0:g}",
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
    return case_result(case, host, json.loads(sim_out.read_text() or "{}"), true_csv, load.mean)


def placement_args(case: PlacementCase) -> list[str]:
    """``drive run``'s placement options for ``case``."""
    if case.placement == "host":
        return []
    return ["--placement", case.placement, "--host-rate", f"{case.host_rate_hz:g}"]


def wait_ready(sim: subprocess.Popen[bytes], err: Path) -> None:
    """Wait until the simulator says it runs; RuntimeError if it ends or takes too long."""
    end = time.monotonic() + SIM_READY_S
    while "running" not in err.read_text():
        if sim.poll() is not None or time.monotonic() > end:
            raise RuntimeError(f"drive sim did not start: {err.read_text().strip()}")
        time.sleep(0.1)


def case_result(
    case: PlacementCase,
    host: subprocess.CompletedProcess[str],
    sim: dict[str, Any],
    true_csv: Path,
    load_average: float,
) -> CaseResult:
    """A case's figures from both summaries and the simulator's true-speed log; a host that
    refused to start (exit 2) gives its one line as ``refused``."""
    summary: dict[str, Any] = json.loads(host.stdout) if host.stdout.strip() else {}
    refused = None
    if host.returncode == 2:
        lines = host.stderr.strip().splitlines()
        refused = lines[-1].removeprefix("error: ") if lines else "exit 2"
    log = TrueSpeedLog.read_csv(true_csv) if true_csv.exists() else TrueSpeedLog()
    figures = true_figures(log, SPEED_RPM, LOAD_NM)
    faults = list(summary.get("faults", []))
    ecu_fault = sim.get("fault", "NONE")
    if ecu_fault != "NONE" and ecu_fault not in faults:
        faults.append(ecu_fault)
    timing = summary.get("loop_timing") or {}
    return CaseResult(
        rate_hz=case.host_rate_hz,
        board_rate_hz=case.board_rate_hz,
        placement=case.placement,
        outcome=summary.get("outcome", "refused" if refused else "no summary"),
        periods=int(summary.get("periods", 0)),
        missed_deadlines=int(sim.get("missed_deadlines", 0)),
        late_commands=int(sim.get("late_commands", 0)),
        host_over_period=int(timing.get("over_period", 0)),
        faults=faults,
        speed_error_true_percent=figures.speed_error_true_percent,
        dip_true_rpm=figures.dip_true_rpm,
        load_on_s=figures.load_on_s,
        load_off_s=figures.load_off_s,
        load_average=load_average,
        refused=refused,
    )


@dataclass(frozen=True)
class PlacementBench:
    """``drive bench loop``'s ``placement`` key: every case of ``cases`` for ``duration_s``
    under ``load_processes`` busy loops, started once the load average reaches
    ``load_target`` (or after two minutes)."""

    duration_s: float = 60.0
    load_processes: int = 4
    load_target: float = 4.0
    cases: Sequence[PlacementCase] = CASES

    def run(self) -> dict[str, Any]:
        """Every case, one after the other under the same load: their JSON objects, and the
        setup."""
        out: dict[str, Any] = {}
        with background_load(self.load_processes, self.load_target):
            for case in self.cases:
                with tempfile.TemporaryDirectory(prefix=f"placement-{case.name}-") as work:
                    out[case.name] = run_case(case, self.duration_s, Path(work)).to_dict()
        out["setup"] = {
            "duration_s": self.duration_s,
            "speed_rpm": SPEED_RPM,
            "load_step_nm": LOAD_NM,
            "background_processes": self.load_processes,
            "bus": "udp_multicast",
        }
        return out
