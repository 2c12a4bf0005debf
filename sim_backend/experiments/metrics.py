"""Figures of merit of the paper's experiments, computed from a run's trace.

They use what the host itself sees (estimated speed, measured currents), so that the same
numbers come out of a simulation, a run over the bus and a run on a real bench. The speed is
averaged over 1 ms before the +-2 r/min band checks, as an oscilloscope's averaging would: the
estimate of a 16384-count encoder carries about 0.5 r/min rms of quantisation noise.
"""

from __future__ import annotations

import math

import numpy as np

from drive.host import Trace

BAND_RPM = 2.0
"""Settling band of docs/design.md, r/min."""
AVERAGE_S = 1e-3
"""Averaging window of the speed for band checks, s."""
MIN_HOLD_S = 0.02
"""A speed counts as settled only if it then stays in the band this long before the window ends."""
STABILITY_WINDOWS = 8
"""Successive parts of a steady window whose error envelopes judge stability (docs/control.md)."""
STABILITY_AVERAGE_S = 5e-3
"""Averaging of the speed for the stability envelope, s: it keeps a speed loop's oscillation
(a 40 Hz one loses 6 %) and drops the estimate's noise and a jittery bus's period-to-period
wobble."""
LIMIT_CYCLE_RPM = 5.0
"""rms of the averaged speed error that a sustained envelope must exceed to be instability,
r/min: an oscillation of 7 r/min amplitude, or an offset of 5 r/min."""
DECAY = 0.5
"""An envelope that ends below this fraction of its largest earlier part is decaying."""
POSITION_BAND_TURN = 0.001
"""Settling band of a position move, turn."""
POSITION_KEYS = (
    "following_error_max_turn",
    "following_error_rms_turn",
    "settling_s",
    "overshoot_turn",
    "final_error_turn",
)
"""The figures of a position move (``position_move``)."""
HOLD_KEYS = ("deviation_peak_mrad", "recovery_s")
"""The figures of a position held against a load step (``position_hold``)."""
SPEED_CHANGE_KEYS = (
    "following_error_max_true_rpm",
    "following_error_rms_true_rpm",
    "overshoot_true_rpm",
    "settling_true_s",
)
"""The figures of a planned speed change (``speed_change``), from the true shaft speed."""
TORQUE_STEADY_AFTER_S = 0.04
"""When a torque step's steady window opens after the step, s: the current loop has risen
(Table 1's motor: 3 ms at 10 kHz, up to 17 ms at 2 kHz) and the flux estimate has had the
speed's rise to converge on (docs/control.md, "Torque mode accuracy")."""
TORQUE_KEYS = ("torque_error_percent_rated", "torque_rise_s")
"""The figures of a torque step (``torque_step``)."""
STEADY_S = 0.05
"""Length of the steady window the i_q reference's noise is measured over, s."""
START_S = 0.01
"""How long after a run's start the steady window may open, s: the loops start on the
initial state, the estimator's transient is over by then."""


def smoothed_speed(trace: Trace, window_s: float = AVERAGE_S) -> np.ndarray:
    """The speed estimate averaged over ``window_s`` (a causal moving mean), r/min."""
    dt = float(trace.t[1] - trace.t[0]) if len(trace) > 1 else 1.0
    n = max(1, round(window_s / dt))
    w = trace["speed_rpm"]
    c = np.cumsum(np.concatenate(([0.0], w)))
    out = np.empty_like(w)
    out[n - 1 :] = (c[n:] - c[:-n]) / n
    out[: n - 1] = c[1:n] / np.arange(1, n)
    return out


def hf_rms(x: np.ndarray, dt: float, window_s: float = AVERAGE_S) -> float:
    """rms of a signal minus its centred moving mean over ``window_s``: its high-frequency part.

    What a period-to-period chatter adds on top of the signal's own course (the quantisation
    noise a speed loop passes into u_q or i_q); the edges, where the window is incomplete, are
    left out. The window spans at least three samples (at 1 kHz a 1 ms window would hold one
    sample and leave nothing).
    """
    n = max(3, round(window_s / dt))
    half = n // 2
    if len(x) <= 2 * half + 1:
        return math.nan
    k = 2 * half + 1
    c = np.cumsum(np.concatenate(([0.0], x)))
    mean = (c[k:] - c[:-k]) / k
    return float(np.sqrt(np.mean((x[half : len(x) - half] - mean) ** 2)))


