"""The ``thermal`` key of ``drive bench control --json``: the host's sensorless temperature
against a plant that heats, judged on the plant's true R, psi_f and temperatures.

Two runs in process on a motor with ratings: ``heating`` (the winding heats by
``HEAT_RISE_K`` within the run, its thermal time constants shortened to seconds) and
``overload`` (a load that a drive without derating would carry past ``t_max_c``). What they
measure and why is in docs/thermal.md ("The benchmark").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from drive.control import (
    RPM_PER_RAD_S,
    ControllerConfig,
    CurrentLimits,
    EncoderParams,
    InverterParams,
    MotorParams,
    RatedLimits,
    ThermalParams,
    ThermalTracking,
    TrackerTuning,
)
from drive.files import Profile
from sim_backend.experiments.closed_loop import BenchConfig, ProbedRun, TrueThermal, run_probed
from sim_backend.experiments.scenarios import MetricKind, PlantRatios, Scenario
from sim_backend.thermal import ThermalNetwork

HEAT_RISE_K = 80.0
"""How far the heating run's winding heats above ambient by its end (by design), K."""
OVERLOAD_BEYOND_K = 40.0
"""How far beyond ``t_max_c`` the overload would heat the winding by its run's end without
derating (by design), K."""
SPEED_SHARE = 0.5
"""Speed of both runs, times the motor's top speed."""
HEAT_LOAD_SHARE = 0.8
"""The heating run's load, times the rated torque."""
OVERLOAD_SHARE = 1.2
"""The overload run's load at its speed, times the rated torque: a brake whose torque is
proportional to the speed (the plant's viscous friction), so that a derated drive slows down
to what it may carry instead of being driven backwards."""
JUDGED_AFTER_S = 2.0
"""The estimates are judged from this instant on, s."""
MIN_SPEED_R = 0.1
MIN_CURRENT_R = 0.2
"""R and the winding temperature are judged where the true speed is at least ``MIN_SPEED_R``
of the top speed and the true current at least ``MIN_CURRENT_R`` of the rated one."""
MIN_SPEED_PSI = 0.2
"""psi_f is judged where the true speed is at least this share of the top speed."""
RAMP_S = 0.5
"""The speed's and the load's ramp at the start, s."""
DESIGN_STEPS = 400
"""Steps of the network-only simulation that sizes a run's thermal network."""


@dataclass(frozen=True)
class ThermalBench:
    """The setup of the ``thermal`` key.

    Parameters
    ----------
    rate_hz : float
        Sampling rate of both runs, Hz.
    heating_s, overload_s : float
        Length of the heating and of the overload run, s.
    """

    rate_hz: float = 10_000.0
    heating_s: float = 20.0
    overload_s: float = 10.0

    def json(self) -> dict[str, Any]:
        """The setup as the key's ``setup`` object (docs/json.md)."""
        return {
            "sample_rate_hz": self.rate_hz,
            "heating_s": self.heating_s,
            "overload_s": self.overload_s,
            "heating_rise_k": HEAT_RISE_K,
            "speed_share_top": SPEED_SHARE,
            "heating_load_share_rated": HEAT_LOAD_SHARE,
            "overload_load_share_rated": OVERLOAD_SHARE,
            "judged_after_s": JUDGED_AFTER_S,
            "path": "in_process",
        }


