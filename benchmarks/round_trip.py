"""The commissioning round trip's figures: each motor commissioned in lockstep against the
simulated ECU, then the paper's speed step and the motor's own load step run at 10 kHz with
the file found and with the true one, on the same plant (``tests/test_commission.py``'s
wiring and tolerances). Prints a Markdown table: each metric with the true file / the file
found, and whether the round trip's check passes.

    .venv/bin/python benchmarks/round_trip.py  # the table of docs/running.md
    .venv/bin/python benchmarks/round_trip.py --cases outrunner_2kHz_0.3us
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drive.commission import CommissionLimits  # noqa: E402
from drive.files import MotorFile, load_motor_file  # noqa: E402
from tests.test_commission import (  # noqa: E402
    CELLS,
    EXAMPLES,
    OUTRUNNER,
    OUTRUNNER_LIMITS,
    ROUND_TRIP_TOLERANCE,
    assert_round_trip,
    commission,
    motor_scenarios,
    run_scenario,
)

OWN_INVERTER = load_motor_file(EXAMPLES / "outrunner_24v_14pp.toml").inverter
CASES: dict[str, tuple[MotorFile, float, CommissionLimits]] = {
    **CELLS,
    "outrunner_14pp_2kHz_0.3us": (
        replace(OUTRUNNER, inverter=OWN_INVERTER),
        2000.0,
        OUTRUNNER_LIMITS,
    ),
    "outrunner_14pp_4kHz_0.3us": (
        replace(OUTRUNNER, inverter=OWN_INVERTER),
        4000.0,
        OUTRUNNER_LIMITS,
    ),
    "outrunner_14pp_2kHz_2us": (OUTRUNNER, 2000.0, OUTRUNNER_LIMITS),
    "outrunner_14pp_4kHz_2us": (OUTRUNNER, 4000.0, OUTRUNNER_LIMITS),
}


def fmt(x: float) -> str:
    return f"{x:.4g}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    args = ap.parse_args()
    print(
        "| case (commissioned at) | scenario | " + " | ".join(ROUND_TRIP_TOLERANCE) + " | check |"
    )
    print("|---|---|" + "---|" * (len(ROUND_TRIP_TOLERANCE) + 1))
    for name in args.cases:
        true, rate, limits = CASES[name]
        # The cells' rotor start as in their fixture; the outrunner's as in its test.
        run = commission(true, limits=limits, rate=rate, theta_m0=0.8 if name in CELLS else 0.35)
        r = run.node.result
        if r is None:
            print(f"| {name} | stopped: {run.node.error} |")
            continue
        found = r.motor_file()
        try:
            out = assert_round_trip(found, true, motor_scenarios(true))
            check = "passes"
        except AssertionError as exc:
            check = f"fails: {exc.args[0][:2] if exc.args else exc}"
            out = {
                sc.name: {
                    "true": run_scenario(sc, true, true),
                    "found": run_scenario(sc, found, true),
                }
                for sc in motor_scenarios(true)
            }
        for sc_name, d in out.items():
            cells = [
                f"{fmt(d['true'][k])} / {fmt(d['found'][k])}" if k in d["true"] else ""
                for k in ROUND_TRIP_TOLERANCE
            ]
            print(f"| {name} | {sc_name} | " + " | ".join(cells) + f" | {check} |")


if __name__ == "__main__":
    main()