def iq_ref_rms(trace: Trace, t0: float, t1: float) -> float:
    """rms of the i_q reference about its mean over [t0, t1), A: the torque-current noise the
    speed estimate's quantisation makes in steady state (NaN for an empty window)."""
    m = (trace.t >= t0) & (trace.t < t1)
    if not m.any():
        return math.nan
    return float(np.std(trace["i_q_ref"][m]))


def time_back_in_band(t: np.ndarray, err: np.ndarray, t0: float, t1: float) -> float:
    """Time from t0 until |err| stays within the band up to t1, s.

    NaN if it never does, or if it is back in the band for less than ``MIN_HOLD_S`` before
    the window ends: a signal caught inside the band by the end of the record has not settled.
    """
    m = (t >= t0) & (t < t1)
    tt = t[m]
    out = np.abs(err[m]) > BAND_RPM
    if not out.any():
        return 0.0
    last = int(np.nonzero(out)[0][-1])
    if last == len(tt) - 1 or tt[-1] - tt[last + 1] < MIN_HOLD_S:
        return math.nan
    return float(tt[last + 1] - t0)


def speed_step(trace: Trace, t_step: float, target_rpm: float) -> dict[str, float]:
    """Overshoot and settling of a speed step (Fig. 9).

    Returns overshoot_rpm (largest excursion beyond the new reference), settling_s (from the
    step until the speed stays within +-2 r/min) and rise_s (10 % to 90 %).
    """
    t = trace.t
    after = t >= t_step
    if int(after.sum()) < 2:
        return dict.fromkeys(("overshoot_rpm", "settling_s", "rise_s"), math.nan)
    w = smoothed_speed(trace)
    before = w[(t < t_step) & (t >= t_step - 0.02)]
    start = float(before.mean()) if before.size else float(w[0])
    direction = 1.0 if target_rpm >= start else -1.0
    overshoot = max(0.0, float(np.max(direction * (w[after] - target_rpm))))
    settling = time_back_in_band(t, w - target_rpm, t_step, float(t[-1]) + 1.0)
    span = target_rpm - start
    progress = (w[after] - start) / span if span else np.ones(int(after.sum()))
    ta = t[after]
    i10 = np.argmax(progress >= 0.1)
    i90 = np.argmax(progress >= 0.9)
    return {
        "overshoot_rpm": overshoot,
        "settling_s": settling,
        "rise_s": float(ta[i90] - ta[i10]),
    }


def speed_change(
    t: np.ndarray,
    w_rpm: np.ndarray,
    ref_rpm: np.ndarray,
    window: tuple[float, float, float],
    target_rpm: float,
) -> dict[str, float]:
    """Following error, overshoot and settling of a planned speed change (r/min, s).

    ``w_rpm`` is the shaft's speed and ``ref_rpm`` the planned reference at ``t``; ``window``
    is (start, end, next): the change ramps over [start, end] to ``target_rpm`` and holds
    until ``next`` (the next change, or the end of the record). The following error
    (reference - speed) is judged over [start, end]: its largest magnitude and its rms;
    overshoot_true_rpm is the largest excursion beyond the target in the change's direction
    over [start, next); settling_true_s the time from ``end`` until the speed stays within
    ``BAND_RPM`` of the target up to ``next`` (``time_back_in_band``). All NaN when the
    record ends before ``end``.
    """
    start, end, nxt = window
    if len(t) < 2 or t[-1] < end:
        return dict.fromkeys(SPEED_CHANGE_KEYS, math.nan)
    during = (t >= start) & (t <= end)
    err = ref_rpm[during] - w_rpm[during]
    held = (t >= start) & (t < nxt)
    direction = 1.0 if target_rpm >= float(ref_rpm[during][0]) else -1.0
    return {
        "following_error_max_true_rpm": float(np.max(np.abs(err))),
        "following_error_rms_true_rpm": float(np.sqrt(np.mean(err**2))),
        "overshoot_true_rpm": max(0.0, float(np.max(direction * (w_rpm[held] - target_rpm)))),
        "settling_true_s": time_back_in_band(t, w_rpm - target_rpm, end, nxt),
    }


