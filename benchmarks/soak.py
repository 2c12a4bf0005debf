"""Soak: 10^6 lockstep periods with every injection kind on at low rates (a benchmark, not a test).

Host, injected ECU and dynamometer on a virtual bus, faults and recoveries included, then a
stall; frames, rejections, injections, faults and memory at start and end, to show that nothing
grows. The setting and the figures: docs/faults.md ("Soak").

    .venv/bin/python benchmarks/soak.py               # 10^6 periods, a few minutes
    .venv/bin/python benchmarks/soak.py --periods 50000 --json
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import sys
import time
import tracemalloc
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drive.control import (
    PRESETS,
    DriveController,
    InverterParams,
    MotorParams,
    speed_setpoints,
)
from drive.host import HostConfig, HostNode
from drive.runtime import Lockstep, open_virtual_buses, unique_virtual_channel
from sim_backend.bench import MotorBench
from sim_backend.dyno import DynoNode
from sim_backend.ecu import EcuConfig, EcuNode, InjectedEcu
from sim_backend.inject import InjectionSpec, add_counts

T_S = 1e-4


def rss_mib() -> float:
    """Resident set size now, MiB (from /proc; peak from getrusage where /proc is missing)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def memory() -> dict[str, float]:
    gc.collect()
    current, _ = tracemalloc.get_traced_memory()
    return {
        "traced_mib": round(current / 2**20, 3),
        "rss_mib": round(rss_mib(), 1),
        "gc_objects": len(gc.get_objects()),
    }


def soak(periods: int, seed: int) -> dict[str, object]:
    spec = InjectionSpec(
        loss=1e-3,
        corrupt=1e-3,
        garble=2e-4,
        duplicate=1e-3,
        delay_us=10.0,
        jitter_us=20.0,
        stall_after_s=0.98 * periods * T_S,
        encoder_glitch=2e-6,
        seed=seed,
    )
    motor = MotorParams()
    bench = MotorBench(motor, seed=seed)
    bench.plant.state.w_m = 300 * 2 * 3.141592653589793 / 60
    ecu = EcuNode(bench, EcuConfig(T_s=T_S, hold_speed_while_disabled=True))
    node = InjectedEcu(ecu, spec)
    channel = unique_virtual_channel("soak")
    buses = open_virtual_buses(channel, 3)
    rejected_host: Counter[str] = Counter()
    faults: list[str] = []
    hosts = 0
    frames = 0
    t0 = time.perf_counter()
    mem_start: dict[str, float] | None = None
    # tracemalloc slows Python several times over: it traces the last tenth of the run (after
    # the first host's start-up), and what it holds at the end is what that tenth retained.
    trace_from = max(periods - max(periods // 10, 1000), 0)
    try:
        first = node.start(0.0)
        dyno = DynoNode(lambda t: 2.0, T_S)
        while ecu.k < periods:
            ctrl = DriveController(
                motor, bench.encoder.params, InverterParams(), PRESETS["improved"], T_S
            )
            remaining = (periods - ecu.k) * T_S
            setpoint = speed_setpoints(lambda t: 300.0)
            host = HostNode(ctrl, setpoint, remaining, HostConfig(T_s=T_S), record=False)
            hosts += 1
            sched = Lockstep(
                buses,
                [node, host, dyno],
                timestamp=lambda: ecu.t,
                node_clock=lambda: ecu.t,
                pacer=node,
            )
            sched.start([first, [], dyno.start() if hosts == 1 else []])
            first = []
            if mem_start is None:
                sched.run(lambda h=host: h.done or ecu.k >= 2000)  # type: ignore[misc]
                mem_start = memory()  # imports, caches and the first host are in
            if not tracemalloc.is_tracing():
                sched.run(lambda h=host: h.done or ecu.k >= trace_from)  # type: ignore[misc]
                if ecu.k >= trace_from:
                    gc.collect()
                    tracemalloc.start()
            sched.run(lambda h=host: h.done or ecu.k >= periods)  # type: ignore[misc]
            frames += sched.sent
            rejected_host.update(host.rx.rejected)
            faults += host.report.faults
            if host.report.host_fault is not None:
                break  # the ECU fell silent (the stall): nothing more to run against
    finally:
        for b in buses:
            b.shutdown()
    mem_end = memory()
    tracemalloc.stop()
    return {
        "periods": ecu.k,
        "wall_s": round(time.perf_counter() - t0, 1),
        "frames_seen": frames,
        "rejected": {"host": dict(rejected_host), "ecu": ecu.rejected},
        "injected": add_counts(node.injected),
        "injected_by_direction": node.injected_by_direction,
        "faults": dict(Counter(f.split(" ")[0] for f in faults)),
        "host_runs": hosts,
        "missed_deadlines": ecu.missed_deadlines,
        "late_commands": ecu.late_commands,
        "final_ecu": {"state": ecu.state.name, "fault": ecu.fault.name},
        "memory_start": mem_start,
        "memory_end": mem_end,
        "traced_periods": periods - trace_from,
        "spec": {k: v for k, v in spec.__dict__.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    result = soak(args.periods, args.seed)
    if args.json:
        print(json.dumps(result, indent=2))
        return
    for key, value in result.items():
        print(f"{key:>22}: {value}")


if __name__ == "__main__":
    main()
