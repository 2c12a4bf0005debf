"""Several axes from one host on one bus: what an axis costs (a benchmark, not a test).

Lockstep: 1, 2, 4 and 8 axes (nodes 1..N, seeds 0..N-1, Table 1's motor, the improved
controller holding 1500 r/min at 10 kHz) on the embedded virtual bus, one process; the median
of ``--repeat`` runs of ``--duration`` s of ECU time each. A bus period serves every axis once,
so periods/s falls as axes are added; the cost per axis-period is what should stay flat.

Real time (``--realtime``): one ``drive sim`` process per axis (nodes 1..N, real-time mode) and
one ``drive run --axis 1 ... --axis N`` host, over udp_multicast on a private port and an
interface-local ff11:: group, at ``--rate`` Hz: each ECU's missed deadlines and late commands
(answers that arrived after their period boundary) and the host's view.

    .venv/bin/python benchmarks/multi_axis.py --json
    .venv/bin/python benchmarks/multi_axis.py --realtime 2 4 --json
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drive.host import HostConfig  # noqa: E402
from drive.params import TABLE_1  # noqa: E402
from drive.presets import PRESETS  # noqa: E402
from sim_backend.bus_run import make_nodes, run_axes, run_nodes  # noqa: E402
from sim_backend.closed_loop import BenchConfig  # noqa: E402
from sim_backend.scenarios import PAPER_SCENARIOS  # noqa: E402

T_S = 1e-4


def lockstep(n_axes: int, duration: float, repeat: int) -> dict[str, float]:
    """Median wall time of ``repeat`` runs of ``n_axes`` axes; periods/s and us per axis-period."""
    sc = replace(PAPER_SCENARIOS["speed_step"], duration=duration)
    times = []
    periods = 0
    for _ in range(repeat):
        axes = [
            make_nodes(
                sc,
                PRESETS["improved"],
                TABLE_1,
                BenchConfig(T_s=T_S, seed=i),
                HostConfig(node_id=i + 1, T_s=T_S),
            )
            for i in range(n_axes)
        ]
        t0 = time.perf_counter()
        results = run_axes(axes)[0]
        times.append(time.perf_counter() - t0)
        periods = max(r.periods for r in results)
    wall = statistics.median(times)
    return {
        "axes": n_axes,
        "periods": periods,
        "wall_s": round(wall, 3),
        "periods_per_s": round(periods / wall),
        "us_per_axis_period": round(wall / (periods * n_axes) * 1e6, 1),
    }


def single(duration: float, repeat: int) -> dict[str, float]:
    """The single-axis path (``run_nodes``) for comparison with one axis of ``run_axes``."""
    sc = replace(PAPER_SCENARIOS["speed_step"], duration=duration)
    times = []
    periods = 0
    for _ in range(repeat):
        nodes = make_nodes(
            sc, PRESETS["improved"], TABLE_1, BenchConfig(T_s=T_S), HostConfig(T_s=T_S)
        )
        t0 = time.perf_counter()
        periods = run_nodes(nodes).periods
        times.append(time.perf_counter() - t0)
    wall = statistics.median(times)
    return {"periods": periods, "wall_s": round(wall, 3), "periods_per_s": round(periods / wall)}


def realtime(
    n_axes: int, rate_hz: float, duration: float, host_spin_us: float, ecu_spin_us: float
) -> dict[str, Any]:
    """N ``drive sim`` processes and one ``drive run`` host over a private udp_multicast bus."""
    rnd = random.Random()
    group = f"ff11::7079:{os.getpid() & 0xFFFF:x}:{rnd.getrandbits(16):x}"
    bus = ["-i", "udp_multicast", "-c", group, "--bus-kwargs", f"port={rnd.randint(40000, 59999)}"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env.update({"PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)})
    drive = [sys.executable, "-m", "cli.main"]
    sims = [
        subprocess.Popen(
            [
                *(*drive, "sim", *bus, "--realtime", "--rate", f"{rate_hz:g}", "--node", str(n)),
                *("--duration", f"{duration + 30:g}", "--spin-us", f"{ecu_spin_us:g}", "--json"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=env,
            text=True,
        )
        for n in range(1, n_axes + 1)
    ]
    try:
        time.sleep(2.0)  # the simulators' imports
        axes = [a for n in range(1, n_axes + 1) for a in ("--axis", str(n))]
        host = subprocess.run(
            [
                *(*drive, "run", *bus, *axes, "--speed", "300", "--rate", f"{rate_hz:g}"),
                *("--duration", f"{duration:g}", "--telemetry-decimation", "0"),
                *("--peer-timeout", "10", "--on-fault", "stop-axis", "--json"),
                *("--spin-us", f"{host_spin_us:g}"),
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=duration + 120,
        )
    finally:
        outs = []
        for sim in sims:
            sim.terminate()
            outs.append(sim.communicate(timeout=30)[0])
    summary = json.loads(host.stdout) if host.stdout.strip().startswith("{") else {}
    ecus = [json.loads(o) if o.strip().startswith("{") else {} for o in outs]
    return {
        "axes": n_axes,
        "rate_hz": rate_hz,
        "host_spin_us": host_spin_us,
        "ecu_spin_us": ecu_spin_us,
        "host_exit": host.returncode,
        "host_outcomes": [a["outcome"] for a in summary.get("axes", [])],
        "host_periods": [a["periods"] for a in summary.get("axes", [])],
        "host_coasted": [a["coasted_periods"] for a in summary.get("axes", [])],
        "ecu_periods": [e.get("periods") for e in ecus],
        "ecu_missed_deadlines": [e.get("missed_deadlines") for e in ecus],
        "ecu_late_commands": [e.get("late_commands") for e in ecus],
        "ecu_fault": [e.get("fault") for e in ecus],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--axes", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--duration", type=float, default=0.2, help="ECU time per run, s")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--realtime", type=int, nargs="*", help="axes counts for real time")
    ap.add_argument("--rate", type=float, default=1000.0, help="real-time rate, Hz")
    ap.add_argument("--rt-duration", type=float, default=10.0, help="real-time run, s")
    ap.add_argument("--host-spin-us", type=float, default=0.0, help="drive run --spin-us")
    ap.add_argument("--ecu-spin-us", type=float, default=0.0, help="drive sim --spin-us")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.realtime:
        out: dict[str, Any] = {
            "realtime": [
                realtime(n, args.rate, args.rt_duration, args.host_spin_us, args.ecu_spin_us)
                for n in args.realtime
            ]
        }
    else:
        out = {
            "single_axis_path": single(args.duration, args.repeat),
            "lockstep": [lockstep(n, args.duration, args.repeat) for n in args.axes],
        }
    print(json.dumps(out, indent=2) if args.json else out)


if __name__ == "__main__":
    main()
