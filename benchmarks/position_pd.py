"""The position loop against a plain PD position loop: the table of docs/control.md.

Table 1's motor, each scheme at 10 and 2 kHz, in process: the bench's 10-turn S-curve move
and its 5 N m hold (``sim_backend.experiments.ModeBench``), made by the position loop over
the scheme's speed loop and by the PD (``drive.control.PdPositionMove``: P and D from the same
rules' bandwidths, the same feedforward), judged on the plant's true angle.

    .venv/bin/python benchmarks/position_pd.py            # markdown
    .venv/bin/python benchmarks/position_pd.py --json
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drive.control import MotorParams, preset
from sim_backend.experiments import BenchConfig, ModeBench, run_modes

LOOPS = {"position loop": ModeBench(), "plain PD": replace(ModeBench(), pd=True)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    motor = MotorParams()
    controllers = {c: preset(c) for c in ("baseline", "improved")}
    rated = motor.k_t * controllers["baseline"].limits.i_q_max
    out = {
        loop: {
            c: {rate: f.json() for rate, f in by_rate.items()}
            for c, by_rate in run_modes(
                controllers, motor, BenchConfig().encoder, rated, setup
            ).items()
        }
        for loop, setup in LOOPS.items()
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(
        "| loop | scheme | rate | FE max (turn) | settling (s) | overshoot (turn) "
        "| final error (turn) | hold peak (mrad) | recovery (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for loop, by_c in out.items():
        for c, by_rate in by_c.items():
            for rate, f in by_rate.items():
                m, h = f["position_move"], f["position_hold"]
                cells = [
                    f"{m['following_error_max_turn']:.2g}",
                    f"{m['settling_s']:.3g}",
                    f"{m['overshoot_turn']:.2g}",
                    f"{m['final_error_turn']:.2g}",
                    f"{h['deviation_peak_mrad']:.3g}",
                    f"{h['recovery_s']:.3g}",
                ]
                print(f"| {loop} | {c} | {float(rate) / 1e3:g} kHz | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
