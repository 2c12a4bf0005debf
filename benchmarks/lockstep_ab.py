"""The lockstep's time per period, this checkout against an earlier commit, in one run.

On a shared machine a before/after comparison is fair only when both are measured together:
``--base`` (a git revision) is extracted to a temporary directory and both trees run in
alternation, each in a fresh process, through the layers of ``drive bench loop``'s breakdown.
Medians in CPU time of the measuring thread; docs/performance.md has the method and results.

    .venv/bin/python benchmarks/lockstep_ab.py --base d7c8356 --repeats 9 --duration 0.5
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.ab import alternate, parser  # noqa: E402

CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
from dataclasses import replace
try:  # the layered layout (drive/control, sim_backend/experiments)
    from drive.control import PRESETS, TABLE_1
    from sim_backend.experiments import PAPER_SCENARIOS, make_nodes, run_in_process, run_lockstep
    from sim_backend.experiments.perf import shuttle
except ImportError:  # the flat one before it, the harness in benchmarks/ (or sim_backend/)
    from drive.params import TABLE_1
    from drive.presets import PRESETS
    from sim_backend.bus_run import make_nodes, run_lockstep
    from sim_backend.closed_loop import run_in_process
    from sim_backend.scenarios import PAPER_SCENARIOS
    try:
        from benchmarks.perf import shuttle
    except ImportError:
        from sim_backend.perf import shuttle

duration = float(sys.argv[2])
sc = replace(PAPER_SCENARIOS["load_step"], duration=duration)
cfg = PRESETS["improved"]
run_lockstep(replace(sc, duration=0.05), cfg, TABLE_1)  # imports and caches warm


def timed(fn):
    w, c = time.perf_counter(), time.thread_time()
    result = fn()
    return result, time.perf_counter() - w, time.thread_time() - c


out = {}
_, w, c = timed(lambda: run_in_process(sc, cfg, TABLE_1))
n = round(duration / 1e-4)  # the in-process loop has no handshake
out["maths"] = [w / n * 1e6, c / n * 1e6]
n, w, c = timed(lambda: shuttle(make_nodes(sc, cfg, TABLE_1)))
out["nodes"] = [w / n * 1e6, c / n * 1e6]
res, w, c = timed(lambda: run_lockstep(sc, cfg, TABLE_1))
out["stack"] = [w / res.periods * 1e6, c / res.periods * 1e6]
print(json.dumps(out))
"""


def run_once(tree: Path, duration: float) -> dict[str, list[float]]:
    """One child process's three runs, us per period as [wall, cpu] by layer."""
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(tree), str(duration)],
        capture_output=True,
        text=True,
        check=True,
        cwd=tempfile.gettempdir(),  # not the checkout: its modules must come from ``tree``
    )
    result: dict[str, list[float]] = json.loads(out.stdout)
    return result


def summary(runs: list[dict[str, list[float]]], clock: int) -> dict[str, float]:
    """Medians of the layers, us per period (``clock``: 0 wall, 1 CPU)."""

    def med(key: str) -> float:
        return statistics.median(r[key][clock] for r in runs)

    maths, nodes, stack = med("maths"), med("nodes"), med("stack")
    return {
        "control_and_plant_us": round(maths, 1),
        "codec_e2e_nodes_us": round(nodes - maths, 1),
        "bus_and_scheduler_us": round(stack - nodes, 1),
        "period_us": round(stack, 1),
        "periods_per_s": round(1e6 / stack),
    }


def main() -> None:
    args = parser(__doc__, repeats=5, duration=0.5).parse_args()
    runs = alternate(args.base, args.repeats, lambda tree: run_once(tree, args.duration))
    report = {name: {"cpu": summary(r, 1), "wall": summary(r, 0)} for name, r in runs.items()}
    speed_up = {
        clock: round(
            report["this"][clock]["periods_per_s"] / report["base"][clock]["periods_per_s"], 3
        )
        for clock in ("cpu", "wall")
    }
    print(
        json.dumps(
            {"base_revision": args.base, "repeats": args.repeats, **report, "speed_up": speed_up},
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
