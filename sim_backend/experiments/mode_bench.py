"""The bench's modes: a position move, a position hold and torque steps, per scheme and rate.

``drive bench control --json``'s ``modes`` key (docs/json.md; docs/control.md, "Position
loop"): each scheme at each rate, in process (the reference path), judged on the plant's true
angle and torque.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

from drive.control import (
    ControllerConfig,
    EncoderParams,
    InverterParams,
    MotorParams,
    PdPositionMove,
    PositionMove,
)
from sim_backend.experiments.closed_loop import BenchConfig, run_in_process
from sim_backend.experiments.metrics import HOLD_KEYS, POSITION_KEYS
from sim_backend.experiments.scenarios import (
    PlantRatios,
    Scenario,
    TorqueStep,
    position_hold_scenario,
    position_move_of,
    position_move_scenario,
    torque_step_scenario,
)

MODE_RATES_HZ = (10_000.0, 2_000.0)
"""The control rates of the modes, Hz."""

TORQUE_PLANT = PlantRatios(R=1.4, psi_f=0.9)
"""The plant of the torque steps: R 1.4x and psi_f 0.9x the model's."""

TORQUE_PLANT_T_DEAD = 2e-6
"""The plant's dead time under the torque steps, s, which the controller does not compensate
(its model's dead time 0)."""


@dataclass(frozen=True)
class ModeBench:
    """What the modes run.

    Parameters
    ----------
    turns, v_max_rpm, a_max_rpm_s, j_max_rpm_s2
        The move: turns, r/min, r/min/s, r/min/s^2.
    load_nm : float
        The load step the position is held against (at rest), N m.
    torque_fractions : tuple of float
        The torque steps as fractions of the rated torque.
    rates_hz : tuple of float
        The control rates, Hz.
    pd : bool
        The moves made by the plain PD loop (``PdPositionMove``) in place of the position
        loop over the scheme's speed loop: the comparison of docs/control.md.
    """

    turns: float = 10.0
    v_max_rpm: float = 2000.0
    a_max_rpm_s: float = 20_000.0
    j_max_rpm_s2: float = 400_000.0
    load_nm: float = 5.0
    torque_fractions: tuple[float, ...] = (0.25, 0.5, 1.0)
    rates_hz: tuple[float, ...] = MODE_RATES_HZ
    pd: bool = False

    def _move(self, turns: float) -> PositionMove:
        move = position_move_of(turns, self.v_max_rpm, self.a_max_rpm_s, self.j_max_rpm_s2)
        if not self.pd:
            return move
        return PdPositionMove(move.distance, move.limits, move.start_s, move.following_error_max)

    def move(self) -> Scenario:
        """The position_move scenario."""
        return position_move_scenario(self._move(self.turns))

    def hold(self) -> Scenario:
        """The position_hold scenario: the shaft held at rest, the load stepped on."""
        return position_hold_scenario(self._move(0.0), self.load_nm)

    def torque_steps(self, rated_nm: float) -> list[Scenario]:
        """The torque_step scenarios under ``TORQUE_PLANT``, of a rated torque in N m."""
        return [
            replace(torque_step_scenario(TorqueStep(f * rated_nm, rated_nm)), plant=TORQUE_PLANT)
            for f in self.torque_fractions
        ]

    def json(self) -> dict[str, Any]:
        """The setup as the JSON reports it."""
        return {
            "move": {
                "turns": self.turns,
                "v_max_rpm": self.v_max_rpm,
                "a_max_rpm_s": self.a_max_rpm_s,
                "j_max_rpm_s2": self.j_max_rpm_s2,
            },
            "hold_load_step_nm": self.load_nm,
            "torque_fractions_rated": list(self.torque_fractions),
            "torque_plant": {"R": TORQUE_PLANT.R, "psi_f": TORQUE_PLANT.psi_f},
            "torque_plant_t_dead_s": TORQUE_PLANT_T_DEAD,
            "rates_hz": list(self.rates_hz),
        }


@dataclass(frozen=True)
class ModeFigures:
    """One scheme's figures at one rate.

    Attributes
    ----------
    position_move : dict of str to float
        ``POSITION_KEYS`` of the move.
    position_hold : dict of str to float
        ``HOLD_KEYS`` of the hold.
    torque_error_percent_rated, torque_rise_s : float
        The worst steady error (% of rated) and the slowest rise over the torque steps.
    """

    position_move: dict[str, float]
    position_hold: dict[str, float]
    torque_error_percent_rated: float
    torque_rise_s: float

    def json(self) -> dict[str, Any]:
        """The figures as the JSON reports them."""
        return {
            "position_move": self.position_move,
            "position_hold": self.position_hold,
            "torque": {
                "error_percent_rated": self.torque_error_percent_rated,
                "rise_s": self.torque_rise_s,
            },
        }


def _worst(values: Iterable[float]) -> float:
    """The largest of figures, NaN if any is NaN (a step that never rose, a record too short)."""
    v = list(values)
    return math.nan if any(math.isnan(x) for x in v) else max(v)


def mode_figures(
    config: ControllerConfig,
    motor: MotorParams,
    encoder: EncoderParams,
    rate_hz: float,
    rated_nm: float,
    setup: ModeBench,
) -> ModeFigures:
    """One scheme's modes at one rate on ``motor`` (the model; the plant exact but under the
    torque steps), ``rated_nm`` the rated torque, N m."""
    bench = BenchConfig(T_s=1.0 / rate_hz, encoder=encoder)
    move, hold = setup.move(), setup.hold()
    move_m = move.evaluate(run_in_process(move, config, motor, bench))
    hold_m = hold.evaluate(run_in_process(hold, config, motor, bench))
    torque_bench = replace(
        bench,
        inverter=InverterParams(t_dead=TORQUE_PLANT_T_DEAD),
        controller_inverter=InverterParams(t_dead=0.0),
    )
    steps = [
        sc.evaluate(run_in_process(sc, config, motor, torque_bench))
        for sc in setup.torque_steps(rated_nm)
    ]
    return ModeFigures(
        position_move={k: float(move_m[k]) for k in POSITION_KEYS},
        position_hold={k: float(hold_m[k]) for k in HOLD_KEYS},
        torque_error_percent_rated=_worst(float(m["torque_error_percent_rated"]) for m in steps),
        torque_rise_s=_worst(float(m["torque_rise_s"]) for m in steps),
    )


def run_modes(
    controllers: dict[str, ControllerConfig],
    motor: MotorParams,
    encoder: EncoderParams,
    rated_nm: float,
    setup: ModeBench | None = None,
) -> dict[str, dict[str, ModeFigures]]:
    """Every scheme's figures at every rate of ``setup``: by controller name, then by the
    rate in Hz as a string ("10000")."""
    setup = setup or ModeBench()
    return {
        name: {
            f"{rate:g}": mode_figures(cfg, motor, encoder, rate, rated_nm, setup)
            for rate in setup.rates_hz
        }
        for name, cfg in controllers.items()
    }
