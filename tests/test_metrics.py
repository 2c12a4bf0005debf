"""Figures of merit on synthetic traces whose answers are known by construction."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from drive.host import SIGNALS, Trace
from sim_backend.experiments import metrics

T_S = 1e-4


def trace_of(t: np.ndarray, **cols: np.ndarray) -> Trace:
    zero = np.zeros_like(t)
    return Trace(t, zero * math.nan, {s: cols.get(s, zero) for s in SIGNALS})


def test_speed_step_first_order_with_overshoot() -> None:
    t = np.arange(0, 0.3, T_S)
    # 200 -> 400 at 0.05 s: a second-order response, overshoot 10 r/min, then exact.
    x = np.clip(t - 0.05, 0, None)
    w = np.where(
        t < 0.05,
        200.0,
        400.0 - 200.0 * np.exp(-x / 0.005) + 10.0 * np.sin(x / 0.01) * np.exp(-x / 0.02),
    )
    m = metrics.speed_step(trace_of(t, speed_rpm=w), 0.05, 400.0)
    assert m["overshoot_rpm"] == pytest.approx(float(np.max(w - 400.0)), rel=0.02)
    # Independent: the last time the 1 ms mean of the speed is out of +-2 r/min.
    assert 0.0 < m["settling_s"] < 0.25
    assert m["rise_s"] > 0


def test_settling_is_nan_when_never_settled() -> None:
    t = np.arange(0, 0.1, T_S)
    w = 400.0 + 5.0 * np.sin(2 * np.pi * 50 * t)
    m = metrics.speed_step(trace_of(t, speed_rpm=w), 0.0, 400.0)
    assert math.isnan(m["settling_s"])


def test_load_step_dip_rise_recovery() -> None:
    t = np.arange(0, 0.5, T_S)
    w = np.full_like(t, 300.0)
    on = (t >= 0.1) & (t < 0.3)
    w[on] -= (
        20.0 * np.exp(-(t[on] - 0.1) / 0.01) * np.sin(np.minimum((t[on] - 0.1) / 0.002, np.pi / 2))
    )
    off = t >= 0.3
    w[off] += (
        12.0
        * np.exp(-(t[off] - 0.3) / 0.01)
        * np.sin(np.minimum((t[off] - 0.3) / 0.002, np.pi / 2))
    )
    i_d = np.where((t > 0.1) & (t < 0.11), 0.4, 0.0)
    m = metrics.load_step(trace_of(t, speed_rpm=w, i_d=i_d), 0.1, 0.3, 300.0)
    # The 1 ms mean shaves a little off the raw extremes.
    assert m["dip_rpm"] == pytest.approx(float(np.max(300.0 - w[on])), rel=0.03)
    assert m["rise_rpm"] == pytest.approx(float(np.max(w[off] - 300.0)), rel=0.03)
    # |20 e^{-x/0.01}| < 2 after x = 0.01 ln 10 = 23 ms (plus the averaging).
    assert m["recovery_s"] == pytest.approx(0.01 * math.log(10), abs=0.002)
    assert m["id_pp_a"] == pytest.approx(0.4)


def test_steady_ripple_and_stability() -> None:
    t = np.arange(0, 0.3, T_S)
    i_q = 5.0 + 0.25 * np.sin(2 * np.pi * 500 * t)
    m = metrics.steady_ripple(
        trace_of(t, i_q=i_q, i_q_ref=np.full_like(t, 5.0), speed_rpm=np.full_like(t, 1000.0)),
        0.1,
        1000.0,
    )
    assert m["iq_pp_a"] == pytest.approx(0.5, rel=1e-3)
    assert m["iq_rms_ripple_a"] == pytest.approx(0.25 / math.sqrt(2), rel=1e-2)
    assert m["iq_track_rms_a"] == pytest.approx(0.25 / math.sqrt(2), rel=1e-2)
    assert m["stable"] is True
    growing = 5.0 + 0.01 * np.exp(t / 0.02) * np.sin(2 * np.pi * 2500 * t)
    m2 = metrics.steady_ripple(
        trace_of(t, i_q=growing, speed_rpm=np.full_like(t, 1000.0)), 0.1, 1000.0
    )
    assert m2["stable"] is False
    off = metrics.steady_ripple(trace_of(t, i_q=i_q, speed_rpm=np.full_like(t, 990.0)), 0.1, 1000.0)
    assert off["stable"] is False


def test_a_window_without_samples_is_unknown_and_not_stable() -> None:
    t = np.arange(0, 0.05, T_S)
    m = metrics.steady_ripple(trace_of(t, speed_rpm=np.full_like(t, 1000.0)), 0.1, 1000.0)
    assert m["stable"] is False
    assert math.isnan(m["iq_pp_a"])


def test_runs_stopped_before_their_events_give_unknown_figures() -> None:
    t = np.arange(0, 0.05, T_S)
    tr = trace_of(t, speed_rpm=np.full_like(t, 300.0))
    assert all(math.isnan(v) for v in metrics.speed_step(tr, 0.1, 400.0).values())
    assert all(math.isnan(v) for v in metrics.load_step(tr, 0.1, 0.3, 300.0).values())


def test_hf_rms_removes_the_course_and_keeps_the_chatter() -> None:
    k = np.arange(400)
    ramp = 3.0 + 0.01 * k
    assert metrics.hf_rms(ramp, 1e-4) == pytest.approx(0.0, abs=1e-12)
    # An alternating +-1: 11 centred samples hold six of the opposite sign, so the mean is
    # -(-1)^k / 11 and the residual (-1)^k (1 + 1/11).
    assert metrics.hf_rms(ramp + (-1.0) ** k, 1e-4) == pytest.approx(12.0 / 11.0, rel=1e-12)


@pytest.mark.parametrize(
    ("error_rpm", "stable"),
    [
        # A dip the host was not told about, recovered: decays.
        (lambda t: -300.0 * np.exp(-(t - 0.15) / 0.005) * (t >= 0.15), True),
        # The same dip again late in the window, recovering in its last eighth.
        (lambda t: -300.0 * np.exp(-(t - 0.26) / 0.003) * (t >= 0.26), True),
        # A limit cycle of 10 r/min amplitude, sustained.
        (lambda t: 10.0 * np.sin(2 * np.pi * 40.0 * t), False),
        # One of 3 r/min, and a fast wobble of 20 r/min (a jittery bus, the estimate's
        # noise): the loop holds the speed.
        (lambda t: 3.0 * np.sin(2 * np.pi * 40.0 * t), True),
        (lambda t: 20.0 * np.sin(2 * np.pi * 1000.0 * t), True),
        # A growing oscillation, and a divergence.
        (lambda t: 0.5 * np.exp(t / 0.05) * np.sin(2 * np.pi * 40.0 * t), False),
        (lambda t: -2e4 * (t - 0.1) ** 2, False),
    ],
    ids=["dip", "late_dip", "limit_cycle", "small_cycle", "wobble", "growing", "diverging"],
)
def test_stability_is_judged_by_the_speed_error_envelope(
    error_rpm: Callable[[np.ndarray], np.ndarray], stable: bool
) -> None:
    t = np.arange(0, 0.3, T_S)
    speed = 1000.0 + error_rpm(t)
    m = metrics.steady_ripple(trace_of(t, i_q=np.full_like(t, 5.0), speed_rpm=speed), 0.1, 1000.0)
    assert m["stable"] is stable