@dataclass(frozen=True)
class HeatingFigures:
    """The heating run, judged on the plant's truth (the worst after ``JUDGED_AFTER_S``).

    Attributes
    ----------
    r_error_percent : float
        Worst |R_hat / R - 1|, % (where ``MIN_SPEED_R`` and ``MIN_CURRENT_R`` hold).
    t_winding_error_k : float
        Worst |T_winding_hat - T_winding|, K (there too).
    psi_f_error_percent : float
        Worst |psi_f_hat / psi_f - 1|, % (where ``MIN_SPEED_PSI`` holds).
    t_winding_rise_k, t_rotor_rise_k : float
        The plant's true rise above ambient at the run's end, K.
    time_constants_s : tuple of float
        The shortened network's time constants, s.
    description : str
        The run, in one line.
    """

    r_error_percent: float
    t_winding_error_k: float
    psi_f_error_percent: float
    t_winding_rise_k: float
    t_rotor_rise_k: float
    time_constants_s: tuple[float, float]
    description: str

    def json(self) -> dict[str, Any]:
        """The figures by their JSON names."""
        return {
            "description": self.description,
            "r_error_percent": self.r_error_percent,
            "t_winding_error_k": self.t_winding_error_k,
            "psi_f_error_percent": self.psi_f_error_percent,
            "t_winding_rise_k": self.t_winding_rise_k,
            "t_rotor_rise_k": self.t_rotor_rise_k,
            "time_constants_s": list(self.time_constants_s),
        }


@dataclass(frozen=True)
class OverloadFigures:
    """The overload run with derating, and the same without.

    Attributes
    ----------
    t_winding_peak_c : float
        The plant's true peak winding temperature with derating, deg C.
    t_max_c : float
        The maximum winding temperature, deg C.
    tripped : bool
        Whether OVERTEMPERATURE latched (the estimate beyond ``t_max_c``).
    current_share_min : float
        The lowest share of the current limit the derating left.
    t_winding_peak_no_derating_c : float
        The true peak of the same run without derating, deg C: beyond ``t_max_c``.
    description : str
        The run, in one line.
    """

    t_winding_peak_c: float
    t_max_c: float
    tripped: bool
    current_share_min: float
    t_winding_peak_no_derating_c: float
    description: str

    def json(self) -> dict[str, Any]:
        """The figures by their JSON names."""
        return {
            "description": self.description,
            "t_winding_peak_c": self.t_winding_peak_c,
            "t_max_c": self.t_max_c,
            "tripped": self.tripped,
            "current_share_min": self.current_share_min,
            "t_winding_peak_no_derating_c": self.t_winding_peak_no_derating_c,
        }


