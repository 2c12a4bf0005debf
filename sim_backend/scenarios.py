"""The paper's experiments as data: reference and load profiles, plant mismatch, metrics.

A scenario says what the bench does (speed reference, dynamometer load, how the true motor
differs from the controller's model) and which figures of merit judge it. Every run starts in
steady state at the scenario's initial speed, with ``settle_s`` for the loops to settle before
anything happens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import tomllib

from drive import metrics
from drive.params import MotorParams
from drive.profile import Profile
from drive.trace import Trace


class MetricKind(str, Enum):
    """Which figures of merit a scenario reports."""

    SPEED_STEP = "speed_step"
    LOAD_STEP = "load_step"
    RIPPLE = "ripple"


@dataclass(frozen=True)
class PlantRatios:
    """True plant parameters as ratios of the controller's model (1 = exact)."""

    R: float = 1.0
    L: float = 1.0
    psi_f: float = 1.0
    J: float = 1.0
    B: float = 1.0

    def __post_init__(self) -> None:
        for name in ("R", "L", "psi_f", "J", "B"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"plant ratio {name} must be a positive number, got {value!r}")

    def apply(self, motor: MotorParams) -> MotorParams:
        """The true motor for a controller model."""
        return motor.scaled(R=self.R, L=self.L, psi_f=self.psi_f, J=self.J, B=self.B)


@dataclass(frozen=True)
class Scenario:
    """One experiment.

    Parameters
    ----------
    name : str
        Key in the bench's JSON.
    description : str
        One line, with the paper figure it reproduces.
    duration : float
        Length of the run, s.
    speed_ref_rpm : Profile
        Mechanical speed reference over time, r/min.
    tau_load : Profile
        Dynamometer load torque over time, N m.
    kind : MetricKind
        Which metrics judge it.
    plant : PlantRatios
        True motor relative to the model.
    events : tuple of float
        Times the metrics refer to: the speed step; load on and off; the ripple window's start.
    """

    name: str
    description: str
    duration: float
    speed_ref_rpm: Profile
    tau_load: Profile
    kind: MetricKind
    plant: PlantRatios = field(default_factory=PlantRatios)
    events: tuple[float, ...] = ()

    @property
    def initial_speed_rpm(self) -> float:
        """Speed at which the run starts in steady state, r/min."""
        return self.speed_ref_rpm.value(0.0)

    def evaluate(self, trace: Trace) -> dict[str, float | bool]:
        """The scenario's figures of merit for a run's trace.

        The design's keys (``dip_rpm``, ``overshoot_rpm``, ...) judge the host's own speed
        estimate, as on a real bench. Where the trace has the plant's true shaft speed, the
        speed metrics are computed from it too, under the same names with ``_true`` before the
        unit (``dip_true_rpm``, ``recovery_true_s``, ...).
        """
        out = self._evaluate(trace)
        if trace.true_speed_rpm is not None:
            true = self._evaluate(trace.with_true_speed())
            for key in TRUE_SPEED_KEYS[self.kind]:
                out[true_key(key)] = true[key]
        return out

    def _evaluate(self, trace: Trace) -> dict[str, float | bool]:
        if self.kind is MetricKind.SPEED_STEP:
            (t_step,) = self.events
            return dict(metrics.speed_step(trace, t_step, self.speed_ref_rpm.value(t_step)))
        if self.kind is MetricKind.LOAD_STEP:
            t_on, t_off = self.events
            return dict(metrics.load_step(trace, t_on, t_off, self.speed_ref_rpm.value(t_on)))
        (t_from,) = self.events
        return metrics.steady_ripple(trace, t_from, self.speed_ref_rpm.value(t_from))


TRUE_SPEED_KEYS: dict[MetricKind, tuple[str, ...]] = {
    MetricKind.SPEED_STEP: ("overshoot_rpm", "settling_s", "rise_s"),
    MetricKind.LOAD_STEP: ("dip_rpm", "rise_rpm", "recovery_s"),
    MetricKind.RIPPLE: ("speed_pp_rpm", "speed_error_rpm"),
}
"""The metrics that depend on the speed, reported again from the true shaft speed."""


