"""Commissioning accuracy over motors x rates, in lockstep against the simulated ECU.

Each example motor, its parameters moved off the file's and with an encoder offset of its own,
at each rate; then other encoders, and with --process across processes (``drive sim`` and
``drive commission`` over udp_multicast). Markdown tables, or --json; the method and the
tables are in docs/running.md.

    .venv/bin/python benchmarks/commission_table.py --process  # the tables of docs/running.md
    .venv/bin/python benchmarks/commission_table.py --rates 2000 --motors servo_48v_7pp
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drive.commission import CommissionConfig, CommissionLimits, CommissionNode  # noqa: E402
from drive.control import EncoderParams, InverterParams, rad_s_to_rpm  # noqa: E402
from drive.files import MotorFile, load_motor_file, save_motor_file  # noqa: E402
from sim_backend.experiments import commission_simulated  # noqa: E402
from tests.udp import private_udp, udp_bus_args, wait_for  # noqa: E402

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


ENCODERS = (
    # (motor, rate Hz, counts per rev, offset rad): the other encoders of the second table.
    ("servo_48v_7pp", 2000.0, 4096, 0.3),
    ("servo_48v_7pp", 2000.0, 65536, -2.9),
    ("servo_48v_7pp", 2000.0, 1 << 20, 1.7),
    ("paper_table1", 2500.0, 4096, -2.1),
    ("paper_table1", 2500.0, 1 << 20, 3.0),
)
PROCESS = (("servo_48v_7pp", 2000.0), ("paper_table1", 1000.0))
"""(motor, rate Hz) commissioned across processes."""


def true_motor(
    name: str, t_dead: float, encoder: tuple[int, float] | None = None
) -> tuple[MotorFile, CommissionLimits]:
    scale, offset, cpr, limits = CELLS[name]
    if encoder is not None:
        cpr, offset = encoder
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


def run_cell(
    name: str,
    rate: float,
    t_dead: float,
    seed: int,
    encoder: tuple[int, float] | None = None,
) -> dict[str, object]:
    true, limits = true_motor(name, t_dead, encoder)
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
    cell["encoder"] = [true.encoder.counts_per_rev, true.encoder.offset]
    cell["true_i_max_a"] = run.truth.i_max
    cell["true_speed_max_rpm"] = rad_s_to_rpm(run.truth.w_max)
    cell["true_u_max_v"] = run.truth.u_max
    cell["seen_speed_max_rpm"] = node.stats.speed_max_rpm
    cell["limits"] = [limits.i_max, limits.speed_max_rpm, limits.u_max]
    r = node.result
    if r is None:
        cell["error"] = node.error
        return cell
    found = {"R": r.R, "L": r.L, "psi_f": r.psi_f, "J": r.J, "B": r.B}
    cell.update(judged(true, found, r.encoder_offset))
    return cell


def judged(true: MotorFile, found: dict[str, float], offset: float) -> dict[str, object]:
    """Errors of the parameters found (%) and of the offset (rad) against the truth."""
    m = true.motor
    truth = {"R": m.R, "L": m.L, "psi_f": m.psi_f, "J": m.J, "B": m.B}
    return {
        "errors_percent": {k: 100 * (found[k] / truth[k] - 1) for k in truth},
        "offset_error_rad": math.remainder(offset - true.encoder.offset, 2 * math.pi),
    }


def run_process_cell(name: str, rate: float, t_dead: float) -> dict[str, object]:
    """``drive commission`` against ``drive sim --motor TRUE.toml`` in another process."""
    true, limits = true_motor(name, t_dead)
    drive = [sys.executable, "-m", "cli.main"]
    group, port, env = private_udp()
    bus = udp_bus_args(group, port)
    with tempfile.TemporaryDirectory() as tmp:
        true_file, found_file = Path(tmp) / "TRUE.toml", Path(tmp) / "FOUND.toml"
        save_motor_file(true_file, true)
        host_opts = [
            *("--pole-pairs", str(true.motor.p), "--rate", str(rate)),
            *("--counts-per-rev", str(true.encoder.counts_per_rev)),
            *("--max-current", str(limits.i_max), "--max-speed", str(limits.speed_max_rpm)),
            *("--max-voltage", str(limits.u_max)),
        ]
        started = time.monotonic()
        sim_opts = [
            *("--duration", "600", "--lockstep-timeout", "0.5", "--rate", str(rate)),
            "--free-shaft",
        ]
        sim = subprocess.Popen(
            [*drive, "sim", *bus, "--motor", str(true_file), *sim_opts],
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            assert sim.stderr is not None
            wait_for(sim.stderr, "running", 60.0)
            host = subprocess.run(
                [*drive, "commission", *bus, *host_opts, "--out", str(found_file), "--json"],
                cwd=ROOT,
                env=env,
                capture_output=True,
                text=True,
                timeout=600,
            )
        finally:
            sim.send_signal(signal.SIGINT)
            try:
                sim.communicate(timeout=60)
            finally:
                if sim.poll() is None:
                    sim.kill()
                    sim.communicate()
        wall = time.monotonic() - started
    cell: dict[str, object] = {"motor": name, "rate_hz": rate, "wall_s": wall, "process": True}
    cell["encoder"] = [true.encoder.counts_per_rev, true.encoder.offset]
    cell["limits"] = [limits.i_max, limits.speed_max_rpm, limits.u_max]
    if host.returncode != 0:
        cell["error"] = host.stderr.strip().splitlines()[-1]
        return cell
    out = json.loads(host.stdout)
    seen = out["seen"]
    cell["seen_i_max_a"] = seen["i_max_a"]
    cell["seen_speed_max_rpm"] = seen["speed_max_rpm"]
    keys = {"R": "R_ohm", "L": "L_h", "psi_f": "psi_f_wb", "J": "J_kgm2", "B": "B_nms"}
    cell.update(judged(true, {k: out[v] for k, v in keys.items()}, out["encoder_offset_rad"]))
    return cell


def row(cell: dict[str, object]) -> str:
    lim = cell["limits"]
    assert isinstance(lim, list)
    seen = cell.get("seen_speed_max_rpm")
    if "process" in cell:
        # Across processes only the host's view is at hand (the plant is in the other one).
        extremes = (
            f"host: {cell.get('seen_i_max_a', math.nan):.2f}/{lim[0]:g} A,"
            f" {seen or math.nan:.0f}/{lim[1]:g} r/min | "
        )
    else:
        true_rpm = cell["true_speed_max_rpm"]
        assert isinstance(true_rpm, float) and isinstance(seen, float)
        extremes = (
            f"{cell['true_i_max_a']:.2f}/{lim[0]:g} A, {true_rpm:.0f}/{lim[1]:g} r/min"
            f" | {100 * (seen / true_rpm - 1):+.1f}"
        )
    enc = cell["encoder"]
    assert isinstance(enc, list)
    head = f"| {cell['motor']} | {cell['rate_hz']:.0f} | {enc[0]}, {enc[1]:+g} |"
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
    ap.add_argument("--no-encoders", action="store_true", help="leave out the encoder table")
    ap.add_argument("--process", action="store_true", help="add the cross-process table")
    args = ap.parse_args()
    cells = []
    header = (
        "| motor | rate (Hz) | encoder (counts, offset rad) | R % | L % | psi_f % | J % | B %"
        " | offset (rad) | true peak i, speed / limit | reported peak speed % | wall (s) |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    print(header)
    for name in args.motors:
        for rate in args.rates:
            cells.append(run_cell(name, rate, args.t_dead, args.seed))
            print(row(cells[-1]), flush=True)
    if not args.no_encoders:
        print(f"\n{header}")
        for name, rate, cpr, offset in ENCODERS:
            cells.append(run_cell(name, rate, args.t_dead, args.seed, (cpr, offset)))
            print(row(cells[-1]), flush=True)
    if args.process:
        print(f"\n{header}")
        for name, rate in PROCESS:
            cells.append(run_process_cell(name, rate, args.t_dead))
            print(row(cells[-1]), flush=True)
    if args.json:
        print(json.dumps(cells, indent=2))


if __name__ == "__main__":
    main()
