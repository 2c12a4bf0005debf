"""The no-limit-cycle grid: no-load holds on the switched inverter over L, u_dc and dead time.

For each motor (the 45 uH outrunner of ``limit_cycle_lowl`` and the same at 20 uH, R scaled
with L), DC link (24, 48 V) and dead time (1, 2 us), both rule-based presets hold 0 and 200 r/min
with no load at 10 kHz (``sim_backend.experiments.limit_cycle_cells``): the true speed's
peak-to-peak and the largest line of the true current (docs/control.md, "Dead-time
compensation"). With ``--band A`` the compensation's band is fixed instead of the rule's.

    .venv/bin/python benchmarks/limit_cycles.py              # markdown, about 25 s of CPU
    .venv/bin/python benchmarks/limit_cycles.py --band 0.1   # the old fixed band
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drive.control import PRESETS, InverterParams
from sim_backend.experiments import LOWL_MOTOR, limit_cycle_cells

INDUCTANCES_H = (45e-6, 20e-6)
U_DC_V = (24.0, 48.0)
T_DEAD_S = (1e-6, 2e-6)
SPEED_PP_MAX_RPM = 5.0
LINE_MAX_A = 0.1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--band", type=float, default=None, help="fixed dead-time band, A")
    args = ap.parse_args()
    configs = {}
    for name in ("baseline", "improved"):
        cfg = PRESETS[name]
        configs[name] = replace(cfg, current=replace(cfg.current, dead_time_band=args.band))
    print("| L | u_dc | t_dead | controller | speed | speed p-p true | largest line | at | ok |")
    print("|---|---|---|---|---|---|---|---|---|")
    for L in INDUCTANCES_H:
        motor = replace(LOWL_MOTOR, R=LOWL_MOTOR.R * L / LOWL_MOTOR.L_d, L_d=L, L_q=L)
        for u_dc in U_DC_V:
            for t_dead in T_DEAD_S:
                for c in limit_cycle_cells(configs, motor, InverterParams(u_dc, t_dead)):
                    r = c.result
                    ok = (
                        r.speed_pp_true_rpm < SPEED_PP_MAX_RPM and r.current_line_max_a < LINE_MAX_A
                    )
                    verdict = "yes" if ok else "no"
                    print(
                        f"| {L * 1e6:g} uH | {u_dc:g} V | {t_dead * 1e6:g} us | {c.scheme} "
                        f"| {c.speed_rpm:g} r/min | {r.speed_pp_true_rpm:.2f} r/min "
                        f"| {r.current_line_max_a:.3f} A | {r.line_hz:.0f} Hz | {verdict} |",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
