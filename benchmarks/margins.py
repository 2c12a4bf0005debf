"""The speed loop's margins by injection over the full grid (docs/control.md, "Stability margins").

Both rule-based presets at 10 and 2 kHz on Table 1's motor, plant L 0.25-4x, R 0.5-2x,
J 0.5-10x and f_s / f_e of Table 1's motor at 300 r/min and 8 (``MarginGrid``'s defaults):
each cell's margins measured by loop-breaking injection and the discrete model's, the minima
and where they were found, and a markdown table of every cell.

    .venv/bin/python benchmarks/margins.py            # markdown
    .venv/bin/python benchmarks/margins.py --json     # every cell
    .venv/bin/python benchmarks/margins.py --scheme baseline_robust   # other presets
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drive.control import PRESETS, MotorParams
from sim_backend.experiments import MarginGrid, run_margins


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--scheme", action="append", choices=list(PRESETS), help="(repeatable)")
    args = ap.parse_args()
    grid = MarginGrid(schemes=tuple(args.scheme)) if args.scheme else MarginGrid()
    result = run_margins(grid, PRESETS, MotorParams())
    out = result.json(with_cells=True)
    if args.json:
        print(json.dumps(out, indent=1))
        return
    print(f"phase margin min {out['phase_deg_min']} deg at {out['phase_min_at']}")
    print(f"gain margin min {out['gain_db_min']} dB at {out['gain_min_at']}")
    print(f"cells meeting both targets: {out['cells_meeting_targets']} of {out['grid']['cells']}")
    print(f"not linear: {len(out['not_linear_at'])}\n")
    print("| scheme | rate Hz | L | R | J | f_s/f_e | PM deg (model) | GM dB (model) |")
    print("|---|---|---|---|---|---|---|---|")
    for c in out["cells"]:
        m, d = c["measured"] or {"phase_deg": "not linear", "gain_db": "not linear"}, c["model"]
        print(
            f"| {c['scheme']} | {c['rate_hz']:.0f} | {c['L']} | {c['R']} | {c['J']} | "
            f"{c['fs_over_fe'] or '-'} | {m['phase_deg']} ({d['phase_deg']}) | "
            f"{m['gain_db']} ({d['gain_db']}) |"
        )


if __name__ == "__main__":
    main()
