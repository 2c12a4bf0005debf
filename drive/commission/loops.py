"""The two small controllers commissioning needs: a PI current loop and a PI speed loop.

Deliberately simple and tuned only from what has been found so far: commissioning runs before
the paper's controllers can be tuned (they need the very parameters being measured).
"""

from __future__ import annotations

import math


class CurrentLoop:
    """PI current control in a rotating frame (the rotor's dq frame, or any chosen angle),
    designed in discrete time for the sampling period and the one-period computation delay.

    The R-L load sampled with a zero-order hold is ``i(k+1) = a i(k) + (1 - a) u / R`` with
    ``a = exp(-R T_s / L)``, and the voltage computed from the samples of t_k acts from
    t_(k+1): ``G(z) = (1 - a) / (R z (z - a))``. The PI ``C(z) = g (z - a) / (z - 1)`` cancels
    the load's pole, so the loop is ``K / (z (z - 1))`` with ``K = g (1 - a) / R`` and the
    closed loop ``K / (z^2 - z + K)``: two real poles ``p`` and ``1 - p`` for ``K = p (1 - p)
    <= 1/4``, and no zero, so a reference step never overshoots. The slower pole is placed at
    ``exp(-w_c T_s)``, but never faster than 1/2 (the double pole at ``K = 1/4``), which is
    what a low rate can do: at 1 kHz the loop settles in about 8 periods whatever ``w_c``.

    With estimates off by a few per cent the poles move a little and stay real. The caller
    turns the output back to alpha-beta at the frame angle of the middle of the period it acts
    over, ``theta_k + 1.5 w_e T_s`` (see ``advance``).

    Parameters
    ----------
    R, L : float
        Resistance (ohm) and inductance (H) found so far.
    T_s : float
        Sampling period, s.
    bandwidth : float
        ``w_c``, rad/s: the slower closed-loop pole where the rate allows it.
    """

    def __init__(self, R: float, L: float, T_s: float, bandwidth: float) -> None:
        a = math.exp(-R * T_s / L)
        p = max(0.5, math.exp(-bandwidth * T_s))
        g = p * (1.0 - p) * R / (1.0 - a)
        # u = k_p e + x, x += k_i_ts e: C(z) = (k_p + k_i_ts) (z - k_p / (k_p + k_i_ts)) / (z - 1).
        self.k_p = g * a
        self.k_i_ts = g * (1.0 - a)
        self.x_d = 0.0
        self.x_q = 0.0

    def reset(self, u_d: float = 0.0, u_q: float = 0.0) -> None:
        """Start with the integrators holding a voltage (V): a bumpless hand-over."""
        self.x_d = u_d
        self.x_q = u_q

    def step(
        self,
        i_d: float,
        i_q: float,
        i_d_ref: float,
        i_q_ref: float,
        u_lim: float,
        ff_d: float = 0.0,
        ff_q: float = 0.0,
    ) -> tuple[float, float]:
        """One period: currents and references (A), feed-forward (V) in; (u_d, u_q) out, V.

        The output vector is limited to ``u_lim`` (V); the integrators then take back what was
        not applied (back-calculation), so that they do not wind up at the limit.
        """
        e_d = i_d_ref - i_d
        e_q = i_q_ref - i_q
        x_d = self.x_d + self.k_i_ts * e_d
        x_q = self.x_q + self.k_i_ts * e_q
        u_d = self.k_p * e_d + x_d + ff_d
        u_q = self.k_p * e_q + x_q + ff_q
        mag = math.hypot(u_d, u_q)
        if mag > u_lim:
            k = u_lim / mag
            lim_d, lim_q = u_d * k, u_q * k
            x_d += lim_d - u_d
            x_q += lim_q - u_q
            u_d, u_q = lim_d, lim_q
        self.x_d, self.x_q = x_d, x_q
        return u_d, u_q


def advance(theta: float, w: float, T_s: float) -> float:
    """Frame angle (rad) at the middle of the period a command computed now acts over.

    ``theta`` is the angle at the present sample, ``w`` its rate (rad/s).
    """
    return theta + 1.5 * w * T_s


class SpeedLoop:
    """PI speed control of the plant ``dw/dt = b0 i_q`` (friction and load as disturbances).

    Gains place both closed-loop poles at ``-w_s``: ``K_p = 2 w_s / b0``, ``K_i = w_s^2 / b0``.

    Parameters
    ----------
    b0 : float
        Input gain ``k_t / J`` found so far, (rad/s^2)/A.
    T_s : float
        Sampling period, s.
    bandwidth : float
        ``w_s``, rad/s.
    i_lim : float
        Largest |i_q| it asks for, A.
    """

    def __init__(self, b0: float, T_s: float, bandwidth: float, i_lim: float) -> None:
        self.k_p = 2.0 * bandwidth / b0
        self.k_i_ts = bandwidth * bandwidth / b0 * T_s
        self.i_lim = i_lim
        self.x = 0.0

    def reset(self, i_q: float = 0.0) -> None:
        """Start with the integrator holding a current, A."""
        self.x = max(-self.i_lim, min(self.i_lim, i_q))

    def step(self, w_ref: float, w: float) -> float:
        """One period: reference and measured speed (rad/s) in; i_q reference out, A."""
        e = w_ref - w
        x = self.x + self.k_i_ts * e
        i_q = self.k_p * e + x
        if i_q > self.i_lim or i_q < -self.i_lim:
            limited = max(-self.i_lim, min(self.i_lim, i_q))
            x += limited - i_q  # back-calculation: no wind-up while limited
            i_q = limited
        self.x = x
        return i_q
