"""The host's R and psi_f tracker against plants whose R and psi_f differ from the model.

Judged on the plant's true parameters (the model's times ``PlantRatios``), on three motors at
10 and 2 kHz; the excitation conditions freeze each estimate; off by default, nothing changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from drive.control import (
    T_DEAD_DEFAULT,
    TABLE_1,
    TABLE_1_LIMITS,
    ControllerConfig,
    EncoderParams,
    InverterParams,
    ThermalLimits,
    ThermalTracker,
    ThermalTracking,
    preset,
)
from drive.control.tuning import CurrentLimits
from drive.files import MotorFile, Profile, load_motor_file
from drive.host import Trace
from drive.host.trace import THERMAL_COLUMNS
from sim_backend.experiments.closed_loop import BenchConfig, run_in_process
from sim_backend.experiments.scenarios import MetricKind, PlantRatios, Scenario
from sim_backend.experiments.thermal_bench import HEAT_LOAD_SHARE, HEAT_RISE_K, Rig, _network

MOTORS_DIR = Path(__file__).resolve().parent.parent / "examples" / "motors"
MISMATCH = PlantRatios(R=1.5, psi_f=0.9)
"""The plant's R 1.5 times the model's (a winding about 127 K above the reference), its psi_f
0.9 times (a magnet about 100 K above it)."""
RUN_S = 1.5
RIG = Rig(
    TABLE_1,
    TABLE_1_LIMITS,
    InverterParams(t_dead=T_DEAD_DEFAULT),
    EncoderParams(),
    preset("improved"),
    observe=False,
)
"""Table 1's motor and ratings, the bench's inverter, the improved scheme (the bench's rig),
the temperatures from the tracked R and psi_f alone (tests/test_thermal_motors.py has the
thermal-model observer's)."""
JUDGED_AFTER_S = 1.0
"""The estimates are judged over the last 0.5 s: twice their memory after the load is on."""


@dataclass(frozen=True)
class Cell:
    """A motor at a rate, its speed as a share of its top speed, and the bounds it meets."""

    motor: str
    rate: int
    speed_share: float
    r_max_percent: float
    psi_max_percent: float

    @property
    def mf(self) -> MotorFile:
        return load_motor_file(MOTORS_DIR / f"{self.motor}.toml")


CELLS = [
    Cell("paper_table1", 10_000, 0.5, 3.0, 1.5),
    Cell("paper_table1", 2_000, 0.5, 3.0, 1.5),
    Cell("servo_48v_7pp", 10_000, 0.5, 3.0, 1.5),
    # At 2 kHz the servo turns 0.22 rad electrical a period at a fifth of its top speed, and
    # its back-EMF there is 4 V: the period-mean model of the voltage misses 0.15 V of it.
    Cell("servo_48v_7pp", 2_000, 0.2, 3.0, 5.0),
    Cell("industrial_600v_2pp", 10_000, 0.5, 3.0, 1.5),
    Cell("industrial_600v_2pp", 2_000, 0.5, 3.0, 1.5),
]


def config_of(mf: MotorFile, tracking: ThermalTracking | None) -> ControllerConfig:
    assert mf.limits is not None
    return replace(
        preset("improved"), limits=CurrentLimits(i_q_max=mf.limits.i_max), thermal=tracking
    )


def loaded_run(
    mf: MotorFile,
    rate: int,
    speed_share: float,
    tracking: ThermalTracking | None,
    plant: PlantRatios = MISMATCH,
) -> Trace:
    """A ramp to the speed in 0.2 s, then half the rated torque from 0.2 to 0.3 s on."""
    assert mf.limits is not None
    rated_nm = mf.motor.k_t * mf.limits.rated_current
    sc = Scenario(
        name="tracker",
        description="R 1.5x, psi_f 0.9x, half rated torque",
        duration=RUN_S,
        speed_ref_rpm=Profile.ramp(0.0, 0.2, 0.0, speed_share * mf.limits.speed_max_rpm),
        tau_load=Profile.ramp(0.2, 0.3, 0.0, 0.5 * rated_nm),
        kind=MetricKind.SPEED_STEP,
        plant=plant,
        events=(0.2,),
    )
    bench = BenchConfig(T_s=1.0 / rate, inverter=mf.inverter, encoder=mf.encoder)
    return run_in_process(sc, config_of(mf, tracking), mf.motor, bench)


@pytest.mark.parametrize("cell", CELLS, ids=lambda c: f"{c.motor}-{c.rate // 1000}k")
def test_the_tracker_finds_the_plants_true_r_and_psi_f(cell: Cell) -> None:
    mf = cell.mf
    trace = loaded_run(mf, cell.rate, cell.speed_share, ThermalTracking(derate=False))
    th = trace.thermal
    assert th is not None
    judged = trace.t >= JUDGED_AFTER_S
    true = MISMATCH.apply(mf.motor)
    r_error = 100.0 * np.max(np.abs(th.R[judged] / true.R - 1.0))
    psi_error = 100.0 * np.max(np.abs(th.psi_f[judged] / true.psi_f - 1.0))
    assert r_error < cell.r_max_percent
    assert psi_error < cell.psi_max_percent
    # The temperatures are those of the estimates, referred to the model's R and psi_f.
    limits = ThermalLimits()
    k = -1
    assert th.t_winding_c[k] == pytest.approx(limits.winding_c(th.R[k], mf.motor.R))
    assert th.t_magnet_c[k] == pytest.approx(limits.magnet_c(th.psi_f[k], mf.motor.psi_f))
    # No derating asked for: the limit stays whole though the winding reads above 120 C.
    assert th.t_winding_c[k] > limits.t_warning_c
    assert np.all(th.share == 1.0)


def test_off_by_default_the_trace_has_no_thermal_columns() -> None:
    mf = load_motor_file(MOTORS_DIR / "paper_table1.toml")
    assert ControllerConfig().thermal is None
    trace = loaded_run(mf, 10_000, 0.5, None)
    assert trace.thermal is None
    assert not set(THERMAL_COLUMNS) & set(trace.columns())


def test_with_tracking_the_columns_come_last() -> None:
    mf = load_motor_file(MOTORS_DIR / "paper_table1.toml")
    plain = list(loaded_run(mf, 2_000, 0.5, None, PlantRatios()).columns())
    tracked = list(loaded_run(mf, 2_000, 0.5, ThermalTracking(), PlantRatios()).columns())
    assert tracked == plain + list(THERMAL_COLUMNS)


T_S = 1e-4
BLOCK_PERIODS = 10


def feed(
    tracker: ThermalTracker, seconds: float, i_q: float, w_e: float, R: float, psi_f: float
) -> None:
    """Steady state of a motor with ``R``, ``psi_f`` (the model's inductances), the currents
    following the reference and its injection at once, the voltage applied one period late."""
    m = TABLE_1
    theta = 0.0
    for _ in range(round(seconds / T_S)):
        i_d = tracker.injection(0.0, i_q)
        u_d = R * i_d - w_e * m.L_q * i_q
        u_q = R * i_q + w_e * (m.L_d * i_d + psi_f)
        tracker.update(i_d, i_q, theta, u_d, u_q)
        theta = (theta + w_e * T_S) % (2.0 * math.pi)


def test_each_estimate_freezes_without_its_excitation() -> None:
    tracker = ThermalTracker(TABLE_1, ThermalTracking(), T_S, 540.0, 0, 20.0)
    R, psi = 1.5 * TABLE_1.R, 0.9 * TABLE_1.psi_f
    # At standstill with current: R is found, psi_f stands.
    feed(tracker, 1.0, 10.0, 0.0, R, psi)
    assert pytest.approx(R, rel=1e-3) == tracker.R
    assert tracker.psi_f == TABLE_1.psi_f
    assert tracker.t_winding_c == ThermalLimits().winding_c(tracker.R, TABLE_1.R)
    # Below the current threshold (no injection either), at speed: R stands, psi_f is found.
    r_before = tracker.R
    feed(tracker, 1.0, 1.0, 600.0, 1.2 * TABLE_1.R, psi)
    assert r_before == tracker.R
    # psi_f takes the resistance's error: (R_plant - R_hat) i_q / w_e.
    assert tracker.psi_f == pytest.approx(psi + (1.2 * TABLE_1.R - r_before) / 600.0, rel=2e-3)
    # Both excited: both follow a change.
    feed(tracker, 5.0, 10.0, 600.0, 1.2 * TABLE_1.R, 0.95 * TABLE_1.psi_f)
    assert pytest.approx(1.2 * TABLE_1.R, rel=2e-3) == tracker.R
    assert tracker.psi_f == pytest.approx(0.95 * TABLE_1.psi_f, rel=2e-3)


def test_the_injection_is_a_binary_sequence_above_the_current_threshold() -> None:
    tracking = ThermalTracking()
    tracker = ThermalTracker(TABLE_1, tracking, T_S, 540.0, 0, 20.0)
    amplitude = tracking.tuning.injection_share * 20.0
    assert tracker.injection(0.0, 1.0) == 0.0
    chip = round(tracking.tuning.injection_chip / T_S)
    chips = []
    for _ in range(400):
        values = set()
        for _ in range(chip):
            values.add(tracker.injection(0.0, 10.0))
            tracker.update(0.0, 10.0, 0.0, 0.0, 0.0)
        assert len(values) == 1  # held over a chip
        chips.append(values.pop())
    assert set(chips) == {amplitude, -amplitude}
    # Balanced, and no period of up to 40 chips (a square wave's would be 2).
    assert abs(np.mean(chips)) < 0.1 * amplitude
    x = np.array(chips[:360])
    assert all(not np.array_equal(x[: 360 - p], x[p:]) for p in range(1, 41))


HEATING_S = 5.0
"""The heated run: the winding heats by 80 K in 5 s (time constants shortened for the test),
16 K/s, which the estimates' 0.5 s memory lags by about 8 K."""


@pytest.mark.parametrize(
    ("rate", "r_max_percent", "t_max_k"), [(10_000, 4.5, 12.0), (2_000, 8.0, 25.0)]
)
def test_against_a_heating_plant_the_estimates_follow_its_true_temperature(
    rate: int, r_max_percent: float, t_max_k: float
) -> None:
    load = HEAT_LOAD_SHARE * RIG.rated_nm
    net = _network(RIG.thermal, RIG.motor.R, RIG.current(load), HEAT_RISE_K, HEATING_S)
    sc = RIG.scenario("heating", "the winding heats by 80 K", HEATING_S, load, PlantRatios())
    run = RIG.run(sc, net, rate, derate=False)
    n = len(run.trace.t)
    true = run.bench.true_thermal(np.arange(run.bench.k - n, run.bench.k))
    est = run.trace.thermal
    assert est is not None
    late = run.trace.t >= 2.0
    assert true.t_winding_c[-1] - true.t_winding_c[0] > 70.0  # it did heat
    assert np.max(np.abs(est.R[late] / true.R[late] - 1.0)) < r_max_percent / 100.0
    assert np.max(np.abs(est.t_winding_c[late] - true.t_winding_c[late])) < t_max_k