def load_step(
    trace: Trace, t_on: float, t_off: float, ref_rpm: float, id_window_s: float = 0.05
) -> dict[str, float]:
    """Dip, rise and recovery of a load applied at t_on and removed at t_off (Figs. 10, 11).

    Returns dip_rpm and rise_rpm (largest deviations after loading and after unloading),
    recovery_s (from loading until the speed stays within +-2 r/min before t_off), id_pp_a
    (the largest peak-to-peak i_d within ``id_window_s`` of either load change) and iq_pp_a
    likewise for i_q beyond its step.
    """
    t = trace.t
    on = (t >= t_on) & (t < t_off)
    off = t >= t_off
    if not on.any():
        return dict.fromkeys(("dip_rpm", "rise_rpm", "recovery_s", "id_pp_a"), math.nan)
    w = smoothed_speed(trace)
    i_d = trace["i_d"]
    id_pp = 0.0
    for tc in (t_on, t_off):
        win = (t >= tc) & (t < tc + id_window_s)
        if win.any():
            id_pp = max(id_pp, float(np.ptp(i_d[win])))
    return {
        "dip_rpm": float(ref_rpm - np.min(w[on])),
        "rise_rpm": float(np.max(w[off]) - ref_rpm) if off.any() else math.nan,
        "recovery_s": time_back_in_band(t, w - ref_rpm, t_on, t_off),
        "id_pp_a": id_pp,
    }


def sustained(envelope: list[float], floor: float) -> bool:
    """Whether an error envelope, part by part, ends above ``floor`` without decaying.

    Sustained or growing: the last two parts are above ``floor`` and the last is above
    ``DECAY`` times the largest earlier part. A disturbance followed by a recovery (a load step
    the host was not told about) decays, or is over within a part; a limit cycle or a
    divergence is neither.
    """
    last = envelope[-1]
    return min(envelope[-2:]) > floor and len(envelope) > 1 and last > DECAY * max(envelope[:-1])


def steady_ripple(trace: Trace, t_from: float, ref_rpm: float) -> dict[str, float | bool]:
    """Current ripple and stability in steady state (Fig. 7).

    Returns iq_pp_a (peak-to-peak i_q), iq_rms_ripple_a (rms of i_q about its mean), iq_mean_a,
    id_pp_a, iq_track_rms_a (rms of i_q(k) - i_q_ref(k-2): the current loop's own error, apart
    from the speed loop's noise in its reference; the deadbeat target is two periods ahead),
    speed_pp_rpm, speed_error_rpm (mean speed minus reference) and stable. Stable means
    finite, and neither error envelope ``sustained`` over the window's ``STABILITY_WINDOWS``
    parts: the rms of the 5 ms mean speed minus the reference, above ``LIMIT_CYCLE_RPM`` (a
    limit cycle, a divergence, a speed the saturated loop cannot hold), nor the period-to-period
    chatter of i_q (``hf_rms``), above 1.5 times its first part's plus 50 mA (a current loop
    going unstable).
    """
    m = trace.t >= t_from
    if int(m.sum()) < 3:
        # Nothing to judge (a run stopped early): every figure unknown, and not stable.
        keys = ("iq_pp_a", "iq_rms_ripple_a", "iq_mean_a", "id_pp_a", "iq_track_rms_a")
        unknown: dict[str, float | bool] = dict.fromkeys(keys, math.nan)
        unknown.update(speed_pp_rpm=math.nan, speed_error_rpm=math.nan, stable=False)
        return unknown
    track = trace["i_q"][2:] - trace["i_q_ref"][:-2]
    track = track[m[2:]]
    i_q = trace["i_q"][m]
    i_d = trace["i_d"][m]
    w = trace["speed_rpm"][m]
    finite = bool(np.all(np.isfinite(i_q)) and np.all(np.isfinite(w)))
    err = float(np.mean(w) - ref_rpm) if finite else math.nan
    return {
        "iq_pp_a": float(np.ptp(i_q)),
        "iq_rms_ripple_a": float(np.std(i_q)),
        "iq_mean_a": float(np.mean(i_q)),
        "id_pp_a": float(np.ptp(i_d)),
        "iq_track_rms_a": float(np.sqrt(np.mean(track**2))),
        "speed_pp_rpm": float(np.ptp(w)),
        "speed_error_rpm": err,
        "stable": finite and _holds(trace, m, i_q, ref_rpm),
    }


