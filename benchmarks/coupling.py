"""The coupling rule measured: the matrix cell of one motor over the control rate, rule off.

For each rate the damping ratio the rule-based current loop gives the motor's
electromechanical mode (``drive.control.rules.coupling_damping``) and, with the coupling rule
switched off (every other rule kept), the matrix cell of each rule-based preset over the bus in
lockstep (``sim_backend.experiments.matrix.run_cell``: stable, speed error, load dip and recovery
of the true shaft speed). The rule refuses the rates whose damping is below ``COUPLING_DAMPING``.

    .venv/bin/python benchmarks/coupling.py                 # the 24 V outrunner, markdown
    .venv/bin/python benchmarks/coupling.py --motor examples/motors/servo_48v_7pp.toml --json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drive.control import PRESETS, rules
from drive.files import load_motor_file
from sim_backend.experiments import Cell, run_cell

ROOT = Path(__file__).resolve().parents[1]
RATES_HZ = (2000.0, 3000.0, 4000.0, 5000.0, 6000.0, 7000.0, 8000.0, 10_000.0)
PRESET_NAMES = ("baseline", "improved")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motor", type=Path, default=ROOT / "examples/motors/outrunner_24v_14pp.toml")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    mf = load_motor_file(args.motor)
    floor = rules.COUPLING_DAMPING
    rules.COUPLING_DAMPING = 0.0  # the rule off: run what it would refuse
    rows: list[tuple[float, float, dict[str, Cell]]] = []  # rate, damping, cell of each preset
    for rate in RATES_HZ:
        zeta = rules.coupling_damping(mf.motor, 1.0 / rate, rules.CURRENT_PER_RATE * rate)
        cells = {n: run_cell(args.motor.stem, mf, rate, n, PRESETS[n]) for n in PRESET_NAMES}
        rows.append((rate, zeta, cells))
    if args.json:
        out = [
            {
                "rate_hz": rate,
                "damping": zeta,
                "refused": zeta < floor,
                **{n: c.json() for n, c in cells.items()},
            }
            for rate, zeta, cells in rows
        ]
        print(json.dumps(out, indent=2))
        return
    print(f"{args.motor.stem}: rule-based current loop, coupling rule off (floor {floor:g})\n")
    head = " | ".join(f"{n}: stable, error, dip, recovery" for n in PRESET_NAMES)
    print(f"| rate | damping | refused | {head} |")
    print("|---|---|---|" + "---|" * len(PRESET_NAMES))
    for rate, zeta, cells in rows:
        text = [
            f"{'yes' if c.stable else 'NO'}, {c.speed_error_rpm:.2f} r/min, "
            f"{c.dip_true_rpm:.1f} r/min, {c.recovery_true_s:.3f} s"
            for c in cells.values()
        ]
        print(
            f"| {rate / 1e3:g} kHz | {zeta:.2f} | "
            f"{'yes' if zeta < floor else 'no'} | " + " | ".join(text) + " |"
        )


if __name__ == "__main__":
    main()
