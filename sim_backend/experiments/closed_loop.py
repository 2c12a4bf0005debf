"""The host's control law against the simulated bench, in one process and without a bus.

This is the reference the bus runs are compared with: the same DriveController, the same
MotorBench, the same one period of computation delay as docs/design.md's timing contract (the
voltage computed from the samples of t_k is applied over [t_(k+1), t_(k+2))), with no framing
between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from drive.control import (
    RPM_PER_RAD_S,
    T_DEAD_DEFAULT,
    ControllerConfig,
    DriveController,
    EncoderParams,
    InverterParams,
    Measurement,
    MotorParams,
    ThermalParams,
    rpm_to_rad_s,
)
from drive.host import Trace, TraceRecorder
from sim_backend.bench import MotorBench, Sample
from sim_backend.experiments.scenarios import Scenario
from sim_backend.sensors import CurrentSensorParams
from sim_backend.thermal import HeatedPlant

_new_tuple = tuple.__new__


@dataclass(frozen=True)
class BenchConfig:
    """What the simulated bench is made of, besides the motor.

    Parameters
    ----------
    T_s : float
        Sampling period, s (10 kHz as in the paper).
    pre_roll_s : float
        Encoder tracking before the loops start, s, as the host's handshake does: the
        dynamometer holds the initial speed with the power stage off, then the loops start on
        the converged speed estimate (a flying start).
    inverter, encoder, sensors
        The inverter (540 V, 1.5 us of dead time by default: ``T_DEAD_DEFAULT``), the encoder
        and the current sensors.
    seed : int
        Seed of the sensor noise.
    controller_inverter : InverterParams or None
        The inverter the controller believes in (its dead-time compensation), when it is not
        the bench's (None: the bench's).
    pwm : bool
        The bench's inverter switches within the period (``MotorBench``'s ``pwm``).
    thermal : ThermalParams or None
        The plant heats with this network (``sim_backend.thermal.HeatedPlant``), its R and
        psi_f holding at ``t_ref_c``; None: an isothermal plant.
    """

    T_s: float = 1e-4
    pre_roll_s: float = 0.02
    inverter: InverterParams = field(default_factory=lambda: InverterParams(t_dead=T_DEAD_DEFAULT))
    encoder: EncoderParams = field(default_factory=EncoderParams)
    sensors: CurrentSensorParams = field(default_factory=CurrentSensorParams)
    seed: int = 0
    controller_inverter: InverterParams | None = None
    pwm: bool = False
    thermal: ThermalParams | None = None

    @property
    def model_inverter(self) -> InverterParams:
        """The inverter of the controller's model."""
        return self.inverter if self.controller_inverter is None else self.controller_inverter


@dataclass(frozen=True)
class TrueThermal:
    """A heated plant's true temperatures and parameters at sample periods (NaN where not
    sampled): what a test judges the host's estimates on."""

    t_winding_c: np.ndarray
    """Winding temperature, deg C."""
    t_rotor_c: np.ndarray
    """Rotor (magnet) temperature, deg C."""
    R: np.ndarray
    """Phase resistance in force, ohm."""
    psi_f: np.ndarray
    """Flux linkage in force, Wb."""


