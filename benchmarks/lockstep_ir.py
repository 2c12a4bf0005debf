"""The lockstep's machine instructions per period, this checkout against an earlier commit.

On a shared 2-core machine CPU time moves by x1.5 from run to run, more than a change to the
glue saves. Valgrind's callgrind counts the instructions instead: the ratio of two commits
repeats to 0.2 %. Only ``run_lockstep`` is counted, nodes built and result taken included,
as ``drive bench loop`` times it: it runs inside ``functools.reduce``, the C function
callgrind collects in (``--toggle-collect``; the interpreter's symbols are needed). Needs
``valgrind`` (about 70 s a run of 0.3 s).

    .venv/bin/python benchmarks/lockstep_ir.py --base 111b8f5 --repeats 3 --duration 0.3
"""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.ab import alternate, parser  # noqa: E402

CHILD = r"""
import functools, sys
sys.path.insert(0, sys.argv[1])
from dataclasses import replace
from drive.control.params import TABLE_1
from drive.control.presets import PRESETS
from sim_backend.experiments.bus_run import run_lockstep
from sim_backend.experiments.scenarios import PAPER_SCENARIOS
sc = replace(PAPER_SCENARIOS["load_step"], duration=float(sys.argv[2]))
cfg = PRESETS["improved"]
run_lockstep(replace(sc, duration=0.02), cfg, TABLE_1)  # caches warm
# Counted: what runs inside functools.reduce (the lockstep uses no reduce of its own).
res = functools.reduce(lambda _, s: run_lockstep(s, cfg, TABLE_1), [sc], None)
print("periods", res.periods)
"""


def instructions_per_period(tree: Path, duration: float) -> float:
    """One run of ``tree`` under callgrind: instructions counted over the periods run."""
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run(
            [
                "valgrind",
                "--tool=callgrind",
                "--collect-atstart=no",
                "--toggle-collect=functools_reduce",
                f"--callgrind-out-file={tmp}/callgrind.out",
                sys.executable,
                "-c",
                CHILD,
                str(tree),
                str(duration),
            ],
            capture_output=True,
            text=True,
            check=True,
            cwd=tmp,  # not the checkout: its modules must come from ``tree``
            env={**os.environ, "PYTHONHASHSEED": "0"},
        )
    periods = int(re.search(r"^periods (\d+)", out.stdout, re.M).group(1))  # type: ignore[union-attr]
    collected = int(re.search(r"Collected : (\d+)", out.stderr).group(1))  # type: ignore[union-attr]
    return collected / periods


def main() -> None:
    args = parser(__doc__, repeats=3, duration=0.3).parse_args()
    runs = alternate(
        args.base, args.repeats, lambda tree: instructions_per_period(tree, args.duration)
    )
    median = {name: statistics.median(r) for name, r in runs.items()}
    print(
        json.dumps(
            {
                "base_revision": args.base,
                "instructions_per_period": {n: [round(x) for x in r] for n, r in runs.items()},
                "median": {n: round(m) for n, m in median.items()},
                "this_over_base": round(median["this"] / median["base"], 4),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
