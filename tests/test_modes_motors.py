"""Each mode on motors beyond Table 1, judged on the plant's true signals.

A low-inductance servo, a high-voltage industrial motor and Table 1's motor with ten times its
inertia (a coupled load, in the plant and in the model), at 10, 4 and 2 kHz, in both schemes,
in process; a few cells over the bus, where a fault would show; the rates the rules refuse
are refused. Each motor gets the same demands relative to its own ratings (``Demands``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import can
import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from drive.control import (
    ControllerConfig,
    EstimateLag,
    MotionLimits,
    SpeedEstimator,
    SpeedEstimatorTuning,
    preset,
    rad_s_to_rpm,
    rpm_to_rad_s,
)
from drive.control.controller import resolve
from drive.control.rules import TuningError
from drive.control.trajectory import plan_move
from drive.control.tuning import CurrentLimits
from drive.files import MotorFile, Profile, load_motor_file
from drive.host import Trace
from sim_backend.experiments.bus_run import run_lockstep
from sim_backend.experiments.closed_loop import BenchConfig, run_in_process
from sim_backend.experiments.metrics import TORQUE_STEADY_AFTER_S
from sim_backend.experiments.scenarios import (
    MetricKind,
    Scenario,
    TorqueStep,
    position_move_of,
    position_move_scenario,
    torque_step_scenario,
)
from tests.test_bad_input import nothing_sent, refused

MOTORS_DIR = Path(__file__).resolve().parent.parent / "examples" / "motors"
TABLE1 = load_motor_file(MOTORS_DIR / "paper_table1.toml")
MOTORS: dict[str, MotorFile] = {
    "servo_48v_7pp": load_motor_file(MOTORS_DIR / "servo_48v_7pp.toml"),
    "industrial_600v_2pp": load_motor_file(MOTORS_DIR / "industrial_600v_2pp.toml"),
    "table1_inertia_10x": replace(TABLE1, motor=TABLE1.motor.scaled(J=10.0)),
}
"""The motors, each with its [limits]: the high-inertia one is Table 1 coupled to a load of
nine times its own inertia (J 0.03 kg m^2, the model knows it)."""
RATES = (10_000, 4_000, 2_000)
SCHEMES = ("baseline", "improved")

TORQUE_ERROR_MAX = 2.0
"""Steady true-torque error of a torque step, % of rated torque (issue's target, here without
parameter mismatch)."""
SPEED_SETTLING_MAX_S = 0.05
"""Time from the end of a speed ramp until the true speed (1 ms mean) stays within the
design's +-2 r/min (``metrics.BAND_RPM``), s. The issue sets none; velocity mode feeds no
acceleration forward, so the speed loop ends a ramp lagging (23 r/min on the heavy rotor) and
closes that in 35-45 ms."""
SPEED_OVERSHOOT_MAX = 0.01
"""Overshoot of the true speed past the ramp's target, as a fraction of it."""
OVERSHOOT_MAX_TURN = 5e-4
FINAL_ERROR_MAX_TURN = 2e-4
SETTLING_MAX_S = 0.02
"""The issue's targets of a move on the true shaft angle: overshoot, final error, settling to
within 0.001 turn after the reference arrives."""


@dataclass(frozen=True)
class Demands:
    """What each mode asks of a motor, from its ratings (Table 1's bench move scaled).

    The bench's move on Table 1 (2000 of its 3000 r/min, 20,000 r/min/s, j = 20 a) accelerates
    with 30 % of k_t i_max, its peak torque; every motor gets that fraction, two thirds of its
    top speed and the same jerk ratio.
    """

    mf: MotorFile

    @property
    def peak_nm(self) -> float:
        """k_t i_max, N m: what the demands scale from."""
        assert self.mf.limits is not None
        return self.mf.motor.k_t * self.mf.limits.i_max

    @property
    def rated_nm(self) -> float:
        """k_t i_rated (i_max where the file states no rating), N m: what a torque error is
        a percentage of, as `drive run` reports it."""
        assert self.mf.limits is not None
        return self.mf.motor.k_t * self.mf.limits.rated_current

    @property
    def top_rpm(self) -> float:
        """The motor's top speed, r/min."""
        assert self.mf.limits is not None
        return self.mf.limits.speed_max_rpm

    @property
    def speed_rpm(self) -> float:
        """The speed of the ramp and the move's top speed, r/min: 2/3 of the motor's."""
        return 2.0 / 3.0 * self.top_rpm

    @property
    def accel_rad_s2(self) -> float:
        """The acceleration of 30 % of the peak torque, rad/s^2."""
        return 0.3 * self.peak_nm / self.mf.motor.J

    def torque_nm(self, run_s: float) -> float:
        """Half the peak torque, or less where the unloaded shaft would pass half its top
        speed within ``run_s`` s (the servo: 10.5 %), N m."""
        return min(0.5 * self.peak_nm, self.mf.motor.J * rpm_to_rad_s(0.5 * self.top_rpm) / run_s)


