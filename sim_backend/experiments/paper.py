"""The paper's experiments for several controllers: runs, metrics, the JSON of docs/design.md."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

from drive.control import ControllerConfig, MotorParams
from drive.host import Trace
from sim_backend.experiments.closed_loop import BenchConfig, run_in_process
from sim_backend.experiments.metrics import START_S, STEADY_S, iq_ref_rms
from sim_backend.experiments.scenarios import MetricKind, Scenario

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
            metrics[sc.name][name] = {**sc.evaluate(trace), **steady_noise(sc, trace)}
            if progress is not None:
                progress(sc.name, name)
    return ExperimentResult(metrics, traces)


def steady_window(sc: Scenario) -> tuple[float, float]:
    """The scenario's steady window, s: a ripple's window, else the last ``STEADY_S`` before
    the first event (the steady state the run starts in), not before ``START_S``."""
    t0 = sc.events[0]
    if sc.kind is MetricKind.RIPPLE:
        return t0, sc.duration
    return max(START_S, t0 - STEADY_S), t0


def steady_noise(sc: Scenario, trace: Trace) -> dict[str, float]:
    """``iq_ref_rms_a``: the rms of the i_q reference about its mean over the scenario's
    steady window (``steady_window``), A; NaN where the window is empty."""
    return {"iq_ref_rms_a": iq_ref_rms(trace, *steady_window(sc))}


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