class ProbedBench(MotorBench):
    """A bench that remembers the true shaft speed, angle and current at every sample, for
    metrics.

    ``true_w_m[k]``, ``true_theta_m[k]`` and ``true_i_ab[k]`` are the plant's speed (rad/s),
    angle (rad) and stator current (alpha, beta; A) when the bench was sampled at period k, as
    the ECU samples it for Feedback k;
    ``true_tau_load[k]`` the load torque (N m) the plant felt over period k, whatever brought
    it there (a scenario's profile, a LoadCommand). A plant that heats also leaves its
    temperatures (deg C), R (ohm) and psi_f (Wb) at the sample in ``true_thermal_at[k]``.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.keep: int | None = None
        """How many recent periods the records keep (None: all of the run's)."""
        self.true_w_m: dict[int, float] = {}
        self.true_theta_m: dict[int, float] = {}
        self.true_i_ab: dict[int, tuple[float, float]] = {}
        self.true_tau_load: dict[int, float] = {}
        self.true_thermal_at: dict[int, tuple[float, float, float, float]] = {}
        plant = self.plant
        self._heated = plant if isinstance(plant, HeatedPlant) else None

    def sample(self) -> Sample:
        """As ``MotorBench.sample``, recording the true speed of this instant."""
        # The fields behind ``k`` and ``plant.state``, and the base method by name: no
        # property or super() calls, once per period.
        st = self._state
        k = self._k
        self.true_w_m[k] = st.w_m
        self.true_theta_m[k] = st.theta_m
        self.true_i_ab[k] = (st.i_alpha, st.i_beta)
        heated = self._heated
        if heated is not None:
            th = heated.network.state
            m = heated.motor
            self.true_thermal_at[k] = (th.t_winding_c, th.t_rotor_c, m.R, m.psi_f)
        if self.keep is not None:  # a drive that runs for hours: the records stay bounded
            old = k - self.keep
            for record in (
                self.true_w_m,
                self.true_theta_m,
                self.true_i_ab,
                self.true_tau_load,
                self.true_thermal_at,
            ):
                record.pop(old, None)
        return MotorBench.sample(self)

    def true_speed_rpm(self, k: np.ndarray) -> np.ndarray:
        """The recorded true speed at sample periods ``k``, r/min (NaN where not sampled)."""
        w = self.true_w_m
        # tolist: Python ints at once, not a NumPy scalar converted per element.
        return np.array([w.get(i, math.nan) * RPM_PER_RAD_S for i in k.tolist()])

    def true_angle(self, k: np.ndarray) -> np.ndarray:
        """The true shaft angle at sample periods ``k``, unwrapped across turns and from its
        value at ``k[0]``, rad (the plant's own angle wraps at 2 pi; it moves less than half a
        turn a period)."""
        th = self.true_theta_m
        theta = np.unwrap(np.array([th.get(int(i), math.nan) for i in k]))
        return theta - theta[0] if theta.size else theta

    def true_thermal(self, k: np.ndarray) -> TrueThermal:
        """The recorded temperatures, R and psi_f at sample periods ``k`` (all NaN for an
        isothermal plant)."""
        nan = (math.nan,) * 4
        rows = np.array([self.true_thermal_at.get(i, nan) for i in k.tolist()]).reshape(-1, 4)
        return TrueThermal(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3])

    def true_torque(self, k: np.ndarray) -> np.ndarray:
        """The plant's true electromagnetic torque at sample periods ``k``, N m (eq. 2 with
        the true motor's psi_f, L_d, L_q, from the true current; NaN where not sampled; a
        heated plant's psi_f of each sample)."""
        m = self.plant.motor
        psi_f = m.psi_f if self._heated is None else self.true_thermal(k).psi_f
        nan = (math.nan, math.nan)
        i_ab = np.array([self.true_i_ab.get(i, nan) for i in k.tolist()]).reshape(-1, 2)
        th = np.array([self.true_theta_m.get(i, math.nan) for i in k.tolist()]) * m.p
        c, s = np.cos(th), np.sin(th)
        i_d = c * i_ab[:, 0] + s * i_ab[:, 1]
        i_q = -s * i_ab[:, 0] + c * i_ab[:, 1]
        return 1.5 * m.p * (psi_f + (m.L_d - m.L_q) * i_d) * i_q

    def step(
        self, u_ab_cmd: tuple[float, float], tau_load: float, T_s: float
    ) -> tuple[float, float]:
        """As ``MotorBench.step``, recording the load torque of this period."""
        self.true_tau_load[self._k] = tau_load
        return MotorBench.step(self, u_ab_cmd, tau_load, T_s)

    def step_open(self, tau_load: float, T_s: float, hold_speed: bool) -> None:
        """As ``MotorBench.step_open``, recording the load torque of this period."""
        self.true_tau_load[self._k] = tau_load
        MotorBench.step_open(self, tau_load, T_s, hold_speed)

    def true_load(self, k: np.ndarray) -> np.ndarray:
        """The load torque the plant felt over periods ``k``, N m (NaN where not stepped)."""
        tau = self.true_tau_load
        return np.array([tau.get(i, math.nan) for i in k.tolist()])