def _holds(trace: Trace, m: np.ndarray, i_q: np.ndarray, ref_rpm: float) -> bool:
    # Part by part over the window: the speed error's rms and the current's chatter.
    dt = float(trace.t[1] - trace.t[0])
    n = min(STABILITY_WINDOWS, len(i_q) // 3)
    e_w = smoothed_speed(trace, STABILITY_AVERAGE_S)[m] - ref_rpm
    speed_env = [float(np.sqrt(np.mean(x**2))) for x in np.array_split(e_w, n)]
    chatter = [hf_rms(x, dt) for x in np.array_split(i_q, n)]
    chatter = [0.0 if math.isnan(c) else c for c in chatter]
    return not (
        sustained(speed_env, LIMIT_CYCLE_RPM) or sustained(chatter, 1.5 * chatter[0] + 0.05)
    )


def position_move(
    t: np.ndarray, theta: np.ndarray, theta_ref: np.ndarray, t_start: float, t_end: float
) -> dict[str, float]:
    """Following error, settling, overshoot and final error of a move (turn, s).

    ``theta`` is the shaft's angle and ``theta_ref`` the move's reference at ``t``, rad, the
    reference arriving at rest at ``t_end`` on its last value, the target. The following error
    (reference - angle) is judged over [t_start, t_end]: its largest magnitude and its rms;
    settling_s is the time from t_end until the angle stays within ``POSITION_BAND_TURN`` of
    the target (NaN if it is still outside at the end of the record); overshoot_turn the
    largest excursion past the target in the move's direction; final_error_turn the target
    minus the last angle. All NaN when the record ends before t_end.
    """
    if len(t) < 2 or t[-1] < t_end:
        return dict.fromkeys(POSITION_KEYS, math.nan)
    turn = 2.0 * math.pi
    err = (theta_ref - theta) / turn
    during = (t >= t_start) & (t <= t_end)
    target = float(theta_ref[-1])
    direction = 1.0 if target >= float(theta_ref[0]) else -1.0
    after = t >= t_end
    settling = _time_to_stay_within(
        t[after], np.abs(target - theta[after]), turn * POSITION_BAND_TURN, t_end
    )
    return {
        "following_error_max_turn": float(np.max(np.abs(err[during]))),
        "following_error_rms_turn": float(np.sqrt(np.mean(err[during] ** 2))),
        "settling_s": settling,
        "overshoot_turn": max(0.0, float(np.max(direction * (theta - target))) / turn),
        "final_error_turn": float(target - theta[-1]) / turn,
    }


def position_hold(t: np.ndarray, theta: np.ndarray, target: float, t_on: float) -> dict[str, float]:
    """Peak deviation and recovery of a position held against a load applied at ``t_on``.

    ``theta`` is the shaft's angle at ``t`` and ``target`` the held position, rad.
    deviation_peak_mrad is the largest |target - theta| from ``t_on`` on, mrad; recovery_s the
    time from ``t_on`` until the angle stays within ``POSITION_BAND_TURN`` of the target (0 if
    it never leaves, NaN if it is still outside at the end of the record). Both NaN when the
    record ends before ``t_on``.
    """
    on = t >= t_on
    if int(on.sum()) < 2:
        return dict.fromkeys(HOLD_KEYS, math.nan)
    dev = np.abs(target - theta[on])
    return {
        "deviation_peak_mrad": 1e3 * float(np.max(dev)),
        "recovery_s": _time_to_stay_within(t[on], dev, 2.0 * math.pi * POSITION_BAND_TURN, t_on),
    }


def _time_to_stay_within(t: np.ndarray, dev: np.ndarray, band: float, t0: float) -> float:
    """Time from ``t0`` until ``dev`` (>= 0, at ``t``) stays within ``band``: 0 if it never
    leaves it, NaN if it is outside at the last sample."""
    off = dev > band
    if not off.any():
        return 0.0
    if off[-1]:
        return math.nan
    return float(t[int(np.nonzero(off)[0][-1]) + 1] - t0)


def torque_step(
    t: np.ndarray, tau: np.ndarray, tau_ref: float, t_step: float, rated_nm: float
) -> dict[str, float]:
    """Steady error and rise of a torque step from 0 to ``tau_ref`` at ``t_step`` (N m, s).

    ``tau`` is the shaft's torque at ``t``, N m. torque_error_percent_rated is the largest
    |tau_ref - tau| from ``TORQUE_STEADY_AFTER_S`` after the step to the end of the record, in
    % of ``rated_nm``; torque_rise_s the time from the step until tau first reaches 90 % of
    tau_ref (NaN if it never does). Both NaN when the record ends before the window opens.
    """
    steady = t >= t_step + TORQUE_STEADY_AFTER_S
    if int(steady.sum()) < 2 or tau_ref == 0.0:
        return dict.fromkeys(TORQUE_KEYS, math.nan)
    after = t >= t_step
    reached = np.nonzero(tau[after] / tau_ref >= 0.9)[0]
    return {
        "torque_error_percent_rated": float(
            100.0 * np.max(np.abs(tau_ref - tau[steady])) / rated_nm
        ),
        "torque_rise_s": float(t[after][reached[0]] - t_step) if reached.size else math.nan,
    }
