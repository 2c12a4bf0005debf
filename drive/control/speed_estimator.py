"""Speed from encoder counts: a type-2 tracking observer (a PLL on the rotor angle).

A 16384-count encoder sampled at 10 kHz resolves speed only in steps of one count per period,
2 pi / 16384 / 1e-4 s = 3.8 rad/s (37 r/min): differencing is useless and the host must
estimate. The loop has zero steady-state error at constant speed and filters the quantisation
with its bandwidth.
"""

from __future__ import annotations

import math

from drive.control.transforms import wrap_angle
from drive.control.tuning import SpeedEstimatorTuning

TWO_PI = 2.0 * math.pi


class SpeedEstimator:
    """Critically damped type-2 tracking loop on the mechanical angle.

    theta_hat(k+1) = theta_hat(k) + T_s (w_hat(k) + k1 e(k)), w_hat(k+1) = w_hat(k) + T_s k2 e(k),
    with e the wrapped angle error, k1 = 2 w_b and k2 = w_b^2 (characteristic polynomial
    (s + w_b)^2 in continuous time).

    Parameters
    ----------
    tuning : SpeedEstimatorTuning
        Loop bandwidth.
    T_s : float
        Sampling period, s.
    """

    def __init__(self, tuning: SpeedEstimatorTuning, T_s: float) -> None:
        self.tuning = tuning
        self.T_s = T_s
        self._k1_ts = 2.0 * tuning.bandwidth * T_s
        self._k2_ts = tuning.bandwidth**2 * T_s
        self.theta_hat = 0.0
        self.w_m = 0.0

    def reset(self, theta_m: float, w_m: float = 0.0) -> None:
        """Start tracking from a known angle (rad) and speed (rad/s)."""
        self.theta_hat = theta_m % TWO_PI
        self.w_m = w_m

    def update(self, theta_m: float) -> float:
        """Take the angle measured at t_k (rad) and return the speed estimate (rad/s)."""
        theta_hat = self.theta_hat
        w_m = self.w_m
        err = wrap_angle(theta_m - theta_hat)
        # Forward Euler of the continuous loop: a double pole at 1 - w_b T_s.
        self.theta_hat = (theta_hat + self.T_s * w_m + self._k1_ts * err) % TWO_PI
        w_m += self._k2_ts * err
        self.w_m = w_m
        return w_m

    def predict(self) -> None:
        """Advance one period without a measurement (a lost Feedback frame)."""
        self.theta_hat = (self.theta_hat + self.T_s * self.w_m) % TWO_PI


class EstimateLag:
    """How far the estimate lags a shaft that follows a planned acceleration, rad/s.

    ``SpeedEstimator``'s error equations (angle error e = theta - theta_hat, speed error
    w - w_hat before the update) driven by the planned acceleration alone: linear, so the lag
    is the plan's at any speed. Under a steady ramp it settles at a (2 / w_b - 1.5 T_s) after
    the update (``position_control.estimate_lag_s``); through a jerk phase it is 3 j / w_b^2
    less, and it takes about 2 / w_b to build after each change of jerk, which the steady
    figure misses.

    Parameters
    ----------
    tuning : SpeedEstimatorTuning
        The estimator's bandwidth.
    T_s : float
        Sampling period, s.
    """

    def __init__(self, tuning: SpeedEstimatorTuning, T_s: float) -> None:
        self.T_s = T_s
        self._k1 = 1.0 - 2.0 * tuning.bandwidth * T_s
        self._k2_ts = tuning.bandwidth**2 * T_s
        self.e_theta = 0.0
        self.e_w = 0.0

    def reset(self) -> None:
        """No lag: the shaft and the estimate start together."""
        self.e_theta = 0.0
        self.e_w = 0.0

    def step(self, a_m: float) -> float:
        """The lag of this period's estimate (after ``SpeedEstimator.update``) behind the
        shaft at the sample, rad/s; then the period's planned acceleration ``a_m`` (rad/s^2,
        held until the next sample) moves the errors on."""
        e_theta = self.e_theta
        lag = self.e_w - self._k2_ts * e_theta
        T_s = self.T_s
        self.e_theta = self._k1 * e_theta + T_s * self.e_w + 0.5 * T_s * T_s * a_m
        self.e_w = lag + T_s * a_m
        return lag
