"""Field weakening and dead-time compensation, measured (a benchmark, not a test).

Table 1's motor at 10 kHz, seed 0: a ramp to 1.3x the base speed over the whole stack with
every preset, and the i_d peak-to-peak with and without dead time and its compensation, in
process. The setting and the figures: docs/measurements.md ("Drive limits").

    .venv/bin/python benchmarks/drive_limits.py
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drive.control import (
    PRESETS,
    DriveController,
    InverterParams,
    MotorParams,
    RatedLimits,
    rad_s_to_rpm,
)
from drive.files import Profile
from sim_backend.ecu import EcuConfig
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, run_in_process, run_lockstep

MOTOR = MotorParams()


def base_speed_rpm(m: MotorParams, u_dc: float, tau: float) -> float:
    """Highest speed at which i_d = 0 carries tau within u_dc / sqrt 3 (steady state)."""

    def excess(w_m: float) -> float:
        w_e = m.p * w_m
        i_q = (tau + m.B * w_m) / m.k_t
        return math.hypot(w_e * m.L_q * i_q, m.R * i_q + w_e * m.psi_f) - u_dc / math.sqrt(3)

    return rad_s_to_rpm(brentq(excess, 1.0, 5000.0))


def field_weakening() -> None:
    bench = BenchConfig()
    base = base_speed_rpm(MOTOR, bench.inverter.u_dc, 5.0)
    target = 1.3 * base
    print(f"base speed at 5 N m: {base:.1f} r/min; target {target:.1f} r/min")
    sc = replace(
        PAPER_SCENARIOS["nominal_1000"],
        speed_ref_rpm=Profile.ramp(0.05, 0.35, 3000.0, target),
        duration=0.7,
    )
    ecu = EcuConfig.sized_for(
        bench.inverter, RatedLimits(20.0, 5000.0), hold_speed_while_disabled=True
    )
    for name, cfg in PRESETS.items():
        r = run_lockstep(sc, cfg, MOTOR, bench, ecu_config=ecu)
        tr = r.trace
        tail = tr.t > 0.55
        true_rpm = tr.with_true_speed()["speed_rpm"]  # a lockstep run records the shaft's
        speed = float(np.mean(true_rpm[tail])) if tail.any() else math.nan
        i_d = float(np.mean(tr["i_d"][tail])) if tail.any() else math.nan
        i_abs = float(np.max(np.hypot(tr["i_d"], tr["i_q"])))
        print(
            f"{name:15s} fault {r.ecu_fault:10s} speed {speed:7.1f} r/min "
            f"i_d {i_d:6.2f} A max|i| {i_abs:5.2f} A"
        )


def dead_time() -> None:
    without = DriveController.__init__

    def uncompensated(self: DriveController, *args: object, **kw: object) -> None:
        without(self, *args, **kw)  # type: ignore[arg-type]
        self._dead_time = 0.0

    cases = [("none", 0.0, True), ("1.5us", 1.5e-6, True), ("2us", 2e-6, True)]
    cases.append(("2us-uncompensated", 2e-6, False))
    for name, cfg in PRESETS.items():
        cells = []
        for label, t_dead, compensated in cases:
            DriveController.__init__ = without if compensated else uncompensated  # type: ignore[method-assign]
            pp = []
            for s in ("load_step_200", "nominal_1000"):
                sc = PAPER_SCENARIOS[s]
                bench = BenchConfig(inverter=InverterParams(t_dead=t_dead))
                pp.append(sc.evaluate(run_in_process(sc, cfg, MOTOR, bench))["id_pp_a"])
            cells.append(f"{label} {pp[0]:.3f}/{pp[1]:.3f}")
        DriveController.__init__ = without  # type: ignore[method-assign]
        print(
            f"{name:15s} i_d pp (200 r/min load change / 1000 r/min 5 N m), A: " + ", ".join(cells)
        )


if __name__ == "__main__":
    field_weakening()
    dead_time()
