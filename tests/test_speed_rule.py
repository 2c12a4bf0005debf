"""The speed rule over a J band (``Bandwidths.j_ratio_max``, preset ``baseline_robust``)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from benchmarks import pareto
from can_protocol.errors import InvalidInput
from drive.control import (
    PRESETS,
    Bandwidths,
    BoardLoop,
    ControllerConfig,
    DriveController,
    EncoderParams,
    InverterParams,
    MotorParams,
    TuningError,
    resolve,
    scheme_speed_loop,
)
from sim_backend.experiments.margins import (
    GAIN_MIN_DB,
    PHASE_MIN_DEG,
    MarginCell,
    MarginSetup,
    margin_cell,
    model_margins,
)
from sim_backend.experiments.scenarios import PlantRatios

MOTOR = MotorParams()
ENCODER = EncoderParams()


def _controller(name: str, T_s: float) -> DriveController:
    cfg = resolve(PRESETS[name], MOTOR, ENCODER, T_s)
    return DriveController(
        MOTOR,
        ENCODER,
        InverterParams(),
        cfg,
        T_s,
        outer_loop=scheme_speed_loop(MOTOR, cfg, T_s),
        resolved=True,
    )


@pytest.mark.parametrize("rate_hz", [10_000.0, 4_000.0, 2_000.0, 1_000.0])
def test_the_j_band_rule_keeps_the_margins_over_its_band_at_every_rate(rate_hz: float) -> None:
    # The model at J 0.5, 1 and 10x; the bandwidth rule misses 45 degrees at 10 kHz (33.6).
    ctrl = _controller("baseline_robust", 1.0 / rate_hz)
    for j in (0.5, 1.0, 3.0, 10.0):
        m = model_margins(ctrl, replace(MOTOR, J=MOTOR.J * j))
        assert m.phase_deg >= PHASE_MIN_DEG + 4.0, (j, m)
        assert m.gain_db >= GAIN_MIN_DB + 1.0, (j, m)


@pytest.mark.parametrize(
    ("rate_hz", "plant"),
    [
        (10_000.0, PlantRatios()),
        (10_000.0, PlantRatios(J=0.5)),
        (10_000.0, PlantRatios(J=10.0)),
        (2_000.0, PlantRatios(J=0.5)),
    ],
)
def test_the_injection_measures_the_margins_the_rule_designed_for(
    rate_hz: float, plant: PlantRatios
) -> None:
    cell = MarginCell("baseline_robust", rate_hz, plant, None)
    r = margin_cell(cell, PRESETS["baseline_robust"], MOTOR, MarginSetup())
    assert r.linear
    assert r.meets_targets(), r.measured


def test_the_j_band_rule_is_slower_than_the_bandwidth_rule() -> None:
    # What the band costs: kp about half, ki about a tenth (docs/control.md).
    T_s = 1e-4
    rule = resolve(PRESETS["baseline"], MOTOR, ENCODER, T_s)
    band = resolve(PRESETS["baseline_robust"], MOTOR, ENCODER, T_s)
    assert 0.3 < band.pi.kp / rule.pi.kp < 0.7
    assert band.pi.ki / rule.pi.ki < 0.2
    assert band.rule is not None and band.rule.j_ratio_max == 10.0


def test_the_j_band_is_refused_below_one() -> None:
    with pytest.raises(InvalidInput, match="j_ratio_max must be at least 1"):
        Bandwidths(j_ratio_max=0.8)


@pytest.mark.parametrize(
    "config",
    [
        replace(PRESETS["baseline_robust"], rule=Bandwidths(j_ratio_max=10.0, speed=100.0)),
        replace(PRESETS["baseline_robust"], board=BoardLoop(bandwidth=3000.0, T_s=1e-4)),
    ],
)
def test_the_j_band_with_a_speed_bandwidth_or_on_a_board_is_refused(
    config: ControllerConfig,
) -> None:
    with pytest.raises(TuningError, match="j_ratio_max designs the speed loop"):
        resolve(config, MOTOR, ENCODER, 1e-4)


def test_what_the_band_costs_in_stiffness_and_gives_in_noise() -> None:
    # 5 N m at 300 r/min, true speed (docs/control.md: 40.8 -> 69.5 r/min, 22.8 -> 10.1 mA).
    rule = pareto.point("baseline", Bandwidths())
    band = pareto.point("baseline", Bandwidths(j_ratio_max=10.0))
    assert band["dip_true_rpm"] > 1.5 * rule["dip_true_rpm"]
    assert band["iq_ref_rms_a"] < 0.5 * rule["iq_ref_rms_a"]
