"""The drive placement's two halves: the current loop a board builds from its configuration
table, and the host's outer loop at its own setpoint period.

``CurrentLoopSetup`` is the table's content in SI units; ``setup_of`` takes it from a host's
resolved controller, ``table_of`` and ``setup_from_table`` turn it into the raw table and back,
``current_loop`` builds the board's ``DriveController`` (the host's own code, with a plain
torque feedthrough for its outer loop). ``RateOuterLoop`` runs an ``OuterLoop`` on every
decimated ``Feedback``. docs/protocol.md, "Drive placement".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import NamedTuple

from can_protocol.config import CONFIG_TABLE, ConfigIndex, CurrentMode, CurrentScheme, Placement
from can_protocol.errors import InvalidInput
from drive.control.controller import (
    ControllerConfig,
    DriveController,
    Measurement,
    Scheme,
)
from drive.control.outer_loop import OuterLoop, TorqueFeedthrough
from drive.control.params import EncoderParams, InverterParams, MotorParams
from drive.control.position_control import torque_lag_s
from drive.control.rules import BoardLoop, TuningError
from drive.control.setpoint import Setpoint, SetpointKind
from drive.control.speed_estimator import SpeedEstimator
from drive.control.transforms import INV_SQRT3
from drive.control.tuning import (
    BandwidthMode,
    CurrentLimits,
    CurrentLoopTuning,
    CurrentObserverTuning,
    DelayMode,
    SpeedEstimatorTuning,
)

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class CurrentLoopSetup:
    """What a board's current loop is built from: the configuration table in SI units.

    Parameters
    ----------
    placement : Placement
        Where the current loop runs.
    scheme : CurrentScheme
        Baseline deadbeat, or deadbeat with the adaptive disturbance observer.
    motor : MotorParams
        The controller's model: R, L_d, L_q, psi_f and p are the table's (J and B are not sent:
        the current loop does not use them).
    encoder_offset : float
        Electrical angle of the encoder's zero, rad.
    current : CurrentLoopTuning
        Bandwidth, reference filter and field weakening (the dead-time band stays the
        default's).
    observer : CurrentObserverTuning
        The disturbance observer's tuning.
    i_q_max : float
        Radius of the current-vector limit, A.
    estimator_bandwidth : float
        The board's speed estimator (its back-EMF), rad/s.
    setpoint_period_s, setpoint_timeout_s : float
        The host's setpoint period and the board's setpoint timeout, s.
    mode : CurrentMode
        A current loop for an outer loop, or torque mode's (``current_loop``).
    """

    placement: Placement
    scheme: CurrentScheme
    motor: MotorParams
    encoder_offset: float
    current: CurrentLoopTuning
    observer: CurrentObserverTuning
    i_q_max: float
    estimator_bandwidth: float
    setpoint_period_s: float
    setpoint_timeout_s: float
    mode: CurrentMode = CurrentMode.CURRENT


def setup_of(
    controller: DriveController,
    placement: Placement,
    setpoint_period_s: float,
    setpoint_timeout_s: float,
) -> CurrentLoopSetup:
    """The table a host sends for its controller's (resolved) current loop."""
    cfg = controller.config
    return CurrentLoopSetup(
        placement=placement,
        scheme=CurrentScheme.OBSERVER if cfg.scheme is Scheme.IMPROVED else CurrentScheme.BASELINE,
        motor=controller.motor,
        encoder_offset=controller.encoder.offset,
        current=cfg.current,
        observer=cfg.current_observer,
        i_q_max=cfg.limits.i_q_max,
        estimator_bandwidth=cfg.estimator.bandwidth,
        setpoint_period_s=setpoint_period_s,
        setpoint_timeout_s=setpoint_timeout_s,
        # Torque mode is the controller with a flux estimate (no outer loop of its own).
        mode=CurrentMode.TORQUE if controller.flux is not None else CurrentMode.CURRENT,
    )


def over_board(
    config: ControllerConfig, motor: MotorParams, encoder: EncoderParams, T_s: float
) -> ControllerConfig:
    """``config`` for the host's outer loop over the board's current loop that ``config``
    gives at ``T_s`` (its ``board``: the rules design the outer loop for that loop and the
    setpoint period, docs/control.md, "The outer loop at its own rate").

    Raises
    ------
    drive.control.rules.TuningError
        The board's rate does not resolve the motor, a bandwidth exceeds what it supports, or
        the current loop has integral action, which the configuration table cannot send.
    """
    if config.current.integral:
        raise TuningError(
            "the drive placement's board has no integral action in its current loop: choose"
            " baseline or improved, or the host placement"
        )
    board = DriveController(motor, encoder, InverterParams(), config, T_s)
    lag = torque_lag_s(board)
    return replace(config, board=BoardLoop(board.config.current.bandwidth, T_s, lag))


def _si(setup: CurrentLoopSetup) -> dict[ConfigIndex, float | None]:
    m, cur, obs = setup.motor, setup.current, setup.observer
    return {
        ConfigIndex.PLACEMENT: int(setup.placement),
        ConfigIndex.SCHEME: int(setup.scheme),
        ConfigIndex.R: m.R,
        ConfigIndex.L_D: m.L_d,
        ConfigIndex.L_Q: m.L_q,
        ConfigIndex.PSI_F: m.psi_f,
        ConfigIndex.POLE_PAIRS: m.p,
        ConfigIndex.ENCODER_OFFSET: setup.encoder_offset,
        ConfigIndex.CURRENT_BANDWIDTH: cur.bandwidth,
        ConfigIndex.REFERENCE_FILTER: cur.reference_filter,
        ConfigIndex.FIELD_WEAKENING: cur.field_weakening,
        ConfigIndex.I_Q_MAX: setup.i_q_max,
        ConfigIndex.ESTIMATOR_BANDWIDTH: setup.estimator_bandwidth,
        ConfigIndex.OBSERVER_ADAPTIVE: int(obs.mode is BandwidthMode.ADAPTIVE),
        ConfigIndex.OBSERVER_W_C0_FIXED: obs.w_c0_fixed,
        ConfigIndex.OBSERVER_E_MAX: obs.e_max,
        ConfigIndex.OBSERVER_W_C0_MIN: obs.w_c0_min,
        ConfigIndex.OBSERVER_W_C0_MAX: obs.w_c0_max,
        ConfigIndex.OBSERVER_TAU_W_E: obs.tau_w_e,
        ConfigIndex.SETPOINT_PERIOD: setup.setpoint_period_s,
        ConfigIndex.SETPOINT_TIMEOUT: setup.setpoint_timeout_s,
        ConfigIndex.CURRENT_MODE: int(setup.mode),
    }


def table_of(setup: CurrentLoopSetup) -> dict[ConfigIndex, int]:
    """The raw table (int32 per index) of a setup.

    Raises
    ------
    InvalidInput
        A value outside its index's range (one line naming it).
    """
    raw = {}
    for index, value in _si(setup).items():
        entry = CONFIG_TABLE[index]
        r = entry.raw(value)
        if not entry.accepts(r):
            raise InvalidInput(
                f"configuration {index.name} = {value!r} {entry.unit} is outside"
                f" {entry.minimum:g}..{entry.maximum:g}"
            )
        raw[index] = r
    return raw


def setup_from_table(raw: Mapping[ConfigIndex, int]) -> CurrentLoopSetup:
    """The setup a board reads from its raw table (every index present and in range)."""
    v = {i: CONFIG_TABLE[i].value(raw[i]) for i in ConfigIndex}

    def num(index: ConfigIndex) -> float:
        value = v[index]
        assert value is not None  # only the "none" indexes hold None
        return value

    motor = replace(
        MotorParams(),
        R=num(ConfigIndex.R),
        L_d=num(ConfigIndex.L_D),
        L_q=num(ConfigIndex.L_Q),
        psi_f=num(ConfigIndex.PSI_F),
        p=int(num(ConfigIndex.POLE_PAIRS)),
    )
    adaptive = num(ConfigIndex.OBSERVER_ADAPTIVE) == 1
    return CurrentLoopSetup(
        placement=Placement(int(num(ConfigIndex.PLACEMENT))),
        scheme=CurrentScheme(int(num(ConfigIndex.SCHEME))),
        motor=motor,
        encoder_offset=num(ConfigIndex.ENCODER_OFFSET),
        current=CurrentLoopTuning(
            bandwidth=v[ConfigIndex.CURRENT_BANDWIDTH],
            reference_filter=v[ConfigIndex.REFERENCE_FILTER],
            field_weakening=v[ConfigIndex.FIELD_WEAKENING],
        ),
        observer=CurrentObserverTuning(
            mode=BandwidthMode.ADAPTIVE if adaptive else BandwidthMode.FIXED,
            w_c0_fixed=num(ConfigIndex.OBSERVER_W_C0_FIXED),
            e_max=num(ConfigIndex.OBSERVER_E_MAX),
            w_c0_min=num(ConfigIndex.OBSERVER_W_C0_MIN),
            w_c0_max=num(ConfigIndex.OBSERVER_W_C0_MAX),
            tau_w_e=num(ConfigIndex.OBSERVER_TAU_W_E),
        ),
        i_q_max=num(ConfigIndex.I_Q_MAX),
        estimator_bandwidth=num(ConfigIndex.ESTIMATOR_BANDWIDTH),
        setpoint_period_s=num(ConfigIndex.SETPOINT_PERIOD),
        setpoint_timeout_s=num(ConfigIndex.SETPOINT_TIMEOUT),
        mode=CurrentMode(int(num(ConfigIndex.CURRENT_MODE))),
    )


def current_loop(
    setup: CurrentLoopSetup, counts_per_rev: int, inverter: InverterParams, T_s: float
) -> DriveController:
    """The board's current loop: the host's ``DriveController`` on the table's model and
    tuning, as given (not designed again), two-step delay, with a torque feedthrough of the
    model's k_t (no flux estimate, no trim: the host's outer loop closes on the result); in
    ``CurrentMode.TORQUE`` the host's torque-mode controller itself (its flux estimate and
    observer hold the torque, with no outer loop to close on it).

    ``step``'s setpoint is ``Setpoint.torque(k_t i_q_ref + tau_ff)`` with ``a_m = a_ff``.
    """
    scheme = Scheme.IMPROVED if setup.scheme is CurrentScheme.OBSERVER else Scheme.BASELINE
    config = ControllerConfig(
        scheme=scheme,
        delay_mode=DelayMode.TWO_STEP,
        current=setup.current,
        current_observer=setup.observer,
        estimator=SpeedEstimatorTuning(setup.estimator_bandwidth),
        limits=CurrentLimits(setup.i_q_max),
    )
    encoder = EncoderParams(counts_per_rev, setup.encoder_offset)
    torque_mode = setup.mode is CurrentMode.TORQUE
    loop = None if torque_mode else TorqueFeedthrough(setup.motor.k_t, setup.i_q_max)
    return DriveController(setup.motor, encoder, inverter, config, T_s, loop, resolved=True)


def feedback_every(setpoint_period_s: float, T_s: float) -> int | None:
    """Periods between two ``Feedback`` frames of the drive placement, or None when the
    setpoint period is not a whole number of ECU periods (within 1 us)."""
    n = round(setpoint_period_s / T_s)
    if n < 1 or abs(n * T_s - setpoint_period_s) > 1e-6:
        return None
    return n


class RateOutput(NamedTuple):
    """One setpoint period of ``RateOuterLoop``: the ``CurrentSetpoint`` it sends and what the
    host saw (SI units).

    Attributes
    ----------
    a_ff, i_q_ref, tau_ff : float
        The ``CurrentSetpoint``'s fields.
    w_m : float
        Estimated mechanical speed, rad/s.
    i_d, i_q : float
        Measured rotor-frame currents, A.
    f_hat : float
        The outer loop's disturbance estimate, rad/s^2 (0 without an observer).
    theta_e : float
        Measured electrical angle, rad.
    """

    a_ff: float
    i_q_ref: float
    tau_ff: float
    w_m: float
    i_d: float
    i_q: float
    f_hat: float
    theta_e: float


class RateOuterLoop:
    """The host's outer loop in the drive placement, at its own period ``T_o``.

    On every decimated ``Feedback`` it estimates the speed from the encoder (its own
    estimator, tuned for ``T_o``), runs the ``OuterLoop`` and returns the board's setpoint:
    the loop's current (its torque feedforward included) in ``i_q_ref``, nothing in
    ``tau_ff``, the plan's acceleration in ``a_ff``. The loop's anti-windup is told the
    reference it gave: the board's voltage saturation is not seen from here. Torque mode
    (a loop of ``TORQUE`` setpoints) sends the setpoint's torque as ``tau_ff`` and no current:
    the board's k_t makes it a current.

    Parameters
    ----------
    loop : OuterLoop
        The speed or position loop, designed for ``T_o``.
    motor : MotorParams
        The controller's model (pole pairs for the measured i_q).
    encoder : EncoderParams
        Resolution and offset.
    estimator : SpeedEstimatorTuning
        The host's speed estimator.
    T_o : float
        The setpoint period, s.
    """

    def __init__(
        self,
        loop: OuterLoop,
        motor: MotorParams,
        encoder: EncoderParams,
        estimator: SpeedEstimatorTuning,
        T_o: float,
    ) -> None:
        self.loop = loop
        self.motor = motor
        self.encoder = encoder
        self.T_o = T_o
        self.estimator = SpeedEstimator(estimator, T_o)
        self._count_to_rad = TWO_PI / encoder.counts_per_rev
        self._torque = loop.kind is SetpointKind.TORQUE

    def _i_dq(self, meas: Measurement) -> tuple[float, float, float]:
        theta_e = self.encoder.theta_e(meas.encoder_count, self.motor.p)
        i_beta = (meas.i_a + 2.0 * meas.i_b) * INV_SQRT3
        c, s = math.cos(theta_e), math.sin(theta_e)
        return c * meas.i_a + s * i_beta, -s * meas.i_a + c * i_beta, theta_e

    def track(self, meas: Measurement) -> float:
        """Follow the encoder while the power stage is off; returns the speed, rad/s."""
        return self.estimator.update(meas.encoder_count * self._count_to_rad)

    def reset(self, meas: Measurement) -> None:
        """Start the loop bumplessly on the present speed estimate and current."""
        self.loop.reset(self.estimator.w_m, self._i_dq(meas)[1])

    def step(self, meas: Measurement, setpoint: Setpoint) -> RateOutput:
        """One setpoint period: the decimated ``Feedback``'s samples and the setpoint in."""
        theta_m = meas.encoder_count * self._count_to_rad
        w_m = self.estimator.update(theta_m)
        i_d, i_q, theta_e = self._i_dq(meas)
        if self._torque:
            return RateOutput(0.0, 0.0, setpoint.tau, w_m, i_d, i_q, 0.0, theta_e)
        cmd = self.loop.compute(setpoint, theta_m, w_m)
        self.loop.update(setpoint, theta_m, w_m, cmd, cmd.i_q_ref, i_q)
        return RateOutput(setpoint.a_m, cmd.i_q_ref, 0.0, w_m, i_d, i_q, cmd.f_hat, theta_e)
