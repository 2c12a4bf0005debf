"""Load rejection against noise: each scheme over its bandwidths (a benchmark, not a test).

Sweeps each scheme's bandwidths through the rules (the PI's alpha_s; ADRC's alpha_s and w0 as a
multiple of it; both with every estimator bandwidth ADRC's ESOs need) and plots, per tuning,
the load dip of the true shaft speed against the i_q_ref noise the encoder's quantisation makes.
Why, the setting and the figure: docs/measurements.md ("A fair comparison").

    .venv/bin/python benchmarks/pareto.py --plot docs/img/pareto.png [--json] [--rate HZ]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drive.control import PRESETS, Bandwidths, EncoderParams, MotorParams, TuningError, rules
from drive.files import Profile
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, hf_rms, run_in_process

MOTOR = MotorParams()
BENCH = BenchConfig()
SPEEDS = (60.0, 100.0, 150.0, 227.0, 300.0, 400.0, 500.0, 650.0)
ESO_RATIOS = (2.0, 3.0, 5.0, 8.0)


def point(preset: str, bw: Bandwidths, bench: BenchConfig = BENCH) -> dict[str, float]:
    cfg = replace(PRESETS[preset], rule=bw)
    load = replace(PAPER_SCENARIOS["load_step"], duration=0.3)
    m = load.evaluate(run_in_process(load, cfg, MOTOR, bench))
    quiet = replace(
        PAPER_SCENARIOS["nominal_1000"],
        speed_ref_rpm=Profile.constant(300.0),
        tau_load=Profile.constant(0.0),
        duration=0.15,
    )
    tr = run_in_process(quiet, cfg, MOTOR, bench)
    steady = tr.t >= 0.05
    return {
        "dip_true_rpm": float(m["dip_true_rpm"]),
        "dip_rpm": float(m["dip_rpm"]),
        "recovery_true_s": float(m["recovery_true_s"]),
        "iq_ref_rms_a": float(np.std(tr["i_q_ref"][steady])),
        "iq_rms_a": float(np.std(tr["i_q"][steady])),
        "iq_hf_rms_a": hf_rms(tr["i_q"][steady], bench.T_s),
        "iq_ref_pp_a": float(np.ptp(tr["i_q_ref"][steady])),
    }


def est(w0: float, bench: BenchConfig = BENCH) -> float | None:
    """The estimator bandwidth an ESO of w0 needs (None: the rule's suffices), rad/s."""
    rule = rules.ESTIMATOR_COUNT_BUDGET * EncoderParams().counts_per_rev / (2.0 * math.pi)
    need = w0 / rules.ESO_MAX_PER_ESTIMATOR
    return None if need <= rule else min(need, rules.ESTIMATOR_MAX_PER_RATE / bench.T_s)


def estimators(alpha_s: float, bench: BenchConfig = BENCH) -> list[float | None]:
    """The estimator bandwidths of a speed bandwidth's sweep, rad/s (None: the rule's): those
    ADRC's ESOs need at ``ESO_RATIOS``, offered to both schemes alike."""
    return list(dict.fromkeys(est(r * alpha_s, bench) for r in ESO_RATIOS))


def tunings(
    alpha_s: float, bench: BenchConfig = BENCH
) -> list[tuple[str, Bandwidths, float | None]]:
    """(preset, bandwidths, w0 / kp; None for the PI, which has no ESO) at one speed bandwidth:
    every estimator option for both schemes, ADRC's ESO at every ratio the estimator carries
    (an ESO above 0.75 of the estimator's bandwidth is refused by the rules and skipped)."""
    out: list[tuple[str, Bandwidths, float | None]] = []
    for w_b in estimators(alpha_s, bench):
        out.append(("baseline", Bandwidths(speed=alpha_s, estimator=w_b), None))
        out += [
            ("improved", Bandwidths(speed=alpha_s, eso=r * alpha_s, estimator=w_b), r)
            for r in ESO_RATIOS
        ]
    return out


def sweep(bench: BenchConfig = BENCH) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for alpha_s in SPEEDS:
        for preset, bw, ratio in tunings(alpha_s, bench):
            try:
                got = point(preset, bw, bench)
            except TuningError as exc:
                print(f"skip {preset} {bw}: {exc}", file=sys.stderr)
                continue
            rows.append(
                {
                    "preset": preset,
                    "speed": alpha_s,
                    "eso_per_kp": ratio,
                    "estimator": bw.estimator,
                    **got,
                }
            )
            print(f"{preset} {bw}: {got}", file=sys.stderr)
    return rows


NOISE = "iq_ref_rms_a"
"""The noise axis of the front."""


def front(rows: list[dict[str, Any]], preset: str) -> list[dict[str, Any]]:
    """The points of a scheme that no other point of the same scheme beats on both axes."""
    mine = [r for r in rows if r["preset"] == preset]

    def beaten(r: dict[str, Any]) -> bool:
        return any(
            o["dip_true_rpm"] <= r["dip_true_rpm"]
            and o[NOISE] <= r[NOISE]
            and (o["dip_true_rpm"], o[NOISE]) != (r["dip_true_rpm"], r[NOISE])
            for o in mine
        )

    return sorted((r for r in mine if not beaten(r)), key=lambda r: r[NOISE])


def plot(rows: list[dict[str, Any]], path: Path, rate_hz: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    styles = {
        "baseline": ("PI + deadbeat", "tab:blue", "o"),
        "improved": ("ADRC + DOB", "tab:red", "s"),
    }
    for preset, (label, color, marker) in styles.items():
        pts = [r for r in rows if r["preset"] == preset]
        ax.scatter(
            [1e3 * r[NOISE] for r in pts],
            [r["dip_true_rpm"] for r in pts],
            color=color,
            marker=marker,
            alpha=0.35,
        )
        f = front(rows, preset)
        ax.plot(
            [1e3 * r[NOISE] for r in f],
            [r["dip_true_rpm"] for r in f],
            color=color,
            marker=marker,
            label=f"{label}: Pareto front",
        )
    ax.set_xlabel("torque-current noise at 300 r/min: rms of i_q_ref about its mean (mA)")
    ax.set_xscale("log")
    ax.set_ylabel("dip of the true speed, 5 N m at 300 r/min (r/min)")
    ax.set_title(f"Load rejection against noise, Table 1, {rate_hz / 1e3:g} kHz, 16384 counts")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot", type=Path, help="write the figure to this PNG")
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    ap.add_argument("--rate", type=float, default=1.0 / BENCH.T_s, help="control rate, Hz")
    args = ap.parse_args()
    rows = sweep(BenchConfig(T_s=1.0 / args.rate))
    if args.plot:
        plot(rows, args.plot, args.rate)
        print(f"wrote {args.plot}", file=sys.stderr)
    if args.json:
        print(json.dumps({"rows": rows}, indent=1))
        return
    cols = ["scheme", "alpha_s (rad/s)", "w0 / kp", "w_b (rad/s)", "dip, true (r/min)"]
    cols += ["dip, host (r/min)"]
    cols += ["i_q_ref rms (mA)", "i_q rms (mA)", "i_q_ref pp (A)", "front"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    fronts = {id(r) for p in ("baseline", "improved") for r in front(rows, p)}
    for r in rows:
        cells = [r["preset"], f"{r['speed']:g}", f"{r['eso_per_kp'] or ''}"]
        cells.append("rule" if r["estimator"] is None else f"{r['estimator']:.0f}")
        cells += [f"{r['dip_true_rpm']:.1f}", f"{r['dip_rpm']:.1f}"]
        cells += [f"{1e3 * r[NOISE]:.1f}", f"{1e3 * r['iq_rms_a']:.1f}", f"{r['iq_ref_pp_a']:.2f}"]
        cells.append("yes" if id(r) in fronts else "")
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
