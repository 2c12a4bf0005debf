"""Online R and psi_f from the voltage equations, and the winding and magnet temperatures.

R comes from the d axis with a small pseudo-random binary sequence of i_d injected (recursive
least squares with forgetting on u_d + w_e L_q i_q - L_d di_d/dt = R i_d + c, c an offset);
psi_f from the q axis with that R (u_q - w_e L_d i_d - L_q di_q/dt - R i_q = w_e psi_f), each
frozen where it is unobservable. The temperatures and the derated current limit follow
(``ThermalLimits``). docs/thermal.md, "Sensorless temperature".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields

from can_protocol.errors import InvalidInput
from drive.control.derating import ThermalLimits
from drive.control.flux_estimator import VoltageBlocks
from drive.control.params import MotorParams, ThermalParams
from drive.control.thermal_observer import ThermalObserver

PRBS_SEED = 0x5A5A
"""The injected sequence's first state (any but 0)."""


@dataclass(frozen=True)
class TrackerTuning:
    """How the tracker excites the d axis, what it forgets and when it freezes.

    Parameters
    ----------
    injection_share : float
        Amplitude of the injected i_d sequence, times the current limit.
    injection_chip : float
        How long the sequence holds each of its +- values, s. A pseudo-random binary
        sequence, not a square wave: a periodic injection correlates with a current ripple at
        its frequency (a sensor offset's, at the electrical frequency) whenever the speed
        brings one there.
    settle : float
        A block that begins within this time of an edge of the sequence is left out, s: the
        current is settling.
    block : float
        Length of the blocks the voltage equations are averaged over, s.
    r_tau, psi_tau : float
        Memory (forgetting time constant) of the R and of the psi_f estimate, s.
    current_share : float
        R (and the winding temperature) is frozen while |i_dq| is below this share of the
        current limit: there the inverter's dead-time error, which the compensation cancels
        only outside its band, is a resistance of the same order as R.
    emf_share : float
        psi_f (and the magnet temperature) is frozen while the back-EMF |w_e| psi_f is below
        this share of the phase voltage u_dc / sqrt 3.
    steady_share : float
        A block over which i_d or i_q changes by more than this share of the current limit
        (a step) is left out: no steady state.
    winding_tau, magnet_tau : float
        With a thermal network (``ThermalTracking.network``): time constant of the observer's
        correction toward the winding temperature of R and the magnet temperature of psi_f,
        s (``ThermalObserver``).
    """

    injection_share: float = 0.05
    injection_chip: float = 0.005
    settle: float = 1e-3
    block: float = 1e-3
    r_tau: float = 0.5
    psi_tau: float = 0.5
    current_share: float = 0.1
    emf_share: float = 0.1
    steady_share: float = 0.02
    winding_tau: float = 10.0
    magnet_tau: float = 10.0

    def __post_init__(self) -> None:
        for name in (f.name for f in fields(self)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InvalidInput(
                    f"tracker {name} must be a positive finite number, got {value!r}"
                )


@dataclass(frozen=True)
class ThermalTracking:
    """The host's sensorless temperature: on with an instance in ``ControllerConfig.thermal``.

    Parameters
    ----------
    limits : ThermalLimits
        Coefficients, reference temperature and derating limits.
    tuning : TrackerTuning
        Injection, memory and freezing thresholds.
    follow : bool
        The current law (and its observer) take the tracked R and psi_f as their model.
    derate : bool
        The current limit derates with the winding temperature, and OVERTEMPERATURE latches
        beyond the maximum (False: the estimates only).
    network : ThermalParams or None
        The motor's thermal network (the motor file's ``[thermal]``): the temperatures come
        from a ``ThermalObserver`` of it, which the tracked R and psi_f correct; None: from
        the tracked R and psi_f alone. Its coefficients and reference should be ``limits``'.
    """

    limits: ThermalLimits = field(default_factory=ThermalLimits)
    tuning: TrackerTuning = field(default_factory=TrackerTuning)
    follow: bool = False
    derate: bool = True
    network: ThermalParams | None = None


ModelSink = Callable[[float, float], None]
"""What takes the tracked model each block: R (ohm), psi_f (Wb)."""


class ThermalTracker(VoltageBlocks):
    """R, psi_f and the temperatures from the applied voltage and the currents.

    ``update`` takes each period's samples (``VoltageBlocks``); ``injection`` is the offset
    the controller adds to its current reference.

    Parameters
    ----------
    motor : MotorParams
        The controller's model: its R and psi_f are the values at ``limits.t_ref_c``.
    tracking : ThermalTracking
        Limits and tuning.
    T_s : float
        Sampling period, s.
    u_dc : float
        DC link, V (the flux's freezing threshold).
    delay_periods : int
        Periods between a command and the start of its application.
    i_max : float
        The current limit, A: the injection's and the thresholds' scale.

    Attributes
    ----------
    R, psi_f : float
        The estimates, ohm and Wb (with a network, those of the observer's temperatures).
    c : float
        The d-axis voltage the model does not explain, V (the dead-time residual, the
        voltage's angle error times u_q).
    t_winding_c, t_magnet_c : float
        The temperatures of the estimates, deg C.
    share : float
        The derated share of the current limit (1 without derating).
    fault : str or None
        OVERTEMPERATURE's message once the winding estimate went beyond the maximum (with
        ``derate``); None before.
    """

    def __init__(
        self,
        motor: MotorParams,
        tracking: ThermalTracking,
        T_s: float,
        u_dc: float,
        delay_periods: int,
        i_max: float,
    ) -> None:
        tuning = tracking.tuning
        super().__init__(T_s, tuning.block, delay_periods)
        self.tracking = tracking
        self.limits = tracking.limits
        self._R_ref = motor.R
        self._psi_ref = motor.psi_f
        self._L_d = motor.L_d
        self._L_q = motor.L_q
        t_block = self._n * T_s
        self._L_d_over_block = motor.L_d / t_block
        self._L_q_over_block = motor.L_q / t_block
        self._di_steady = tuning.steady_share * i_max
        self._i_min2 = (tuning.current_share * i_max) ** 2
        self.w_e_min = tuning.emf_share * u_dc / math.sqrt(3.0) / motor.psi_f
        """Electrical speed below which psi_f is frozen, rad/s."""
        self._lambda_r = math.exp(-t_block / tuning.r_tau)
        self._lambda_psi = math.exp(-t_block / tuning.psi_tau)
        self._amplitude = tuning.injection_share * i_max
        self._sign = 1.0
        self._chip = max(1, round(tuning.injection_chip / T_s))
        self._k = 0
        self._lfsr = PRBS_SEED
        # Periods since the sign last changed: a block is used once the current has settled.
        self._since_edge = 0
        self._settle = self._n + max(1, round(tuning.settle / T_s))
        self.R = self._r_ls = motor.R
        self.c = 0.0
        # The R, c covariance: the prior as wide as R itself and the phase voltage.
        u_max = u_dc / math.sqrt(3.0)
        self._p = [motor.R * motor.R, 0.0, u_max * u_max]
        self.psi_f = motor.psi_f
        # The flux's weighted sums: the prior weighs as one block at the threshold speed.
        self._s_ww = self.w_e_min * self.w_e_min
        self._s_wy = self._s_ww * motor.psi_f
        self.t_winding_c = self.t_magnet_c = self.limits.t_ref_c
        self.share = 1.0
        self.fault: str | None = None
        self._sink: ModelSink | None = None
        self.observer: ThermalObserver | None = None
        """The thermal-model observer (``tracking.network``; None: without)."""
        if tracking.network is not None:
            self.observer = ThermalObserver(
                tracking.network,
                motor.R,
                t_block,
                tuning.r_tau,
                tuning.psi_tau,
                tuning.winding_tau,
                tuning.magnet_tau,
            )

    @property
    def ratios(self) -> tuple[float, float]:
        """R and psi_f over their values at ``t_ref_c`` (the model's)."""
        return self.R / self._R_ref, self.psi_f / self._psi_ref

    def follow(self, sink: ModelSink) -> None:
        """Give every block's R and psi_f to ``sink`` (the current law's model)."""
        self._sink = sink

    def update(self, i_d: float, i_q: float, theta_e: float, u_d: float, u_q: float) -> None:
        """Take one period (``VoltageBlocks.update``) and step the injected sequence."""
        super().update(i_d, i_q, theta_e, u_d, u_q)
        self._since_edge += 1
        self._k += 1
        if self._k == self._chip:
            self._k = 0
            # The next bit of a 15-bit maximum-length sequence (x^15 + x^14 + 1).
            lfsr = self._lfsr
            bit = ((lfsr >> 14) ^ (lfsr >> 13)) & 1
            self._lfsr = ((lfsr << 1) | bit) & 0x7FFF
            sign = 1.0 if bit else -1.0
            if sign != self._sign:
                self._sign = sign
                self._since_edge = 0

    def injection(self, i_d_ref: float, i_q_ref: float) -> float:
        """The binary sequence's offset to the i_d reference, A; none below the R threshold
        (``TrackerTuning.current_share``) of the reference's amplitude."""
        if i_d_ref * i_d_ref + i_q_ref * i_q_ref < self._i_min2:
            return 0.0
        return self._sign * self._amplitude

    def _block(self, i_d_end: float, i_q_end: float) -> None:
        inv_n = 1.0 / self._n
        u_d, u_q, i_d2, i_q2, w, w_i_d2, w_i_q2 = (x * inv_n for x in self._sums)
        i_d = 0.5 * i_d2
        i_q = 0.5 * i_q2
        observer = self.observer
        if observer is not None:
            observer.predict(i_d * i_d + i_q * i_q)
            self._observed()
        di_d = i_d_end - self._start[0]
        di_q = i_q_end - self._start[1]
        if (
            self._since_edge < self._settle
            or abs(di_d) > self._di_steady
            or abs(di_q) > self._di_steady
        ):
            return  # no steady state: the sequence's edge and the current's settling, a step
        if i_d * i_d + i_q * i_q >= self._i_min2:
            # The d axis has no flux: what the model leaves of its voltage is R i_d and an
            # offset (the dead-time residual, the voltage's angle error times u_q).
            y_d = u_d + 0.5 * self._L_q * w_i_q2 - self._L_d_over_block * di_d
            self._resistance(i_d, y_d)
        if abs(w) >= self.w_e_min:
            y_q = u_q - 0.5 * self._L_d * w_i_d2 - self._L_q_over_block * di_q
            lam = self._lambda_psi
            self._s_ww = lam * self._s_ww + w * w
            self._s_wy = lam * self._s_wy + w * (y_q - self.R * i_q)
            psi_f = self._s_wy / self._s_ww
            t = self.limits.magnet_c(psi_f, self._psi_ref)
            if observer is None:
                self.psi_f, self.t_magnet_c = psi_f, t
            else:
                observer.correct_magnet(t)
                self._observed()
        if self._sink is not None:
            self._sink(self.R, self.psi_f)

    def _resistance(self, i: float, y: float) -> None:
        """One recursive-least-squares step with forgetting on y = R i + c (V; i = i_d, A),
        then the winding temperature, the derating and the fault."""
        lam = self._lambda_r
        p_rr, p_rc, p_cc = self._p
        g_r = p_rr * i + p_rc  # P phi, phi = [i, 1]
        g_c = p_rc * i + p_cc
        s = lam + i * g_r + g_c
        e = y - self._r_ls * i - self.c
        self._r_ls += g_r / s * e
        self.c += g_c / s * e
        inv_lam = 1.0 / lam
        self._p = [
            (p_rr - g_r * g_r / s) * inv_lam,
            (p_rc - g_r * g_c / s) * inv_lam,
            (p_cc - g_c * g_c / s) * inv_lam,
        ]
        t = self.limits.winding_c(self._r_ls, self._R_ref)
        if self.observer is None:
            self.R, self.t_winding_c = self._r_ls, t
            self._derate()
        else:
            self.observer.correct_winding(t)
            self._observed()

    def _observed(self) -> None:
        """The estimates of the observer's temperatures, then the derating."""
        observer = self.observer
        assert observer is not None
        self.t_winding_c = observer.t_winding_c
        self.t_magnet_c = observer.t_magnet_c
        self.R = observer.R
        self.psi_f = observer.network.flux_linkage(self._psi_ref, observer.t_magnet_c)
        self._derate()

    def _derate(self) -> None:
        """The derated share and the fault of the winding temperature (with ``derate``)."""
        if self.tracking.derate:
            t = self.t_winding_c
            self.share = self.limits.share(t)
            if self.fault is None:
                self.fault = self.limits.fault(t)
