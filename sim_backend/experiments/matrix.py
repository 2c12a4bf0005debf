"""The matrix benchmark: every motor file x every control rate x every preset, over the bus.

One cell is a load step scaled to the motor, run through the whole stack in lockstep with the
ECU's supervision sized for the motor file; a rate the rules refuse is a cell with the one-line
reason. The cell's design and what is reported are in docs/measurements.md ("Any motor, any
rate: the matrix").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from drive.control import (
    ControllerConfig,
    CurrentLimits,
    RatedLimits,
    TuningError,
    resolve,
    rpm_to_rad_s,
)
from drive.files import MotorFile, Profile, load_motor_file
from sim_backend.ecu import EcuConfig
from sim_backend.experiments.bus_run import run_lockstep
from sim_backend.experiments.closed_loop import BenchConfig
from sim_backend.experiments.metrics import hf_rms
from sim_backend.experiments.scenarios import MetricKind, Scenario

RATES_HZ = (10_000.0, 4000.0, 2000.0, 1000.0)
"""The control rates of the matrix: the paper's, CAN FD's and classic CAN's."""
T_ON, T_OFF, DURATION = 0.3, 0.8, 1.3
"""Load on and off, and the run's length, s."""
RAMP_S = 0.1
"""The run starts at standstill and ramps to the speed in this time, s."""
SPEED_SHARE = 0.1
"""Reference speed over the motor's top speed."""
LOAD_SHARE = 0.25
"""Load torque over the peak torque k_t i_max."""
LOAD_STOP_S = 1.0 / 60.0
"""The load is at most the torque that would stop the rotor from the reference speed in this
time, s: a quarter of the peak torque would stop a light rotor (J = 1e-5) in 1.4 ms."""
DEFAULT_LIMITS = RatedLimits(i_max=20.0, speed_max_rpm=3000.0)
"""Ratings assumed for a motor file without a [limits] table (Table 1's)."""


@dataclass(frozen=True)
class Cell:
    """One run of the matrix (or its refusal)."""

    motor: str
    rate_hz: float
    preset: str
    refused: str | None
    faults: tuple[str, ...] = ()
    stable: bool = False
    speed_error_rpm: float = math.nan
    dip_true_rpm: float = math.nan
    recovery_true_s: float = math.nan
    uq_hf_rms_v: float = math.nan
    iq_hf_rms_a: float = math.nan

    def json(self) -> dict[str, Any]:
        """The cell as JSON-ready values."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["faults"] = list(self.faults)
        return out


def matrix_scenario(mf: MotorFile) -> Scenario:
    """The load step of a motor: a tenth of its top speed, a quarter of its peak torque."""
    lim = mf.limits or DEFAULT_LIMITS
    speed = SPEED_SHARE * lim.speed_max_rpm
    tau = min(
        LOAD_SHARE * mf.motor.k_t * lim.i_max,
        mf.motor.J * rpm_to_rad_s(speed) / LOAD_STOP_S,
    )
    return Scenario(
        name="matrix_load_step",
        description=f"{tau:.3g} N m on and off at {speed:g} r/min",
        duration=DURATION,
        speed_ref_rpm=Profile.ramp(0.0, RAMP_S, 0.0, speed),
        tau_load=Profile.steps([(0.0, 0.0), (T_ON, tau), (T_OFF, 0.0)]),
        kind=MetricKind.LOAD_STEP,
        events=(T_ON, T_OFF),
    )


def run_cell(name: str, mf: MotorFile, rate_hz: float, preset: str, cfg: ControllerConfig) -> Cell:
    """One cell: refused by the rules, or run over the bus and judged."""
    T_s = 1.0 / rate_hz
    lim = mf.limits or DEFAULT_LIMITS
    cfg = replace(cfg, limits=CurrentLimits(i_q_max=lim.i_max))
    try:
        resolve(cfg, mf.motor, mf.encoder, T_s)
    except TuningError as exc:
        return Cell(name, rate_hz, preset, refused=str(exc))
    sc = matrix_scenario(mf)
    bench = BenchConfig(T_s=T_s, inverter=mf.inverter, encoder=mf.encoder)
    ecu = EcuConfig.sized_for(mf.inverter, lim, hold_speed_while_disabled=True)
    res = run_lockstep(sc, cfg, mf.motor, bench, ecu_config=ecu)
    tr = res.trace
    faults = tuple(res.host.faults) + (() if res.ecu_fault == "NONE" else (res.ecu_fault,))
    m = sc.evaluate(tr)
    ref = sc.speed_ref_rpm.value(T_ON)
    quiet = (tr.t >= T_ON - 0.05) & (tr.t < T_ON)
    loaded = (tr.t >= T_OFF - 0.05) & (tr.t < T_OFF)
    true = tr.true_speed_rpm if tr.true_speed_rpm is not None else tr["speed_rpm"]
    ok = len(tr) > 0 and bool(np.all(np.isfinite(true)))
    err = _mean_error(true, quiet, ref) if ok else math.nan
    err_loaded = _mean_error(true, loaded, ref) if ok else math.nan
    band = max(2.0, 0.01 * ref)
    stable = (
        not faults
        and ok
        and abs(err) < band
        and abs(err_loaded) < band
        and math.isfinite(m.get("recovery_true_s", math.nan))
    )
    return Cell(
        name,
        rate_hz,
        preset,
        refused=None,
        faults=faults,
        stable=stable,
        speed_error_rpm=err,
        dip_true_rpm=float(m.get("dip_true_rpm", math.nan)),
        recovery_true_s=float(m.get("recovery_true_s", math.nan)),
        uq_hf_rms_v=_hf_rms_over(tr["u_q"], quiet, T_s),
        iq_hf_rms_a=_hf_rms_over(tr["i_q"], quiet, T_s),
    )


def _mean_error(speed_rpm: np.ndarray, window: np.ndarray, ref_rpm: float) -> float:
    """Mean speed over a window (a mask of the trace) less the reference, r/min; NaN for an
    empty window."""
    return float(np.mean(speed_rpm[window]) - ref_rpm) if window.any() else math.nan


def _hf_rms_over(x: np.ndarray, window: np.ndarray, T_s: float) -> float:
    """``hf_rms`` of a signal over a window (a mask of the trace); NaN for an empty window."""
    return hf_rms(x[window], T_s) if window.any() else math.nan


def run_matrix(
    motor_files: Iterable[Path],
    presets: dict[str, ControllerConfig],
    rates_hz: Iterable[float] = RATES_HZ,
    progress: Callable[[Cell], None] | None = None,
) -> list[Cell]:
    """Every motor file x rate x preset, in that order."""
    cells = []
    for path in motor_files:
        mf = load_motor_file(path)
        for rate in rates_hz:
            for preset, cfg in presets.items():
                cell = run_cell(path.stem, mf, rate, preset, cfg)
                cells.append(cell)
                if progress is not None:
                    progress(cell)
    return cells
