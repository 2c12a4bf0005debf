"""The thermal-model observer against the plant's true temperatures: three motors at 10 and
2 kHz, heating runs of seconds (their thermal time constants shortened for the test), and a
winding that cools with the excitation lost."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drive.control import preset
from drive.files import MotorFile, Profile, load_motor_file
from sim_backend.experiments.closed_loop import ProbedRun
from sim_backend.experiments.scenarios import MetricKind, PlantRatios, Scenario
from sim_backend.experiments.thermal_bench import (
    HEAT_LOAD_SHARE,
    HEAT_RISE_K,
    Rig,
    ThermalBench,
    _network,
)

MOTORS_DIR = Path(__file__).resolve().parent.parent / "examples" / "motors"
MOTORS = ("paper_table1", "servo_48v_7pp", "industrial_600v_2pp")
HEATING_S = 4.0
"""The winding heats by 80 K in 4 s (20 K/s; time constants of 1.4 and 5.6 s)."""
R_TOL_PERCENT, T_TOL_K, PSI_TOL_PERCENT = 3.0, 5.0, 1.0
"""The issue's targets, on the plant's truth after 2 s (``HeatingFigures``)."""


def rig_of(name: str, observe: bool = True) -> Rig:
    mf: MotorFile = load_motor_file(MOTORS_DIR / f"{name}.toml")
    assert mf.limits is not None
    return Rig(mf.motor, mf.limits, mf.inverter, mf.encoder, preset("improved"), observe=observe)


@pytest.mark.parametrize("rate", [10_000.0, 2_000.0], ids=["10k", "2k"])
@pytest.mark.parametrize("name", MOTORS)
def test_the_observer_follows_the_true_temperatures_of_a_heating_winding(
    name: str, rate: float
) -> None:
    figures = rig_of(name).heating(ThermalBench(rate_hz=rate, heating_s=HEATING_S))
    assert figures.t_winding_rise_k == pytest.approx(HEAT_RISE_K, abs=10.0)
    assert figures.r_error_percent < R_TOL_PERCENT
    assert figures.t_winding_error_k < T_TOL_K
    assert figures.psi_f_error_percent < PSI_TOL_PERCENT


def cooling_run(rig: Rig, rate: float) -> ProbedRun:
    """0.8 of the rated torque for 3 s, then none for 3 s: the current falls below R's
    threshold (no excitation) while the winding cools."""
    load = HEAT_LOAD_SHARE * rig.rated_nm
    net = _network(rig.thermal, rig.motor.R, rig.current(load), HEAT_RISE_K, 3.0)
    sc = Scenario(
        name="cooling",
        description="heats for 3 s, then cools unloaded",
        duration=6.0,
        speed_ref_rpm=Profile.ramp(0.0, 0.5, 0.0, rig.speed_rpm),
        tau_load=Profile.steps([(0.0, 0.0), (0.5, load), (3.0, 0.0)]),
        kind=MetricKind.SPEED_STEP,
        plant=PlantRatios(),
        events=(0.5,),
    )
    return rig.run(sc, net, rate, derate=False)


def test_the_observer_carries_the_winding_as_it_cools_without_excitation() -> None:
    errors = {}
    for observe in (True, False):
        run = cooling_run(rig_of("paper_table1", observe), 10_000.0)
        n = len(run.trace.t)
        true = run.bench.true_thermal(np.arange(run.bench.k - n, run.bench.k))
        est = run.trace.thermal
        assert est is not None
        unloaded = run.trace.t >= 3.5
        assert true.t_winding_c[unloaded][-1] < true.t_winding_c[unloaded][0] - 10.0  # cooled
        errors[observe] = np.max(np.abs(est.t_winding_c[unloaded] - true.t_winding_c[unloaded]))
    # The tracker alone holds its last, hot figure; the observer cools with the network.
    assert errors[True] < T_TOL_K < errors[False]
