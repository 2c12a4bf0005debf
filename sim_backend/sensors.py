"""The simulated sensors: phase-current ADC channels and the rotor-shaft encoder.

Both are deterministic given their ``random.Random`` (noise) and their inputs, so that a
scenario and a seed give the same numbers on every run.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from math import cos, floor, log, sin, sqrt

from drive.control import EncoderParams

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class CurrentSensorParams:
    """Current sensor and ADC of phases a and b.

    The defaults describe a common inverter board: Hall or shunt sensors spanning +-50 A
    (3.5 times the rated 14.3 A of Table 1's motor) on a 12-bit ADC, so one LSB is 24.4 mA, with
    20 mA rms of analogue noise (about one LSB, typical of a switching power stage) and no offset
    (the board calibrates it at standstill; set ``offset_a``/``offset_b`` to study the remainder).

    Parameters
    ----------
    full_scale : float
        Measuring range +-full_scale, A; readings saturate there.
    bits : int or None
        ADC resolution; ``None`` disables quantisation.
    noise_rms : float
        Standard deviation of the white Gaussian noise added before the ADC, A (0 disables).
    offset_a, offset_b : float
        Offset of each channel, A, added before the ADC.
    """

    full_scale: float = 50.0
    bits: int | None = 12
    noise_rms: float = 0.02
    offset_a: float = 0.0
    offset_b: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.full_scale) and self.full_scale > 0):
            raise ValueError(
                f"full_scale must be a positive finite number, got {self.full_scale!r}"
            )
        if self.bits is not None and (int(self.bits) != self.bits or not 1 <= self.bits <= 32):
            raise ValueError(f"bits must be an integer in [1, 32] or None, got {self.bits!r}")
        if not (math.isfinite(self.noise_rms) and self.noise_rms >= 0):
            raise ValueError(
                f"noise_rms must be a non-negative finite number, got {self.noise_rms!r}"
            )
        for name in ("offset_a", "offset_b"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be a finite number, got {getattr(self, name)!r}")

    @property
    def lsb(self) -> float:
        """Current of one ADC step, A (0 without quantisation)."""
        return 0.0 if self.bits is None else 2.0 * self.full_scale / 2**self.bits

    @classmethod
    def ideal(cls) -> CurrentSensorParams:
        """No noise, no quantisation, no offset (the +-50 A range still saturates)."""
        return cls(bits=None, noise_rms=0.0)


class CurrentSensor:
    """Samples phase currents a and b through the sensor and ADC model.

    Parameters
    ----------
    params : CurrentSensorParams
        Range, resolution, noise and offsets.
    rng : random.Random
        Source of the noise; owned by the caller so that one seed drives a whole bench.
    """

    def __init__(self, params: CurrentSensorParams, rng: random.Random) -> None:
        self.params = params
        self._rng = rng
        self._uniform = rng.random
        self._fs = params.full_scale
        self._offset_a = params.offset_a
        self._offset_b = params.offset_b
        self._sigma = params.noise_rms
        if params.bits is None:
            self._lsb = 0.0
            self._inv_lsb = 0.0
            self._code_min = self._code_max = 0
        else:
            self._lsb = params.lsb
            self._inv_lsb = 1.0 / params.lsb
            # Mid-tread two's-complement ADC: codes -2^(n-1) .. 2^(n-1) - 1, zero reads zero.
            self._code_min = -(2 ** (params.bits - 1))
            self._code_max = 2 ** (params.bits - 1) - 1

    def sample(self, i_a: float, i_b: float) -> tuple[float, float]:
        """Measured (i_a, i_b), A, of the true phase currents i_a, i_b (A).

        Each call draws new noise: one Box-Muller pair gives both channels (independent, exactly
        Gaussian), at a fifth of the cost of two ``random.gauss`` calls.
        """
        x_a = i_a + self._offset_a
        x_b = i_b + self._offset_b
        sigma = self._sigma
        if sigma:
            rnd = self._uniform
            r = sigma * sqrt(-2.0 * log(1.0 - rnd()))
            phi = TWO_PI * rnd()
            x_a += r * cos(phi)
            x_b += r * sin(phi)
        lsb = self._lsb
        if lsb:
            k = self._inv_lsb
            lo = self._code_min
            hi = self._code_max
            c_a = floor(x_a * k + 0.5)
            c_b = floor(x_b * k + 0.5)
            c_a = hi if c_a > hi else (lo if c_a < lo else c_a)
            c_b = hi if c_b > hi else (lo if c_b < lo else c_b)
            return c_a * lsb, c_b * lsb
        fs = self._fs
        return (
            fs if x_a > fs else (-fs if x_a < -fs else x_a),
            fs if x_b > fs else (-fs if x_b < -fs else x_b),
        )


class Encoder:
    """Absolute encoder of a mechanical turn, consistent with ``EncoderParams.theta_e``.

    Parameters
    ----------
    params : EncoderParams
        Counts per turn and the electrical angle ``offset`` (rad) of count 0.
    p : int
        Pole pairs of the motor on the shaft.

    Notes
    -----
    ``EncoderParams.theta_e`` reads ``theta_e = p 2 pi count / cpr + offset``. The encoder's zero
    therefore sits at the mechanical angle ``offset / p`` (one of the p equivalent choices; this one
    makes the encoder's mechanical angle ``theta_m - offset / p``), and

        count = floor(((theta_m - offset / p) mod 2 pi) cpr / 2 pi),

    so that ``theta_e(count, p)`` equals ``p theta_m`` minus at most one count's electrical angle
    ``p 2 pi / cpr`` (truncation, as a real counter does).
    """

    def __init__(self, params: EncoderParams, p: int) -> None:
        if int(p) != p or p < 1:
            raise ValueError(f"p must be a positive integer, got {p!r}")
        self.params = params
        self.p = int(p)
        self._cpr = params.counts_per_rev
        self._scale = params.counts_per_rev / TWO_PI
        self._zero = params.offset / p
        self._slip = 0
        self._pending = 0

    def count(self, theta_m: float) -> int:
        """Count in [0, counts_per_rev) at the mechanical angle theta_m (rad)."""
        c = floor(((theta_m - self._zero) % TWO_PI) * self._scale) + self._slip
        if self._pending:
            c += self._pending
            self._pending = 0
        # The modulo also folds the rare float case (x mod 2 pi) * scale == cpr back to 0.
        return c % self._cpr

    def glitch(self, jump: int, *, persistent: bool = False) -> None:
        """Inject a count error for fault tests.

        Parameters
        ----------
        jump : int
            Counts added to the reading.
        persistent : bool
            False: only the next reading is off (a noise spike on the line). True: every reading
            from now on is off (lost or extra pulses of an incremental encoder).
        """
        if persistent:
            self._slip += int(jump)
        else:
            self._pending += int(jump)

    def clear_glitches(self) -> None:
        """Remove pending and persistent count errors."""
        self._slip = 0
        self._pending = 0
