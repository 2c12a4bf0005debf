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
