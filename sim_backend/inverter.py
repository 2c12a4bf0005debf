"""The simulated two-level inverter: SVM hexagon limit and dead-time voltage error.

The inverter turns the commanded stationary-frame voltage into the voltage the motor really sees,
held constant over one period (zero-order hold: the plant integrates it as such).
"""

from __future__ import annotations

from drive.params import InverterParams
from drive.transforms import dead_time_error, hexagon_limit, inverse_clarke


class Inverter:
    """Voltage-source inverter with space-vector modulation.

    Parameters
    ----------
    params : InverterParams
        DC link ``u_dc`` (V) and dead time ``t_dead`` (s).
    current_band : float
        Phase current below which the dead-time error fades out linearly, A. Physically the
        snubber and device capacitances make the error shrink near zero current; numerically a
        hard sign would chatter around zero crossings. 0.1 A by default (a few percent of the
        rated 14.3 A of Table 1's motor, a typical width of the real effect).

    Notes
    -----
    Per phase x in {a, b, c}, the dead time shifts the mean pole voltage by
    ``-sgn(i_x) u_dc t_dead / T_s`` (the current, not the gate signal, decides which diode
    conducts during the blanking interval), with ``sgn`` the smoothed sign above. The zero-sequence
    part of the three errors does not reach the motor; the amplitude-invariant Clarke transform of
    the three drops it. A phase whose modulator saturates does not switch and so has no dead-time
    error; that case is ignored (the error is added after the hexagon limit).
    """

    def __init__(self, params: InverterParams, *, current_band: float = 0.1) -> None:
        if not current_band > 0.0:
            raise ValueError(f"current_band must be positive, got {current_band!r}")
        self.params = params
        self.current_band = current_band
        self._r2 = params.u_dc * params.u_dc / 3.0

    def apply(
        self, u_ab_cmd: tuple[float, float], i_ab: tuple[float, float], T_s: float
    ) -> tuple[float, float]:
        """Voltage the inverter really applies over the coming period.

        Parameters
        ----------
        u_ab_cmd : tuple of float
            Commanded (u_alpha, u_beta), V.
        i_ab : tuple of float
            Stator current (i_alpha, i_beta) at the start of the period, A (decides the sign of
            the dead-time error).
        T_s : float
            Switching (= sampling) period, s: the dead time is a fraction t_dead / T_s of it.

        Returns
        -------
        tuple of float
            Applied (u_alpha, u_beta), V: the command limited to the hexagon of ``u_dc``, plus
            the dead-time error when ``t_dead > 0``.
        """
        u_dc = self.params.u_dc
        u_alpha, u_beta = u_ab_cmd
        # Inside the inscribed circle (radius u_dc / sqrt 3) a vector is surely realisable: three
        # multiplications spare the hexagon test in the usual case.
        if u_alpha * u_alpha + u_beta * u_beta > self._r2:
            u_alpha, u_beta = hexagon_limit(u_alpha, u_beta, u_dc)
        t_dead = self.params.t_dead
        if t_dead == 0.0:
            return u_alpha, u_beta
        if not T_s > 0.0:
            raise ValueError(f"T_s must be positive, got {T_s!r}")
        e_alpha, e_beta = dead_time_error(i_ab[0], i_ab[1], u_dc * t_dead / T_s, self.current_band)
        return u_alpha + e_alpha, u_beta + e_beta

    def dead_time_phase_errors(
        self, i_ab: tuple[float, float], T_s: float
    ) -> tuple[float, float, float]:
        """Dead-time error of each pole voltage, V (phases a, b, c), for a current i_ab (A)."""
        if not T_s > 0.0:
            raise ValueError(f"T_s must be positive, got {T_s!r}")
        du = self.params.u_dc * self.params.t_dead / T_s
        k = 1.0 / self.current_band
        i_a, i_b, i_c = inverse_clarke(i_ab[0], i_ab[1])
        return (
            -du * max(-1.0, min(1.0, i_a * k)),
            -du * max(-1.0, min(1.0, i_b * k)),
            -du * max(-1.0, min(1.0, i_c * k)),
        )
