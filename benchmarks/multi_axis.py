"""Several axes from one host on one bus: what an axis costs (a benchmark, not a test).

Lockstep: 1, 2, 4 and 8 axes on the embedded virtual bus, the cost per axis-period. Real time
(``--realtime``): ``drive sim`` for every ECU (or one per axis, ``--sim-per-axis``) and one
``drive run --axis ...`` host over udp_multicast: each ECU's misses, late commands and round
trips. The setting and the figures: docs/running.md ("Several axes").

    .venv/bin/python benchmarks/multi_axis.py --json
    .venv/bin/python benchmarks/multi_axis.py --realtime 2 4 --json
"""

from __future__ import annotations

import argparse
import json
import math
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

from drive.control import PRESETS, TABLE_1  # noqa: E402
from drive.host import HostConfig  # noqa: E402
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, make_nodes, run_axes, run_nodes  # noqa: E402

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
    n_axes: int,
    rate_hz: float,
    duration: float,
    host_spin_us: float,
    ecu_spin_us: float,
    sim_per_axis: bool = False,
) -> dict[str, Any]:
    """One ``drive sim`` process for every ECU (or one per axis) and one ``drive run`` host over
    a private udp_multicast bus."""
    rnd = random.Random()
    group = f"ff11::7079:{os.getpid() & 0xFFFF:x}:{rnd.getrandbits(16):x}"
    bus = ["-i", "udp_multicast", "-c", group, "--bus-kwargs", f"port={rnd.randint(40000, 59999)}"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env.update({"PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)})
    nodes = [str(n) for n in range(1, n_axes + 1)]
    boards = [[n] for n in nodes] if sim_per_axis else [nodes]
    sim = [*DRIVE, "sim", *bus, "--realtime", "--rate", f"{rate_hz:g}"]
    sim_tail = ["--duration", f"{duration + 30:g}", "--spin-us", f"{ecu_spin_us:g}", "--json"]
    sims = [
        subprocess.Popen(
            [*sim, *_repeated("--node", board), *sim_tail],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=env,
            text=True,
        )
        for board in boards
    ]
    try:
        time.sleep(2.0)  # the simulators' imports
        load_before = os.getloadavg()[0]
        host = subprocess.run(
            [
                *(*DRIVE, "run", *bus, *_repeated("--axis", nodes)),
                *("--speed", "300", "--rate", f"{rate_hz:g}", "--duration", f"{duration:g}"),
                *("--telemetry-decimation", "0", "--peer-timeout", "10"),
                *("--on-fault", "stop-axis", "--json", "--spin-us", f"{host_spin_us:g}"),
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=duration + 120,
        )
        load_after = os.getloadavg()[0]
    finally:
        outs = []
        for p in sims:
            p.terminate()
            outs.append(p.communicate(timeout=30)[0])
    ecus = [e for out in outs for e in _axes_of(_json_of(out))]
    host_axes = _json_of(host.stdout).get("axes", [])
    return {
        "axes": n_axes,
        "sim_processes": len(sims),
        "rate_hz": rate_hz,
        "host_spin_us": host_spin_us,
        "ecu_spin_us": ecu_spin_us,
        "load_average_1min": [round(load_before, 2), round(load_after, 2)],
        "host_exit": host.returncode,
        **{f"host_{name}": [a[key] for a in host_axes] for name, key in HOST_KEYS.items()},
        **{f"ecu_{key}": [e.get(key) for e in ecus] for key in ECU_KEYS},
    }


DRIVE = (sys.executable, "-m", "cli.main")
"""The CLI, run from this checkout."""


def _json_of(stdout: str) -> dict[str, Any]:
    """What a ``--json`` process printed, or nothing if it printed no object."""
    out: dict[str, Any] = json.loads(stdout) if stdout.strip().startswith("{") else {}
    return out


def _axes_of(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """The ECUs of a ``drive sim --json`` summary: its axes, or the one it describes."""
    axes: list[dict[str, Any]] = summary.get("axes", [summary])
    return axes


def _repeated(option: str, values: list[str]) -> list[str]:
    """``option`` before each of ``values``."""
    return [a for v in values for a in (option, v)]


HOST_KEYS = {
    "outcomes": "outcome",
    "periods": "periods",
    "coasted": "coasted_periods",
    "missed_deadlines": "missed_deadlines",
}
"""What the host reports per axis (``drive run --json``), as ``host_<name>`` lists."""


ECU_KEYS = (
    "periods",
    "missed_deadlines",
    "late_commands",
    "fault",
    "answers_timed",
    "latency_p50_us",
    "latency_p99_us",
    "latency_max_us",
    "feedback_lag_p99_us",
)
"""What each simulated ECU reports (``drive sim --json``), as ``ecu_<key>`` lists."""


def realtime_runs(repeat: int, **kwargs: Any) -> dict[str, Any]:
    """``repeat`` runs of ``realtime``, and the median over runs of each per-run figure (the
    worst axis of a run: its most missed deadlines and late commands, its highest latency
    percentiles; and the axes that completed)."""
    runs = [realtime(**kwargs) for _ in range(repeat)]

    def worst(run: dict[str, Any], key: str) -> float:
        values = [v for v in run[f"ecu_{key}"] if v is not None]
        return max(values) if values else math.nan

    median = {
        "axes_completed": statistics.median(r["host_outcomes"].count("completed") for r in runs),
        "ecu_periods_min": statistics.median(
            min((p for p in r["ecu_periods"] if p is not None), default=0) for r in runs
        ),
        **{
            f"{key}_worst": statistics.median(worst(r, key) for r in runs)
            for key in ("missed_deadlines", "late_commands", "latency_p50_us", "latency_p99_us")
        },
        "latency_max_us_worst": statistics.median(worst(r, "latency_max_us") for r in runs),
        "load_average_1min": statistics.median(x for r in runs for x in r["load_average_1min"]),
    }
    return {"median_of_runs": median, "runs": runs}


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
    ap.add_argument("--rt-repeat", type=int, default=3, help="real-time runs per axes count")
    ap.add_argument(
        "--sim-per-axis", action="store_true", help="one drive sim process per axis, not one"
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.realtime:
        out: dict[str, Any] = {
            "realtime": [
                realtime_runs(
                    args.rt_repeat,
                    n_axes=n,
                    rate_hz=args.rate,
                    duration=args.rt_duration,
                    host_spin_us=args.host_spin_us,
                    ecu_spin_us=args.ecu_spin_us,
                    sim_per_axis=args.sim_per_axis,
                )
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
