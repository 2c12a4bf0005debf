"""Time one period of the simulated motor: ``MotorBench.sample()`` plus ``MotorBench.step()``.

Run ``.venv/bin/python benchmarks/plant_step.py``. The motor (Table 1) turns at about 1000 r/min
under a rotating voltage with rated-ish current, sensors at their defaults (noise and 12-bit
quantisation on), dead time on, so every branch of the per-period path is exercised. Prints the
median over several runs, in microseconds per period.
"""

from __future__ import annotations

import argparse
import cmath
import math
import statistics
import timeit

from drive.params import TABLE_1, InverterParams
from sim_backend.bench import MotorBench
from sim_backend.plant import PlantState

T_S = 1e-4


def measure_plant_step_us(periods: int = 20000, repeats: int = 7) -> float:
    """Median time of ``sample()`` + ``step()`` over ``repeats`` runs of ``periods``, us."""
    w_m = 1000.0 / 60.0 * 2.0 * math.pi
    w_e = TABLE_1.p * w_m
    # Steady state at i_d = 0, i_q = 5 A (eq. 1): the voltage that keeps the motor there.
    u_d = -w_e * TABLE_1.L_q * 5.0
    u_q = TABLE_1.R * 5.0 + w_e * TABLE_1.psi_f
    u_dq = complex(u_d, u_q)
    rot = cmath.exp(1j * w_e * T_S)
    tau = TABLE_1.k_t * 5.0 - TABLE_1.B * w_m
    times = []
    for _ in range(repeats):
        bench = MotorBench(
            TABLE_1,
            inverter=InverterParams(t_dead=2e-6),
            state=PlantState(0.0, 5.0, w_m, 0.0),
            seed=1,
        )
        # Precomputed voltage sequence: the benchmark times the bench, not the controller.
        u = u_dq * cmath.exp(0.5j * w_e * T_S)  # mid-period angle of the zero-order hold
        seq = []
        for _ in range(periods):
            seq.append((u.real, u.imag))
            u *= rot

        def run(bench: MotorBench = bench, seq: list[tuple[float, float]] = seq) -> None:
            sample = bench.sample
            step = bench.step
            for u_ab in seq:
                sample()
                step(u_ab, tau, T_S)

        times.append(timeit.timeit(run, number=1) / periods * 1e6)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--periods", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    us = measure_plant_step_us(args.periods, args.repeats)
    print(f"plant_step_us {us:.2f}  (MotorBench.sample + step, median of {args.repeats} runs)")


if __name__ == "__main__":
    main()
