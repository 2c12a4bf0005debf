"""The paper's claims, measured on the in-process closed loop (no bus), seeded."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from drive.control import (
    PRESETS,
    ControllerConfig,
    DelayMode,
    EncoderParams,
    MotorParams,
    Scheme,
    rate_limited,
)
from drive.files import Profile
from sim_backend.experiments import (
    PAPER_SCENARIOS,
    BenchConfig,
    PlantRatios,
    hf_rms,
    run_in_process,
)

MOTOR = MotorParams()
BENCH = BenchConfig()


def run(name: str, controller: str) -> dict[str, float | bool]:
    sc = PAPER_SCENARIOS[name]
    return sc.evaluate(run_in_process(sc, PRESETS[controller], MOTOR, BENCH))


def test_speed_step_no_overshoot_and_faster_than_baseline() -> None:
    base = run("speed_step", "baseline")
    imp = run("speed_step", "improved")
    assert imp["overshoot_rpm"] <= 1.0
    assert imp["settling_s"] < base["settling_s"]


def test_load_dip_below_the_baselines_at_the_same_speed_bandwidth() -> None:
    # Both rule-based presets share alpha_s (docs/tuning.md): the dual ESO's w0 = 5 alpha_s
    # is what makes the dip smaller, not a faster loop.
    base = run("load_step", "baseline")
    imp = run("load_step", "improved")
    assert imp["dip_rpm"] < base["dip_rpm"]
    assert imp["dip_true_rpm"] < base["dip_true_rpm"]
    assert imp["recovery_s"] < base["recovery_s"]


@pytest.mark.parametrize(
    "name", ["inductance_2x", "inductance_0p5x", "resistance_2x", "flux_0p8x", "nominal_1000"]
)
@pytest.mark.parametrize("controller", list(PRESETS))
def test_stable_in_every_mismatch_scenario(name: str, controller: str) -> None:
    m = run(name, controller)
    assert m["stable"] is True


def test_observer_suppresses_the_fs4_oscillation_of_the_doubled_model_inductance() -> None:
    # r = L_model / L_true = 2: two-step prediction alone has poles z^2 = -1 (docs/control.md).
    base = run("inductance_0p5x", "baseline_paper")
    imp = run("inductance_0p5x", "improved_paper")
    assert imp["id_pp_a"] < 0.5 * base["id_pp_a"]
    assert imp["iq_track_rms_a"] < 0.6 * base["iq_track_rms_a"]


def test_literal_eq3_with_the_real_delay_oscillates_at_fs_over_6() -> None:
    sc = replace(PAPER_SCENARIOS["nominal_1000"], duration=0.15)
    cfg = ControllerConfig(scheme=Scheme.BASELINE, delay_mode=DelayMode.LITERAL)
    tr = run_in_process(sc, cfg, MOTOR, BENCH)
    i_d = tr["i_d"][tr.t > 0.05]
    spectrum = np.abs(np.fft.rfft(i_d - i_d.mean()))
    f = np.fft.rfftfreq(len(i_d), BENCH.T_s)
    assert f[np.argmax(spectrum)] == pytest.approx(1.0 / BENCH.T_s / 6.0, rel=0.03)
    two_step = run_in_process(sc, PRESETS["baseline_paper"], MOTOR, BENCH)
    assert np.ptp(i_d) > 3.0 * np.ptp(two_step["i_d"][two_step.t > 0.05])


def test_ideal_plant_without_delay_is_deadbeat() -> None:
    sc = replace(PAPER_SCENARIOS["nominal_1000"], duration=0.15)
    cfg = ControllerConfig(scheme=Scheme.BASELINE, delay_mode=DelayMode.NONE)
    m = sc.evaluate(run_in_process(sc, cfg, MOTOR, BENCH))
    assert m["stable"] is True
    assert m["iq_track_rms_a"] < 0.2


def test_runs_are_seeded_and_repeatable() -> None:
    sc = replace(PAPER_SCENARIOS["load_step"], duration=0.15)
    a = run_in_process(sc, PRESETS["improved"], MOTOR, BENCH)
    b = run_in_process(sc, PRESETS["improved"], MOTOR, BENCH)
    c = run_in_process(sc, PRESETS["improved"], MOTOR, replace(BENCH, seed=1))
    assert np.array_equal(a["i_q"], b["i_q"])
    assert not np.array_equal(a["i_q"], c["i_q"])


def test_rate_limits_leave_the_paper_rate_alone() -> None:
    for cfg in PRESETS.values():
        if cfg.rule is None:
            assert rate_limited(cfg, 1e-4) == cfg


@pytest.mark.parametrize("rate_hz", [2000.0])
@pytest.mark.parametrize("controller", list(PRESETS))
def test_every_preset_settles_at_the_rates_a_classic_can_bus_carries(
    rate_hz: float, controller: str
) -> None:
    bench = replace(BENCH, T_s=1.0 / rate_hz)
    sc = PAPER_SCENARIOS["speed_step"]
    m = sc.evaluate(run_in_process(sc, PRESETS[controller], MOTOR, bench))
    assert m["settling_s"] < 0.25
    sc = PAPER_SCENARIOS["inductance_2x"]
    assert sc.evaluate(run_in_process(sc, PRESETS[controller], MOTOR, bench))["stable"] is True


@pytest.mark.parametrize(("L", "R"), [(0.25, 0.5), (0.25, 2.0), (4.0, 0.5), (4.0, 2.0)])
@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_rule_based_presets_hold_over_plant_L_0p25_to_4x_and_R_0p5_to_2x(
    controller: str, L: float, R: float
) -> None:
    # The corners of the range at 1000 r/min, 5 N m. Deadbeat (the paper's presets) cannot:
    # at L = 0.25x its error poles are z^2 = 1 - 4. The ripple bound is 30 % of the load
    # current: a limit cycle held by the voltage limit passes the "stable" check alone.
    sc = replace(PAPER_SCENARIOS["nominal_1000"], plant=PlantRatios(L=L, R=R), duration=0.2)
    m = sc.evaluate(run_in_process(sc, PRESETS[controller], MOTOR, BENCH))
    assert m["stable"] is True
    assert m["iq_pp_a"] < 0.3 * m["iq_mean_a"]


@pytest.mark.parametrize(
    ("counts", "speed_rpm", "iq_ref_pp_max"),
    [(16384, 300.0, 0.5), (16384, 366.2109375, 1.2), (10000, 300.0, 1.0)],
    ids=["16384-300rpm", "16384-10-counts-per-period", "10000-300rpm"],
)
@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_encoder_quantisation_does_not_become_torque_ripple(
    controller: str, counts: int, speed_rpm: float, iq_ref_pp_max: float
) -> None:
    sc = replace(
        PAPER_SCENARIOS["nominal_1000"],
        speed_ref_rpm=Profile.constant(speed_rpm),
        tau_load=Profile.constant(0.0),
        duration=0.15,
    )
    bench = replace(BENCH, encoder=EncoderParams(counts_per_rev=counts))
    tr = run_in_process(sc, PRESETS[controller], MOTOR, bench)
    m = tr.t >= 0.05
    assert np.ptp(tr["i_q_ref"][m]) <= iq_ref_pp_max
    assert hf_rms(tr["u_q"][m], BENCH.T_s) <= 8.0
