"""The paper's experiments for several controllers: runs, metrics, the JSON of docs/design.md."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

from drive.control import ControllerConfig, MotorParams
from drive.host import Trace
from sim_backend.experiments.closed_loop import BenchConfig, run_in_process
from sim_backend.experiments.scenarios import Scenario

Runner = Callable[[Scenario, ControllerConfig, MotorParams, BenchConfig], Trace]
"""Runs one scenario and returns the host's trace (in process, or over a bus)."""


@dataclass(frozen=True)
class ExperimentResult:
    """Metrics and traces of a set of scenarios, by scenario then controller name."""

    metrics: dict[str, dict[str, dict[str, float | bool]]]
    traces: dict[str, dict[str, Trace]]


def run_experiments(
    scenarios: Iterable[Scenario],
    controllers: dict[str, ControllerConfig],
    motor: MotorParams,
    bench: BenchConfig,
    runner: Runner = run_in_process,
    progress: Callable[[str, str], None] | None = None,
) -> ExperimentResult:
    """Run every scenario with every controller.

    Parameters
    ----------
    progress : callable or None
        Called with (scenario name, controller name) after each run.
    """
    metrics: dict[str, dict[str, dict[str, float | bool]]] = {}
    traces: dict[str, dict[str, Trace]] = {}
    for sc in scenarios:
        metrics[sc.name] = {}
        traces[sc.name] = {}
        for name, cfg in controllers.items():
            trace = runner(sc, cfg, motor, bench)
            traces[sc.name][name] = trace
            metrics[sc.name][name] = sc.evaluate(trace)
            if progress is not None:
                progress(sc.name, name)
    return ExperimentResult(metrics, traces)


def motor_json(motor: MotorParams) -> dict[str, float | int]:
    """The motor's parameters as JSON-ready values, with the derived k_t and b0, named with
    their units as ``drive commission`` names them."""
    return {
        "R_ohm": motor.R,
        "L_d_h": motor.L_d,
        "L_q_h": motor.L_q,
        "psi_f_wb": motor.psi_f,
        "pole_pairs": motor.p,
        "J_kgm2": motor.J,
        "B_nms": motor.B,
        "k_t_nm_per_a": motor.k_t,
        "b0_rad_s2_per_a": motor.b0,
    }