@dataclass(frozen=True)
class Rig:
    """What both runs share: the motor (the controller's model, the plant's at ``t_ref_c``)
    with its ratings, the inverter and encoder, the controller preset, the tracker's tuning,
    and the motor's thermal coefficients and limits (each run shortens its network)."""

    motor: MotorParams
    limits: RatedLimits
    inverter: InverterParams
    encoder: EncoderParams
    config: ControllerConfig
    thermal: ThermalParams = ThermalParams()  # noqa: RUF009 - frozen, shared safely
    tuning: TrackerTuning = TrackerTuning()  # noqa: RUF009
    observe: bool = True
    """The host's temperatures from its thermal-model observer of the run's network (False:
    from the tracked R and psi_f alone)."""

    @property
    def speed_rpm(self) -> float:
        """Both runs' speed, r/min."""
        return SPEED_SHARE * self.limits.speed_max_rpm

    @property
    def rated_nm(self) -> float:
        """The rated torque k_t i_rated, N m."""
        return self.motor.k_t * self.limits.rated_current

    def current(self, torque_nm: float) -> float:
        """The current amplitude that carries ``torque_nm`` and the friction at the runs'
        speed, with the tracker's injected i_d, A."""
        w_m = self.speed_rpm / RPM_PER_RAD_S
        i_q = (torque_nm + self.motor.B * w_m) / self.motor.k_t
        return math.hypot(i_q, self.tuning.injection_share * self.limits.i_max)

    def scenario(
        self,
        name: str,
        description: str,
        duration: float,
        load_nm: float,
        plant: PlantRatios,
    ) -> Scenario:
        """The speed and a load of ``load_nm`` (N m) ramped up over ``RAMP_S``, then held."""
        return Scenario(
            name=name,
            description=description,
            duration=duration,
            speed_ref_rpm=Profile.ramp(0.0, RAMP_S, 0.0, self.speed_rpm),
            tau_load=Profile.ramp(0.0, RAMP_S, 0.0, load_nm),
            kind=MetricKind.SPEED_STEP,
            plant=plant,
            events=(RAMP_S,),
        )

    def run(
        self, scenario: Scenario, network: ThermalParams, rate_hz: float, derate: bool
    ) -> ProbedRun:
        """``scenario`` with the host tracking R and psi_f (and derating with ``derate``) and
        the plant heating with ``network``."""
        tracking = ThermalTracking(
            limits=network.limits(),
            tuning=self.tuning,
            derate=derate,
            network=network if self.observe else None,
        )
        config = replace(
            self.config, limits=CurrentLimits(i_q_max=self.limits.i_max), thermal=tracking
        )
        bench = BenchConfig(
            T_s=1.0 / rate_hz, inverter=self.inverter, encoder=self.encoder, thermal=network
        )
        return run_probed(scenario, config, self.motor, bench)

    def heating(self, setup: ThermalBench) -> HeatingFigures:
        """The heating run: its network sized to heat the winding by ``HEAT_RISE_K``."""
        load = HEAT_LOAD_SHARE * self.rated_nm
        d = setup.heating_s
        net = _network(self.thermal, self.motor.R, self.current(load), HEAT_RISE_K, d)
        taus = ThermalNetwork(net).time_constants()
        sc = self.scenario(
            "thermal_heating",
            f"{self.speed_rpm:g} r/min, {load:.3g} N m: the winding heats by about"
            f" {HEAT_RISE_K:g} K in {d:g} s, its thermal time constants shortened for the test"
            f" to {taus[0]:.3g} and {taus[1]:.3g} s",
            d,
            load,
            PlantRatios(),
        )
        return _heating_figures(self, self.run(sc, net, setup.rate_hz, derate=False), sc, taus)

    def overload(self, setup: ThermalBench) -> OverloadFigures:
        """The overload run with derating and without, its network sized so that without
        derating the winding ends ``OVERLOAD_BEYOND_K`` beyond ``t_max_c``."""
        load = OVERLOAD_SHARE * self.rated_nm
        d = setup.overload_s
        th = self.thermal
        target = th.t_max_c + OVERLOAD_BEYOND_K - th.t_ambient_c
        net = _network(th, self.motor.R, self.current(load), target, d)
        taus = ThermalNetwork(net).time_constants()
        # The brake: the plant's viscous friction carries the load at the runs' speed.
        w_m = self.speed_rpm / RPM_PER_RAD_S
        ratio = (load + self.motor.B * w_m) / w_m / self.motor.B
        sc = self.scenario(
            "thermal_overload",
            f"{self.speed_rpm:g} r/min against a brake of {load:.3g} N m there, beyond what the"
            f" winding may carry for {d:g} s, its thermal time constants shortened for the"
            f" test to {taus[0]:.3g} and {taus[1]:.3g} s",
            d,
            0.0,
            PlantRatios(B=ratio),
        )
        derated = self.run(sc, net, setup.rate_hz, derate=True)
        whole = self.run(sc, net, setup.rate_hz, derate=False)
        th_trace = derated.trace.thermal
        assert th_trace is not None
        tracker = derated.controller.thermal
        assert tracker is not None
        return OverloadFigures(
            t_winding_peak_c=_peak(derated),
            t_max_c=th.t_max_c,
            tripped=tracker.fault is not None,
            current_share_min=float(np.min(th_trace.share)),
            t_winding_peak_no_derating_c=_peak(whole),
            description=sc.description,
        )


def _truth(run: ProbedRun) -> TrueThermal:
    """The plant's truth at the trace's periods."""
    n = len(run.trace.t)
    return run.bench.true_thermal(np.arange(run.bench.k - n, run.bench.k))


