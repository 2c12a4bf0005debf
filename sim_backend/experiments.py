"""The paper's experiments for several controllers: runs, metrics, the JSON of docs/design.md."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

from drive.controller import ControllerConfig
from drive.params import MotorParams
from drive.trace import Trace
from sim_backend.closed_loop import BenchConfig, run_in_process
from sim_backend.scenarios import Scenario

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


def motor_json(motor: MotorParams) -> dict[str, float]:
    """The motor's parameters as JSON-ready values, with the derived k_t and b0."""
    out = {k: float(v) for k, v in asdict(motor).items()}
    out["k_t"] = motor.k_t
    out["b0"] = motor.b0
    return out