def true_key(key: str) -> str:
    """The name of a speed metric computed from the true shaft speed: dip_rpm -> dip_true_rpm."""
    name, _, unit = key.rpartition("_")
    return f"{name}_true_{unit}"


def _ripple(name: str, description: str, plant: PlantRatios) -> Scenario:
    return Scenario(
        name=name,
        description=description,
        duration=0.3,
        speed_ref_rpm=Profile.constant(1000.0),
        tau_load=Profile.constant(5.0),
        kind=MetricKind.RIPPLE,
        plant=plant,
        events=(0.1,),
    )


def _load_step(name: str, description: str, speed_rpm: float) -> Scenario:
    return Scenario(
        name=name,
        description=description,
        duration=0.5,
        speed_ref_rpm=Profile.constant(speed_rpm),
        tau_load=Profile.steps([(0.0, 0.0), (0.1, 5.0), (0.3, 0.0)]),
        kind=MetricKind.LOAD_STEP,
        events=(0.1, 0.3),
    )


PAPER_SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            name="speed_step",
            description="speed step 200 -> 400 r/min, no load (Fig. 9)",
            duration=0.35,
            speed_ref_rpm=Profile.steps([(0.0, 200.0), (0.05, 400.0)]),
            tau_load=Profile.constant(0.0),
            kind=MetricKind.SPEED_STEP,
            events=(0.05,),
        ),
        _load_step("load_step", "5 N m applied and removed at 300 r/min (Fig. 10)", 300.0),
        _load_step("load_step_200", "5 N m applied and removed at 200 r/min (Fig. 11)", 200.0),
        _ripple(
            "inductance_2x",
            "1000 r/min, 5 N m, plant L twice the model's (Fig. 7)",
            PlantRatios(L=2.0),
        ),
        _ripple(
            "inductance_0p5x",
            "1000 r/min, 5 N m, plant L half the model's (model L doubled)",
            PlantRatios(L=0.5),
        ),
        _ripple(
            "resistance_2x", "1000 r/min, 5 N m, plant R twice the model's", PlantRatios(R=2.0)
        ),
        _ripple(
            "flux_0p8x", "1000 r/min, 5 N m, plant psi_f 0.8 of the model's", PlantRatios(psi_f=0.8)
        ),
        _ripple("nominal_1000", "1000 r/min, 5 N m, exact parameters", PlantRatios()),
    )
}


def load_scenario_file(path: Path) -> Scenario:
    """A scenario from a TOML file.

    The file holds ``name``, ``duration`` (s), ``kind`` (speed_step, load_step or ripple),
    ``events`` (s), ``[speed_ref_rpm]`` and ``[tau_load]`` profiles (``points = [[t, v], ...]``,
    optionally ``ramp = true``) and an optional ``[plant]`` table of ratios.

    Raises
    ------
    ValueError
        With one line naming the problem.
    """
    try:
        data: dict[str, Any] = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"scenario file {path}: {exc}") from exc
    try:
        return Scenario(
            name=str(data.get("name", path.stem)),
            description=str(data.get("description", f"from {path.name}")),
            duration=float(data["duration"]),
            speed_ref_rpm=Profile.from_data(data["speed_ref_rpm"]),
            tau_load=Profile.from_data(data.get("tau_load", {"points": [[0.0, 0.0]]})),
            kind=MetricKind(data.get("kind", "ripple")),
            plant=PlantRatios(**data.get("plant", {})),
            events=tuple(float(x) for x in data.get("events", [0.0])),
        )
    except KeyError as exc:
        raise ValueError(f"scenario file {path}: missing key {exc.args[0]!r}") from exc
    except (TypeError, ValueError) as exc:
        raise ValueError(f"scenario file {path}: {exc}") from exc