def _peak(run: ProbedRun) -> float:
    return float(np.max(_truth(run).t_winding_c))


def _worst(values: np.ndarray) -> float:
    """The largest |value|, NaN where none is judged."""
    return float(np.max(np.abs(values))) if values.size else math.nan


def _heating_figures(
    rig: Rig, run: ProbedRun, sc: Scenario, taus: tuple[float, float]
) -> HeatingFigures:
    trace, true = run.trace, _truth(run)
    est = trace.thermal
    assert est is not None and trace.true_speed_rpm is not None
    mb = run.bench
    n = len(trace.t)
    i_ab = np.array([mb.true_i_ab[k] for k in range(mb.k - n, mb.k)])
    current = np.hypot(i_ab[:, 0], i_ab[:, 1])
    speed = np.abs(trace.true_speed_rpm) / rig.limits.speed_max_rpm
    late = trace.t >= JUDGED_AFTER_S
    for_r = late & (speed >= MIN_SPEED_R) & (current >= MIN_CURRENT_R * rig.limits.rated_current)
    for_psi = late & (speed >= MIN_SPEED_PSI)
    t_amb = rig.thermal.t_ambient_c
    return HeatingFigures(
        r_error_percent=100.0 * _worst(est.R[for_r] / true.R[for_r] - 1.0),
        t_winding_error_k=_worst(est.t_winding_c[for_r] - true.t_winding_c[for_r]),
        psi_f_error_percent=100.0 * _worst(est.psi_f[for_psi] / true.psi_f[for_psi] - 1.0),
        t_winding_rise_k=float(true.t_winding_c[-1] - t_amb),
        t_rotor_rise_k=float(true.t_rotor_c[-1] - t_amb),
        time_constants_s=taus,
        description=sc.description,
    )


@dataclass(frozen=True)
class ThermalFigures:
    """Both runs of one controller."""

    heating: HeatingFigures
    overload: OverloadFigures

    def json(self) -> dict[str, Any]:
        """``heating`` and ``overload`` by their JSON names."""
        return {"heating": self.heating.json(), "overload": self.overload.json()}


def run_thermal(rig: Rig, setup: ThermalBench | None = None) -> ThermalFigures:
    """The heating and the overload runs of ``rig`` (``ThermalBench()`` by default)."""
    setup = setup or ThermalBench()
    return ThermalFigures(rig.heating(setup), rig.overload(setup))


def _sized(base: ThermalParams, r_eq: float, duration: float) -> ThermalParams:
    """``base`` with two equal paths from the winding, to ambient and through the rotor,
    each of ``2 r_eq`` (K/W), and both capacities ``duration / r_eq`` (J/K): time constants of
    0.36 and 1.39 times ``duration`` (s)."""
    c = duration / r_eq
    return replace(
        base,
        r_th_winding=2.0 * r_eq,
        r_th_coupling=r_eq,
        r_th_rotor=r_eq,
        c_th_winding=c,
        c_th_rotor=c,
    )


def _network(
    base: ThermalParams, R: float, current: float, target_k: float, duration: float
) -> ThermalParams:
    """The network (``_sized``) whose winding, fed the copper loss of ``current`` (A) with R
    (ohm at t_ref_c) rising with it, is ``target_k`` above ambient after ``duration`` (s)."""

    def rise(r_eq: float) -> float:
        params = _sized(base, r_eq, duration)
        net = ThermalNetwork(params)
        dt = duration / DESIGN_STEPS
        for _ in range(DESIGN_STEPS):
            r_now = params.resistance(R, net.state.t_winding_c)
            net.step(1.5 * r_now * current * current, 0.0, dt)
        return net.state.t_winding_c - params.t_ambient_c

    lo, hi = 1e-6, 1e6  # K/W: geometric bisection, the rise grows with r_eq
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if rise(mid) < target_k else (lo, mid)
    return _sized(base, math.sqrt(lo * hi), duration)