def make_bench(scenario: Scenario, motor: MotorParams, bench: BenchConfig) -> ProbedBench:
    """The simulated bench of a scenario: the true motor, spinning at the initial speed."""
    true_motor = scenario.plant.apply(motor)
    mb = ProbedBench(
        true_motor,
        inverter=bench.inverter,
        encoder=bench.encoder,
        sensors=bench.sensors,
        seed=bench.seed,
        pwm=bench.pwm,
        thermal=bench.thermal,
    )
    mb.plant.state.w_m = rpm_to_rad_s(scenario.initial_speed_rpm)
    return mb


@dataclass(frozen=True)
class ProbedRun:
    """A run in process: the host's trace, the bench with its true signals, the controller
    as the run left it."""

    trace: Trace
    bench: ProbedBench
    controller: DriveController


def run_in_process(
    scenario: Scenario,
    config: ControllerConfig,
    motor: MotorParams,
    bench: BenchConfig | None = None,
    probed: ProbedBench | None = None,
) -> Trace:
    """Run a scenario with the controller's model ``motor`` and return the host's trace.

    The plant's true motor is ``scenario.plant`` applied to ``motor``; a scenario with a move
    runs in position mode. ``probed``: the bench to run on (``make_bench``'s, for its records;
    None: a new one).
    """
    return run_probed(scenario, config, motor, bench, probed).trace


def run_probed(
    scenario: Scenario,
    config: ControllerConfig,
    motor: MotorParams,
    bench: BenchConfig | None = None,
    probed: ProbedBench | None = None,
) -> ProbedRun:
    """As ``run_in_process``, with the bench and the controller of the run."""
    bench = bench or BenchConfig()
    mb = probed or make_bench(scenario, motor, bench)
    source = scenario.setpoint_source()
    ctrl = source.controller(motor, bench.encoder, bench.model_inverter, config, bench.T_s)
    setpoint = source.setpoints(ctrl)
    rec = TraceRecorder()
    true_rpm: list[float] = []
    ts = bench.T_s
    delay = config.delay_mode.delay_periods
    tau_load = scenario.tau_load.value
    for _ in range(round(bench.pre_roll_s / ts)):
        s = mb.sample()
        ctrl.track(Measurement(s.i_a, s.i_b, s.encoder_count))
        mb.step_open(tau_load(0.0), ts, hold_speed=True)
    # Bound methods and the plant's (fixed) state object looked up once: the loop below is
    # the in-process reference's whole per-period cost.
    sample, bench_step, ctrl_step, record = mb.sample, mb.step, ctrl.step, rec.append
    state = mb.plant.state
    thermal = ctrl.thermal
    first = True
    u_pending = (0.0, 0.0)
    k_first = mb.k
    periods = round(scenario.duration / ts)
    for k in range(periods):
        t = k * ts
        # A Sample has Measurement's fields in Measurement's order.
        meas = _new_tuple(Measurement, sample())
        if first:
            ctrl.reset(meas)
            first = False
        true_rpm.append(state.w_m * RPM_PER_RAD_S)
        out = ctrl_step(meas, setpoint(t))
        load = tau_load(t)
        record(t, out, load, thermal=thermal)
        u_now = (out.u_alpha, out.u_beta)
        if delay:
            u_now, u_pending = u_pending, u_now
        bench_step(u_now, load, ts)
    trace = replace(
        rec.build(),
        true_speed_rpm=np.asarray(true_rpm),
        true_theta_m=mb.true_angle(np.arange(k_first, k_first + periods)),
        true_torque_nm=mb.true_torque(np.arange(k_first, k_first + periods)),
    )
    return ProbedRun(trace, mb, ctrl)
