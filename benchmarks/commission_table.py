"""Commissioning accuracy over motors x rates, in lockstep against the simulated ECU.

Each example motor (examples/motors/) is commissioned with its parameters moved off the file's
(so that identification is not the file read back) and an encoder offset of its own, at each
control rate. Prints a Markdown table (errors in %, offset error in rad, the true extremes
against the limits, wall time) and, with --json, one object per cell.

    .venv/bin/python benchmarks/commission_table.py            # the README's table
    .venv/bin/python benchmarks/commission_table.py --rates 2000 --motors servo_48v_7pp
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drive.commission import CommissionConfig, CommissionLimits, CommissionNode  # noqa: E402
from drive.motor_file import MotorFile, load_motor_file  # noqa: E402
from drive.params import EncoderParams, InverterParams, rad_s_to_rpm  # noqa: E402
from sim_backend.commission_run import commission_simulated  # noqa: E402

MOTORS = ROOT / "examples" / "motors"
RATES = (1000.0, 2000.0, 2500.0, 4000.0, 10000.0)

CELLS = {
    # motor file: (scale R, L, psi_f, J, B; encoder offset rad; counts per rev; limits)
    "paper_table1": (
        dict(R=1.3, L=0.7, psi_f=0.85, J=1.5, B=0.8),
        1.1,
        16384,
        CommissionLimits(i_max=5.0, speed_max_rpm=1000.0, u_max=150.0),
    ),
    "servo_48v_7pp": (
        dict(R=0.8, L=1.25, psi_f=1.1, J=0.8, B=1.3),
        -2.1,
        8192,
        CommissionLimits(i_max=12.0, speed_max_rpm=1000.0, u_max=150.0),
    ),
    "outrunner_24v_14pp": (
        dict(R=1.2, L=1.3, psi_f=0.9, J=1.4, B=0.8),
        2.5,
        4096,
        CommissionLimits(i_max=10.0, speed_max_rpm=600.0, u_max=150.0),
    ),
    "industrial_600v_2pp": (
        dict(R=0.85, L=1.2, psi_f=1.1, J=0.7, B=1.2),
        -0.7,
        1 << 20,
        CommissionLimits(i_max=5.0, speed_max_rpm=1000.0, u_max=150.0),
    ),
}


def true_motor(name: str, t_dead: float) -> tuple[MotorFile, CommissionLimits]:
    scale, offset, cpr, limits = CELLS[name]
    mf = load_motor_file(MOTORS / f"{name}.toml")
    inverter = InverterParams(u_dc=mf.inverter.u_dc, t_dead=t_dead)
    return (
        replace(
            mf,
            motor=mf.motor.scaled(**scale),
            encoder=EncoderParams(counts_per_rev=cpr, offset=offset),
            inverter=inverter,
        ),
        limits,
    )


def run_cell(name: str, rate: float, t_dead: float, seed: int) -> dict[str, object]:
    true, limits = true_motor(name, t_dead)
    cfg = CommissionConfig(
        pole_pairs=true.motor.p,
        counts_per_rev=true.encoder.counts_per_rev,
        limits=limits,
        T_s=1.0 / rate,
    )
    node = CommissionNode(cfg)
    started = time.monotonic()
    run = commission_simulated(node, true, seed=seed)
    wall = time.monotonic() - started
    cell: dict[str, object] = {"motor": name, "rate_hz": rate, "wall_s": wall}
    cell["true_i_max_a"] = run.truth.i_max
    cell["true_speed_max_rpm"] = rad_s_to_rpm(run.truth.w_max)
    cell["true_u_max_v"] = run.truth.u_max
    cell["seen_speed_max_rpm"] = node.stats.speed_max_rpm
    cell["limits"] = [limits.i_max, limits.speed_max_rpm, limits.u_max]
    r = node.result
    if r is None:
        cell["error"] = node.error
        return cell
    m = true.motor
    cell["errors_percent"] = {
        "R": 100 * (r.R / m.R - 1),
        "L": 100 * (r.L / m.L - 1),
        "psi_f": 100 * (r.psi_f / m.psi_f - 1),
        "J": 100 * (r.J / m.J - 1),
        "B": 100 * (r.B / m.B - 1),
    }
    cell["offset_error_rad"] = math.remainder(r.encoder_offset - true.encoder.offset, 2 * math.pi)
    return cell


def row(cell: dict[str, object]) -> str:
    lim = cell["limits"]
    assert isinstance(lim, list)
    true_rpm = cell["true_speed_max_rpm"]
    assert isinstance(true_rpm, float)
    seen = cell["seen_speed_max_rpm"]
    assert isinstance(seen, float)
    extremes = (
        f"{cell['true_i_max_a']:.2f}/{lim[0]:g} A, {true_rpm:.0f}/{lim[1]:g} r/min"
        f" | {100 * (seen / true_rpm - 1):+.1f}"
    )
    head = f"| {cell['motor']} | {cell['rate_hz']:.0f} |"
    if "error" in cell:
        return f"{head} stopped: {cell['error']} | | | | | | {extremes} | {cell['wall_s']:.1f} |"
    e = cell["errors_percent"]
    assert isinstance(e, dict)
    errs = " | ".join(f"{e[k]:+.2f}" for k in ("R", "L", "psi_f", "J", "B"))
    return f"{head} {errs} | {cell['offset_error_rad']:+.4f} | {extremes} | {cell['wall_s']:.1f} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motors", nargs="*", default=list(CELLS))
    ap.add_argument("--rates", nargs="*", type=float, default=list(RATES))
    ap.add_argument("--t-dead", type=float, default=2e-6, help="inverter dead time, s")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cells = []
    print(
        "| motor | rate (Hz) | R % | L % | psi_f % | J % | B % | offset (rad)"
        " | true peak i, speed / limit | reported peak speed % | wall (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.motors:
        for rate in args.rates:
            cell = run_cell(name, rate, args.t_dead, args.seed)
            cells.append(cell)
            print(row(cell), flush=True)
    if args.json:
        print(json.dumps(cells, indent=2))


if __name__ == "__main__":
    main()