@dataclass(frozen=True)
class Cell:
    """One motor, rate and scheme."""

    motor: str
    rate: int
    scheme: str

    @property
    def mf(self) -> MotorFile:
        return MOTORS[self.motor]

    @property
    def demands(self) -> Demands:
        return Demands(self.mf)

    def bench(self) -> BenchConfig:
        """The motor file's inverter and encoder at the cell's rate."""
        return BenchConfig(T_s=1.0 / self.rate, inverter=self.mf.inverter, encoder=self.mf.encoder)

    def config(self) -> ControllerConfig:
        """The scheme's preset with the motor's current limit, as `drive run --motor` makes it."""
        assert self.mf.limits is not None
        return replace(preset(self.scheme), limits=CurrentLimits(i_q_max=self.mf.limits.i_max))

    def run(self, sc: Scenario) -> Trace:
        """The scenario in process, the plant exactly the model."""
        return run_in_process(sc, self.config(), self.mf.motor, self.bench())


CELLS = [Cell(m, r, s) for m in MOTORS for r in RATES for s in SCHEMES]


def cell_id(c: Cell) -> str:
    return f"{c.motor}-{c.rate // 1000}k-{c.scheme}"


TORQUE_RUN_S = TORQUE_STEADY_AFTER_S + 0.015
"""A torque step's run after the step, s: the steady window and 15 ms of it."""


def torque_scenario(c: Cell) -> Scenario:
    d = c.demands
    step = TorqueStep(d.torque_nm(TORQUE_RUN_S), d.rated_nm)
    return torque_step_scenario(step, step.start_s + TORQUE_RUN_S)


RAMP_START_S = 0.01
SPEED_HOLD_S = 0.08
"""How long the speed is held after its ramp, s: the settling bound and the band's 20 ms hold."""


def velocity_scenario(c: Cell) -> Scenario:
    """From rest to the demanded speed in a linear ramp at the demanded acceleration; judged
    as a speed step at the ramp's end."""
    d = c.demands
    end = RAMP_START_S + rpm_to_rad_s(d.speed_rpm) / d.accel_rad_s2
    return Scenario(
        name="speed_ramp",
        description=f"ramp 0 -> {d.speed_rpm:g} r/min",
        duration=end + SPEED_HOLD_S,
        speed_ref_rpm=Profile.ramp(RAMP_START_S, end, 0.0, d.speed_rpm),
        tau_load=Profile.constant(0.0),
        kind=MetricKind.SPEED_STEP,
        events=(end,),
    )


MOVE_TURNS = 10.0
JERK_PER_ACCEL = 20.0
"""j_max / a_max of the move, 1/s (the bench's move: 400,000 over 20,000)."""


def move_scenario(c: Cell) -> Scenario:
    d = c.demands
    a_rpm_s = rad_s_to_rpm(d.accel_rad_s2)
    move = position_move_of(MOVE_TURNS, d.speed_rpm, a_rpm_s, JERK_PER_ACCEL * a_rpm_s)
    return position_move_scenario(move)


SPEED_BANDWIDTH = (
    "out of reach at the rules' speed bandwidth: a speed profile plans no acceleration, so the "
    "loop ends the 16 ms ramp (12,825 rad/s^2) lagging by a / alpha_s (1 - exp(-alpha_s t_ramp)) "
    "and closes that as exp(-alpha_s t): within 2 r/min by 50 ms needs alpha_s >= 122 rad/s, the "
    "rules give alpha_c / 9 = 67 rad/s at 2 kHz (96 ms); with the plant's true speed substituted "
    "in the current law, overshoot 19 (baseline) / 0 r/min (improved), neither settled in the "
    '80 ms record (docs/control.md, "The motors beyond Table 1")'
)
"""Why the servo's speed ramp misses at 2 kHz."""
LAGGING_EMF = (
    "a speed profile plans no acceleration, so the current law's back-EMF is the estimate's, "
    "2 a / w_b behind the shaft, on a current loop of 0.29 V/A at 2 kHz: the shaft weighs 2.3 "
    "times its inertia to the PI tuned for one (at 4 kHz, 0.52 V/A and 1.4 times, the cell "
    "passes since the current law solves the exact model of a period there: 43 ms, 12.9 r/min; "
    'docs/control.md, "The motors beyond Table 1")'
)
"""What adds the baseline's overshoot on the servo's speed ramp."""
SLOW_P_LOOP = (
    "the P loop (k_p = alpha_s / 2 = 33 1/s over alpha_s = 67 rad/s at 2 kHz: error poles at "
    "47 rad/s, damping 0.71) takes an error back with a time constant of 30 ms, longer than "
    "the 20 ms settling: the move must arrive within 0.001 turn and 3 r/min (0.15 % of its "
    "speed) by its feedforward alone (with the exact model of a period at 0.73 rad a period "
    "the baseline's following error is 0.0038 turn, 0.0187 with eq. 12's; "
    'docs/control.md, "The motors beyond Table 1")'
)
"""Why the servo's move misses at 2 kHz."""
FLUX_ESTIMATE = (
    "the flux estimate's first excursions once it unfreezes at 60 r/min (w_e psi_f over 2 % of "
    "u_dc / sqrt 3): over the window it swings from 0.526 to 0.577 Wb against the true 0.55 at "
    "2, 4 and 10 kHz alike, widest upwards at 4 kHz (+4.9 %), and the current follows k_t's "
    "estimate; with the plant's true speed substituted in the current law 2.15 %, so not the "
    'free shaft\'s lagging back-EMF (docs/control.md, "The motors beyond Table 1")'
)
"""Why the industrial motor's torque step misses by a hair at 4 kHz."""

