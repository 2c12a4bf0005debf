"""Load stiffness against torque-current noise: ``iq_ref_rms_a`` in every scenario of the
paper's experiments, and the Pareto sweep's estimator options offered to both schemes."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from benchmarks import pareto
from drive.control import PRESETS, MotorParams
from drive.files import Profile
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, run_experiments, steady_window

MOTOR = MotorParams()
BENCH = BenchConfig()


@pytest.fixture(scope="module")
def load_step() -> tuple[dict[str, dict[str, float | bool]], dict[str, np.ndarray]]:
    """The paper's load step (Fig. 10) of both rule-based presets, in process."""
    sc = PAPER_SCENARIOS["load_step"]
    presets = {c: PRESETS[c] for c in ("baseline", "improved")}
    result = run_experiments([sc], presets, MOTOR, BENCH)
    traces = result.traces[sc.name]
    steady = {c: tr["i_q_ref"][(tr.t >= 0.05) & (tr.t < 0.1)] for c, tr in traces.items()}
    return result.metrics[sc.name], steady


def test_the_load_step_reports_the_noise_of_its_steady_state_before_the_load(
    load_step: tuple[dict[str, dict[str, float | bool]], dict[str, np.ndarray]],
) -> None:
    metrics, steady = load_step
    for c, m in metrics.items():
        # the 50 ms at 300 r/min without load before the load comes on at 0.1 s
        assert m["iq_ref_rms_a"] == pytest.approx(float(np.std(steady[c])), rel=1e-12), c
        assert 0.0 < float(m["iq_ref_rms_a"]) < 0.1, c


def test_the_stiffness_and_noise_of_both_schemes_at_10_khz_are_what_docs_control_md_says(
    load_step: tuple[dict[str, dict[str, float | bool]], dict[str, np.ndarray]],
) -> None:
    """Table 1's motor, 10 kHz, 16,384 counts, 5 N m at 300 r/min, the true speed: the
    figures docs/control.md ("Load stiffness at equal noise") quotes, to within 3 %."""
    metrics, _ = load_step
    quoted = {
        "baseline": (40.8, 0.0213, 0.0228),
        "improved": (34.8, 0.0094, 0.0441),
    }
    for c, (dip, recovery, noise) in quoted.items():
        m = metrics[c]
        assert float(m["dip_true_rpm"]) == pytest.approx(dip, rel=0.03), c
        assert float(m["recovery_true_s"]) == pytest.approx(recovery, rel=0.03), c
        assert float(m["iq_ref_rms_a"]) == pytest.approx(noise, rel=0.03), c


def test_a_ripple_scenario_measures_its_own_window_and_a_step_the_one_before_it() -> None:
    assert steady_window(PAPER_SCENARIOS["nominal_1000"]) == (0.1, 0.3)
    assert steady_window(PAPER_SCENARIOS["load_step"]) == pytest.approx((0.05, 0.1))
    assert steady_window(PAPER_SCENARIOS["speed_step"]) == pytest.approx((0.01, 0.05))


def test_a_scenario_whose_window_is_empty_reports_nan() -> None:
    sc = replace(
        PAPER_SCENARIOS["speed_step"],
        speed_ref_rpm=Profile.steps([(0.0, 200.0), (0.005, 400.0)]),
        events=(0.005,),
        duration=0.02,
    )
    result = run_experiments([sc], {"baseline": PRESETS["baseline"]}, MOTOR, BENCH)
    assert math.isnan(float(result.metrics[sc.name]["baseline"]["iq_ref_rms_a"]))


def test_the_pareto_sweep_offers_both_schemes_the_same_estimators() -> None:
    for alpha_s in pareto.SPEEDS:
        by_scheme: dict[str, set[float | None]] = {"baseline": set(), "improved": set()}
        for preset, bw, _ in pareto.tunings(alpha_s):
            by_scheme[preset].add(bw.estimator)
        assert by_scheme["baseline"] == by_scheme["improved"] == set(pareto.estimators(alpha_s))
    # where ADRC's ESO needs a faster estimator than the rule's, the PI gets it too
    assert any(e is not None for e in pareto.estimators(500.0))
