"""Encoder-quantisation noise of every preset over speed (a benchmark, not a test).

In-process closed loop, Table 1's motor at 10 kHz, no load: per speed, the peak-to-peak i_q_ref,
the high-frequency rms of u_q and i_q and the mean speed error. The setting and the table:
docs/measurements.md ("Encoder noise").

    .venv/bin/python benchmarks/noise_sweep.py                 # markdown table
    .venv/bin/python benchmarks/noise_sweep.py --json
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drive.control import PRESETS, EncoderParams, MotorParams
from drive.files import Profile
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, hf_rms, run_in_process

T_S = 1e-4
SPEEDS_RPM = (50.0, 150.0, 300.0, 600.0, 1000.0, 2000.0, 3000.0)


def whole_count_speeds(counts: int) -> list[float]:
    """Speeds of 1, 10, 20 and 50 counts per period, r/min."""
    return [n * 60.0 / (counts * T_S) for n in (1, 10, 20, 50)]


def measure(preset: str, counts: int, speed_rpm: float) -> dict[str, float]:
    sc = replace(
        PAPER_SCENARIOS["nominal_1000"],
        speed_ref_rpm=Profile.constant(speed_rpm),
        tau_load=Profile.constant(0.0),
        duration=0.15,
    )
    bench = BenchConfig(T_s=T_S, encoder=EncoderParams(counts_per_rev=counts))
    tr = run_in_process(sc, PRESETS[preset], MotorParams(), bench)
    m = tr.t >= 0.05
    return {
        "iq_ref_pp_a": float(np.ptp(tr["i_q_ref"][m])),
        "uq_hf_rms_v": hf_rms(tr["u_q"][m], T_S),
        "iq_hf_rms_a": hf_rms(tr["i_q"][m], T_S),
        "speed_error_rpm": float(np.mean(tr["speed_rpm"][m]) - speed_rpm),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = ap.parse_args()
    by: dict[tuple[int, float, str], dict[str, float]] = {}  # (counts, r/min, preset)
    for counts in (16384, 10000):
        speeds = sorted({*SPEEDS_RPM, *whole_count_speeds(counts)})
        for speed in speeds:
            for preset in PRESETS:
                by[(counts, round(speed, 2), preset)] = measure(preset, counts, speed)
                print(f"{counts} {speed:8.2f} {preset}", file=sys.stderr)
    if args.json:
        rows = [{"counts": c, "speed_rpm": s, "preset": p, **m} for (c, s, p), m in by.items()]
        print(json.dumps({"rows": rows}, indent=1))
        return
    names = list(PRESETS)
    print("| counts | r/min | counts/period | " + " | ".join(names) + " |")
    print("|---|---|---|" + "---|" * len(names))
    for counts, speed in sorted({(c, s) for c, s, _ in by}):
        cells = []
        for p in names:
            r = by[(counts, speed, p)]
            cells.append(f"{r['iq_ref_pp_a']:.2f} A / {r['uq_hf_rms_v']:.1f} V")
        cpp = speed / 60.0 * counts * T_S
        print(f"| {counts} | {speed:g} | {cpp:.2f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
