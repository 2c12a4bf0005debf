"""The motor on its test bench: plant, inverter and sensors in one sans-I/O object.

``MotorBench`` is what the simulated ECU drives each period: ``sample()`` at t_k, then
``step(u, tau_load, T_s)`` over [t_k, t_(k+1)). The one-period computation delay of the timing
contract (docs/design.md) is *not* modelled here: the caller decides which command it applies when.
"""

from __future__ import annotations

import random
from typing import NamedTuple

from drive.control import HALF_SQRT3, EncoderParams, InverterParams, MotorParams, ThermalParams
from sim_backend.inverter import Inverter, PwmInverter
from sim_backend.plant import PlantState, PmsmPlant
from sim_backend.sensors import CurrentSensor, CurrentSensorParams, Encoder
from sim_backend.thermal import HeatedPlant

_new_tuple = tuple.__new__


class Sample(NamedTuple):
    """What the ECU measures at one sampling instant.

    Attributes
    ----------
    i_a, i_b : float
        Measured phase currents, A (quantised, noisy).
    encoder_count : int
        Encoder count in [0, counts_per_rev).
    """

    i_a: float
    i_b: float
    encoder_count: int


class MotorBench:
    """PMSM, inverter, current sensors and encoder, advanced one period at a time.

    Parameters
    ----------
    motor : MotorParams
        True parameters of the simulated motor.
    inverter : InverterParams
        DC link and dead time.
    encoder : EncoderParams
        Encoder resolution and offset (the offset is a property of the mounting, so the plant's
        truth; a controller's estimate of it may differ).
    sensors : CurrentSensorParams
        Current sensor range, resolution, noise, offsets.
    seed : int
        Seed of the bench's only random source (sensor noise): same seed and same calls, same
        numbers.
    state : PlantState, optional
        Initial plant state (rest at angle zero by default).
    pwm : bool
        Switch within the period (``PwmInverter``: center-aligned PWM, the dead time at each
        edge) instead of the period-averaged ``Inverter``; about 50x slower.
    thermal : ThermalParams, optional
        The motor heats (``sim_backend.thermal.HeatedPlant``; ``motor`` holds at
        ``thermal.t_ref_c``). None: an isothermal plant.
    """

    def __init__(
        self,
        motor: MotorParams,
        inverter: InverterParams = InverterParams(),  # noqa: B008 - frozen, shared safely
        encoder: EncoderParams = EncoderParams(),  # noqa: B008
        sensors: CurrentSensorParams = CurrentSensorParams(),  # noqa: B008
        seed: int = 0,
        state: PlantState | None = None,
        pwm: bool = False,
        thermal: ThermalParams | None = None,
    ) -> None:
        self.plant = (
            PmsmPlant(motor, state) if thermal is None else HeatedPlant(motor, thermal, state)
        )
        self.inverter = Inverter(inverter, motor=motor)
        self.pwm = PwmInverter(inverter) if pwm else None
        self.rng = random.Random(seed)
        self.current_sensor = CurrentSensor(sensors, self.rng)
        self.encoder = Encoder(encoder, motor.p)
        self._t = 0.0
        self._k = 0
        # Bound methods looked up once: the per-period path is a handful of microseconds.
        self._state = self.plant.state
        self._sense = self.current_sensor.sample
        self._count = self.encoder.count
        self._apply = self.inverter.apply
        self._plant_step = self.plant.step

    @property
    def t(self) -> float:
        """Present instant t_k, s (sum of the periods stepped so far)."""
        return self._t

    @property
    def k(self) -> int:
        """Number of periods stepped so far."""
        return self._k

    @property
    def motor(self) -> MotorParams:
        """True motor parameters in force now."""
        return self.plant.motor

    def set_motor(self, motor: MotorParams) -> None:
        """Change the true motor parameters from the next period on (same pole pairs).

        Raises
        ------
        ValueError
            If the pole pairs change: the encoder is mounted on the shaft of a given motor.
        """
        if motor.p != self.plant.motor.p:
            raise ValueError(
                f"pole pairs cannot change mid-run ({self.plant.motor.p} -> {motor.p})"
            )
        self.plant.set_motor(motor)
        self.inverter.set_motor(motor)

    def sample(self) -> Sample:
        """Measure the phase currents and the encoder at the present instant t_k.

        Each call draws fresh sensor noise, as a second ADC conversion would.
        """
        st = self._state
        i_alpha = st.i_alpha
        # Rows a and b of inverse_clarke, inline: the call and its unused row c cost 0.15 us.
        m_a, m_b = self._sense(i_alpha, -0.5 * i_alpha + HALF_SQRT3 * st.i_beta)
        # tuple.__new__ skips NamedTuple's Python-level __new__ (0.17 us instead of 0.32 us).
        return _new_tuple(Sample, (m_a, m_b, self._count(st.theta_m)))

    def step(
        self, u_ab_cmd: tuple[float, float], tau_load: float, T_s: float
    ) -> tuple[float, float]:
        """Apply a voltage command over [t_k, t_k + T_s) and advance to the next instant.

        Parameters
        ----------
        u_ab_cmd : tuple of float
            Commanded stationary-frame voltage (u_alpha, u_beta), V.
        tau_load : float
            Load (dynamometer) torque over the period, N m, signed as in eq. 2.
        T_s : float
            Period, s.

        Returns
        -------
        tuple of float
            The voltage really applied (after the hexagon limit and the dead-time error), V:
            what a controller's ``update`` should be told.
        """
        if self.pwm is None:
            st = self._state
            u = self._apply(u_ab_cmd, (st.i_alpha, st.i_beta), T_s)
            self._plant_step(u, tau_load, T_s)
        else:
            u = self.pwm.step(self.plant, u_ab_cmd, tau_load, T_s)
        self._t += T_s
        self._k += 1
        return u

    def step_open(self, tau_load: float, T_s: float, hold_speed: bool) -> None:
        """Advance over [t_k, t_k + T_s) with the power stage off (every switch open).

        The currents are zero and the mechanics see friction and the load only (see
        ``PmsmPlant.step_open`` for why the diodes do not conduct in this machine's range).
        Counts as one period in ``t`` and ``k``, exactly as ``step``.

        Parameters
        ----------
        tau_load : float
            Load (dynamometer) torque over the period, N m, signed as in eq. 2.
        T_s : float
            Period, s.
        hold_speed : bool
            The dynamometer holds the present speed (the angle advances at it) instead of
            applying ``tau_load``.
        """
        self.plant.step_open(tau_load, T_s, hold_speed=hold_speed)
        self._t += T_s
        self._k += 1