MISSES: dict[tuple[str, str], str] = {
    ("torque", "industrial_600v_2pp-4k-baseline"): f"2.02 % of rated; {FLUX_ESTIMATE}",
    ("torque", "industrial_600v_2pp-4k-improved"): f"2.02 % of rated; {FLUX_ESTIMATE}",
    ("velocity", "servo_48v_7pp-2k-baseline"): (
        f"overshoot 212 r/min, not settled; {SPEED_BANDWIDTH}; {LAGGING_EMF}"
    ),
    ("velocity", "servo_48v_7pp-2k-improved"): (
        f"overshoot 14 r/min, not settled; {SPEED_BANDWIDTH}"
    ),
    ("position", "servo_48v_7pp-2k-baseline"): (
        f"overshoot 0.0029 turn, final error 0.00040 turn, settling 68 ms; {SLOW_P_LOOP}"
    ),
    ("position", "servo_48v_7pp-2k-improved"): (
        f"overshoot 0.0040 turn, settling 19 ms; {SLOW_P_LOOP}"
    ),
}
"""Cells (mode, cell id) that miss a target today, with what was measured and why: run as
strict xfails, so that a cell that starts to pass is seen and taken off this list."""


def cells(mode: str) -> list[object]:
    out: list[object] = []
    for c in CELLS:
        why = MISSES.get((mode, cell_id(c)))
        marks = [pytest.mark.xfail(strict=True, reason=why)] if why else []
        out.append(pytest.param(c, id=cell_id(c), marks=marks))
    return out


def meets_the_targets(mode: str, c: Cell, m: dict[str, float | bool]) -> None:
    """The targets of a mode on a run's figures (``Scenario.evaluate``)."""
    if mode == "torque":
        assert m["torque_error_percent_rated"] <= TORQUE_ERROR_MAX, m
        assert m["torque_rise_s"] < TORQUE_STEADY_AFTER_S, m  # risen before the window opens
    elif mode == "velocity":
        assert m["settling_true_s"] <= SPEED_SETTLING_MAX_S, m
        assert m["overshoot_true_rpm"] <= SPEED_OVERSHOOT_MAX * c.demands.speed_rpm, m
    else:
        assert m["overshoot_turn"] <= OVERSHOOT_MAX_TURN, m
        assert abs(m["final_error_turn"]) <= FINAL_ERROR_MAX_TURN, m
        assert m["settling_s"] <= SETTLING_MAX_S, m


@pytest.mark.parametrize("c", cells("torque"))
def test_torque_step_on_the_true_torque(c: Cell) -> None:
    sc = torque_scenario(c)
    tr = c.run(sc)
    meets_the_targets("torque", c, sc.evaluate(tr))
    assert tr.true_speed_rpm is not None  # the unloaded shaft kept under half its top speed
    assert np.max(np.abs(tr.true_speed_rpm)) < 0.5 * c.demands.top_rpm


@pytest.mark.parametrize("c", cells("velocity"))
def test_speed_ramp_settles_on_the_true_speed(c: Cell) -> None:
    sc = velocity_scenario(c)
    meets_the_targets("velocity", c, sc.evaluate(c.run(sc)))


@pytest.mark.parametrize("c", cells("position"))
def test_move_on_the_true_shaft_angle(c: Cell) -> None:
    sc = move_scenario(c)
    meets_the_targets("position", c, sc.evaluate(c.run(sc)))


