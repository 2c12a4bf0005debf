"""Harnesses that run the simulated devices against the host: closed-loop and bus runs, the
paper's scenarios and their metrics, sweeps, the rate matrix, commissioning and conformance
against the simulator, and the loop benchmark (``perf``, ``echo``).
"""

from sim_backend.experiments.bus_run import (
    BusRunResult,
    StackNodes,
    make_nodes,
    run_axes,
    run_lockstep,
    run_nodes,
)
from sim_backend.experiments.closed_loop import BenchConfig, make_bench, run_in_process
from sim_backend.experiments.commission_run import TruthRecorder, commission_simulated
from sim_backend.experiments.conformance_run import run_conformance
from sim_backend.experiments.embedded import EmbeddedDrive, embedded_drive, idle_scenario
from sim_backend.experiments.matrix import RATES_HZ, Cell, matrix_scenario, run_cell, run_matrix
from sim_backend.experiments.metrics import BAND_RPM, hf_rms
from sim_backend.experiments.paper import ExperimentResult, motor_json, run_experiments
from sim_backend.experiments.scenarios import (
    DURATION,
    PAPER_SCENARIOS,
    SPEED_RPM,
    MetricKind,
    PlantRatios,
    Scenario,
    TorqueStep,
    find_scenario,
    position_move_of,
    position_move_scenario,
    torque_step_scenario,
)
from sim_backend.experiments.sweep import (
    DASK_MISSING,
    METRIC_KEYS,
    RATIO_NAMES,
    DaskMissingError,
    Grid,
    GridError,
    PointResult,
    Sweep,
    dask_client,
    default_workers,
    parse_axis,
    require_dask,
    resolve_scenario,
    run_on_client,
    run_point,
    run_serial,
)

__all__ = [
    "BAND_RPM",
    "DASK_MISSING",
    "DURATION",
    "METRIC_KEYS",
    "PAPER_SCENARIOS",
    "RATES_HZ",
    "RATIO_NAMES",
    "SPEED_RPM",
    "BenchConfig",
    "BusRunResult",
    "Cell",
    "DaskMissingError",
    "EmbeddedDrive",
    "ExperimentResult",
    "Grid",
    "GridError",
    "MetricKind",
    "PlantRatios",
    "PointResult",
    "Scenario",
    "StackNodes",
    "Sweep",
    "TorqueStep",
    "TruthRecorder",
    "commission_simulated",
    "dask_client",
    "default_workers",
    "embedded_drive",
    "find_scenario",
    "hf_rms",
    "idle_scenario",
    "make_bench",
    "make_nodes",
    "matrix_scenario",
    "motor_json",
    "parse_axis",
    "position_move_of",
    "position_move_scenario",
    "require_dask",
    "resolve_scenario",
    "run_axes",
    "run_cell",
    "run_conformance",
    "run_experiments",
    "run_in_process",
    "run_lockstep",
    "run_matrix",
    "run_nodes",
    "run_on_client",
    "run_point",
    "run_serial",
    "torque_step_scenario",
]