BUS_CELLS = [
    ("torque", Cell("industrial_600v_2pp", 4_000, "improved")),
    ("velocity", Cell("servo_48v_7pp", 10_000, "baseline")),
    ("position", Cell("table1_inertia_10x", 2_000, "baseline")),
]
"""A cell of each mode over the virtual bus, in lockstep with the simulated ECU (its
overcurrent, overspeed and following-error trips armed)."""
SCENARIOS = {"torque": torque_scenario, "velocity": velocity_scenario, "position": move_scenario}


@pytest.mark.parametrize(("mode", "c"), BUS_CELLS, ids=[f"{m}-{cell_id(c)}" for m, c in BUS_CELLS])
def test_a_cell_of_each_mode_over_the_bus(mode: str, c: Cell) -> None:
    """The targets as in process, and no fault on either side."""
    sc = SCENARIOS[mode](c)
    res = run_lockstep(sc, c.config(), c.mf.motor, c.bench())
    assert res.host.host_fault is None and res.host.faults == [], res.host
    assert res.ecu_fault == "NONE"
    meets_the_targets(mode, c, sc.evaluate(res.trace))


OUTRUNNER = MOTORS_DIR / "outrunner_24v_14pp.toml"
"""A 50 uH, 14-pole-pair outrunner: the rules refuse it below 5.7 kHz (its electromechanical
mode, 2684 rad/s, cannot be damped by a slower current loop)."""


@pytest.mark.parametrize("rate", [4_000, 2_000])
@pytest.mark.parametrize("scheme", SCHEMES)
def test_a_rate_the_rules_refuse_is_refused_in_every_mode(
    channel: tuple[str, can.BusABC], scheme: str, rate: int
) -> None:
    mf = load_motor_file(OUTRUNNER)
    with pytest.raises(TuningError, match="electromechanical mode"):
        resolve(preset(scheme), mf.motor, mf.encoder, 1.0 / rate)
    name, bus = channel
    common = ["run", "--motor", str(OUTRUNNER), "--rate", str(rate), "--controller", scheme]
    for mode in (
        ["--speed", "500"],
        ["--mode", "torque", "--torque-nm", "0.5"],
        ["--mode", "position", "--move-turns", "2", "--v-max-rpm", "500", "--a-max-rpm-s", "5000"],
    ):
        res = CliRunner().invoke(app, [*common, *mode, "-i", "virtual", "-c", name])
        refused(res, f"{rate} Hz", "electromechanical mode", "5699 Hz")
    nothing_sent(bus)


def test_a_move_of_the_command_line_on_a_motor_file() -> None:
    """`drive run --motor`: the file's limits reach the controller as ``Cell.config`` assumes;
    a move backwards, its figures from the true shaft within the issue's targets."""
    c = Cell("industrial_600v_2pp", 2_000, "baseline")
    d = c.demands
    a_rpm_s = rad_s_to_rpm(d.accel_rad_s2)
    args = ["run", "--motor", str(MOTORS_DIR / "industrial_600v_2pp.toml"), "--rate", "2000"]
    args += ["--controller", "baseline", "--mode", "position", "--move-turns", "-3"]
    args += ["--v-max-rpm", f"{d.speed_rpm:.6g}", "--a-max-rpm-s", f"{a_rpm_s:.6g}"]
    args += ["--j-max-rpm-s2", f"{JERK_PER_ACCEL * a_rpm_s:.6g}", "--json", "-q"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["outcome"] == "completed" and out["faults"] == []
    meets_the_targets("position", c, out["metrics"])


def test_the_estimate_lag_of_a_planned_move_is_the_estimators() -> None:
    """``EstimateLag`` driven by a move's acceleration is what the estimator fed the move's
    angle lags by, every period, through the jerk phases where the steady figure
    a (2 / w_b - 1.5 T_s) is off by up to 0.42 rad/s (3.9 r/min) here."""
    T_s = 1.0 / 2000
    tuning = SpeedEstimatorTuning(bandwidth=1000.0)
    est, lag = SpeedEstimator(tuning, T_s), EstimateLag(tuning, T_s)
    move = plan_move(0.0, 2.0 * math.pi * 10, MotionLimits(209.0, 12825.0, 256500.0))
    theta = w = 0.0
    worst_steady = worst = 0.0
    for k in range(round(move.duration / T_s)):
        a = move.at(k * T_s).a
        w_hat = est.update(theta % (2.0 * math.pi))
        lagged = lag.step(a)
        worst = max(worst, abs(w - w_hat - lagged))
        worst_steady = max(worst_steady, abs(w - w_hat - a * (2.0 / 1000.0 - 1.5 * T_s)))
        theta += T_s * w + 0.5 * T_s * T_s * a
        w += T_s * a
    assert worst < 1e-6
    assert worst_steady > 0.4  # rad/s: 0.42 at the changes of jerk
