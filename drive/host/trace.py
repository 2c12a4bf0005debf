"""A run's per-period record of the host's signals, as columns.

Appending plain floats to lists is the cheapest thing a 10 kHz loop can do; the columns become
NumPy arrays once, when the run is over. ``Trace.columns`` are the columns of ``trace.csv``
(docs/inputs.md, "Trace columns").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from operator import itemgetter

import numpy as np

from drive.control import ControlOutput, PositionLoop, Setpoint, SetpointKind, ThermalTracker

SIGNALS: tuple[str, ...] = tuple(
    name for name in ControlOutput._fields if name not in ("u_alpha", "u_beta", "theta_e")
)
"""The ControlOutput fields kept in a trace (the telemetry signal names of docs/design.md)."""

_TURN = 2.0 * math.pi  # rad

POSITION_COLUMNS: tuple[str, ...] = (
    "position_ref_turn",
    "position_turn",
    "true_position_turn",
    "following_error_turn",
    "following_error_max_turn",
    "true_speed_rpm",
)
"""The columns a trace has after ``SIGNALS`` when some period was in position mode."""

TORQUE_COLUMNS: tuple[str, ...] = ("torque_ref_nm", "true_torque_nm")
"""The columns a trace has after those when some period was in torque mode."""

THERMAL_COLUMNS: tuple[str, ...] = (
    "r_hat_ohm",
    "psi_f_hat_wb",
    "t_winding_hat_c",
    "t_magnet_hat_c",
    "current_limit_share",
)
"""The columns a trace has last when the host tracked R and psi_f (``ControllerConfig.thermal``):
the estimates, the temperatures of them and the derated share of the current limit."""

DIGITS = 6
"""Significant digits of a column in ``trace.csv``, but for ``POSITION_DIGITS``'s."""

POSITION_DIGITS: dict[str, int] = {
    name: 12 for name in ("position_ref_turn", "position_turn", "true_position_turn")
}
"""The positions keep a count of a 2^20-count encoder over 10,000 turns (1e10 counts)."""


@dataclass(frozen=True)
class ThermalTrace:
    """The sensorless temperature's columns, one row per period (``THERMAL_COLUMNS``).

    Attributes
    ----------
    R, psi_f : numpy.ndarray
        The host's estimates, ohm and Wb.
    t_winding_c, t_magnet_c : numpy.ndarray
        The temperatures of them, deg C.
    share : numpy.ndarray
        The derated share of the current limit.
    """

    R: np.ndarray
    psi_f: np.ndarray
    t_winding_c: np.ndarray
    t_magnet_c: np.ndarray
    share: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """The columns by their names in ``THERMAL_COLUMNS``."""
        values = (self.R, self.psi_f, self.t_winding_c, self.t_magnet_c, self.share)
        return dict(zip(THERMAL_COLUMNS, values, strict=True))


@dataclass(frozen=True)
class Trace:
    """Columns of a run, one row per control period.

    Attributes
    ----------
    t : numpy.ndarray
        Sampling instants t_k, s.
    tau_load : numpy.ndarray
        Load torque on the shaft, N m: the dynamometer's, as the scenario commands it or as
        the simulated plant felt it (NaN where unknown, e.g. a run on a real bench).
    signals : dict of str to numpy.ndarray
        One column per name of ``SIGNALS``: speed_rpm, speed_ref_rpm, i_d, i_q, i_q_ref, u_d,
        u_q, g_d_hat, g_q_hat, w_c0, f_hat.
    true_speed_rpm : numpy.ndarray or None
        The plant's true shaft speed at each t_k, r/min, where the run had a simulated plant
        to read it from (in process, lockstep); None on a real bench.
    true_theta_m : numpy.ndarray or None
        The plant's true shaft angle at each t_k, unwrapped and from its value at the first
        t_k, rad; where ``true_speed_rpm`` is, else None.
    true_torque_nm : numpy.ndarray or None
        The plant's true electromagnetic torque at each t_k, from its true current, N m;
        where ``true_speed_rpm`` is, else None.
    theta_m_ref, theta_m_hat, following_error_max : numpy.ndarray or None
        The position reference, the host's multi-turn position (the position loop's count,
        from where the loop started, as ``true_theta_m``) and the following-error limit, rad,
        in the periods of position mode (NaN in the others); None if no period was.
    tau_ref : numpy.ndarray or None
        The torque reference, N m, in the periods of torque mode (NaN in the others); None if
        no period was.
    thermal : ThermalTrace or None
        The host's tracked R, psi_f and temperatures, where it tracked them; else None.
    """

    t: np.ndarray
    tau_load: np.ndarray
    signals: dict[str, np.ndarray]
    true_speed_rpm: np.ndarray | None = None
    true_theta_m: np.ndarray | None = None
    true_torque_nm: np.ndarray | None = None
    theta_m_ref: np.ndarray | None = None
    theta_m_hat: np.ndarray | None = None
    following_error_max: np.ndarray | None = None
    tau_ref: np.ndarray | None = None
    thermal: ThermalTrace | None = None

    def with_true_speed(self) -> Trace:
        """The same trace with the true shaft speed in place of the host's estimate.

        Raises
        ------
        ValueError
            If the trace has no true speed.
        """
        if self.true_speed_rpm is None:
            raise ValueError("this trace has no true shaft speed")
        return Trace(self.t, self.tau_load, {**self.signals, "speed_rpm": self.true_speed_rpm})

    def following_error(self) -> np.ndarray | None:
        """Reference - position, rad: of the plant's true angle where the trace has it, else
        of the host's count; None without a period in position mode."""
        if self.theta_m_ref is None:
            return None
        theta = self.true_theta_m if self.true_theta_m is not None else self.theta_m_hat
        assert theta is not None
        return self.theta_m_ref - theta

    def columns(self) -> dict[str, np.ndarray]:
        """The columns of ``trace.csv``, by name (its unit last): ``t``, ``SIGNALS``, then
        ``POSITION_COLUMNS`` with a period in position mode and ``TORQUE_COLUMNS`` with one in
        torque mode, each where the trace has it (the true ones: a simulated plant), and
        ``THERMAL_COLUMNS`` where the host tracked R and psi_f."""
        cols = {"t": self.t, **{name: self.signals[name] for name in SIGNALS}}
        error = self.following_error()
        if error is not None:
            position = {
                "position_ref_turn": self.theta_m_ref,
                "position_turn": self.theta_m_hat,
                "true_position_turn": self.true_theta_m,
                "following_error_turn": error,
                "following_error_max_turn": self.following_error_max,
            }
            cols |= {n: c / _TURN for n, c in position.items() if c is not None}
            if self.true_speed_rpm is not None:
                cols["true_speed_rpm"] = self.true_speed_rpm
        if self.tau_ref is not None:
            cols["torque_ref_nm"] = self.tau_ref
            if self.true_torque_nm is not None:
                cols["true_torque_nm"] = self.true_torque_nm
        if self.thermal is not None:
            cols |= self.thermal.columns()
        return cols

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def __len__(self) -> int:
        return len(self.t)


_SPEED = SetpointKind.SPEED
_POSITION = SetpointKind.POSITION
_TORQUE = SetpointKind.TORQUE


class TraceRecorder:
    """Collects ControlOutputs period by period and builds a Trace at the end."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._tau: list[float] = []
        # The kept fields of every period, one row after the other in one flat list of
        # floats: picked by one C call and stored by one extend, where a list per column costs
        # a Python loop iteration per signal (and a tuple per period, the garbage collector's
        # visits).
        self._flat: list[float] = []
        self._pick = itemgetter(*(ControlOutput._fields.index(name) for name in SIGNALS))
        # Only the periods of position and torque mode, flat as ``_flat``, each after its row:
        # a velocity run pays one comparison a period.
        self._position: list[float] = []  # row, reference, count, limit
        self._torque: list[float] = []  # row, reference
        self._thermal: list[float] = []  # R, psi_f, temperatures, share: every period or none

    def append(
        self,
        t: float,
        out: ControlOutput,
        tau_load: float = float("nan"),
        setpoint: Setpoint | None = None,
        position: PositionLoop | None = None,
        thermal: ThermalTracker | None = None,
    ) -> None:
        """Record one period: with its ``setpoint``, a position or torque reference, and in
        position mode the ``position`` loop's count (after this period's update) and
        limit; with ``thermal``, its estimates after this period."""
        if thermal is not None:
            self._thermal.extend(
                (thermal.R, thermal.psi_f, thermal.t_winding_c, thermal.t_magnet_c, thermal.share)
            )
        if setpoint is not None and setpoint.kind is not _SPEED:
            row = len(self._t)
            if setpoint.kind is _POSITION and position is not None:
                limit = position.tuning.following_error_max
                self._position.extend((row, setpoint.theta_m, position.theta_m, limit))
            elif setpoint.kind is _TORQUE:
                self._torque.extend((row, setpoint.tau))
        self._t.append(t)
        self._tau.append(tau_load)
        self._flat.extend(self._pick(out))

    def build(self) -> Trace:
        """The columns as arrays."""
        n = len(self._t)
        rows = np.asarray(self._flat, dtype=float).reshape(-1, len(SIGNALS))
        position = _sparse(self._position, n, 3)
        (tau_ref,) = _sparse(self._torque, n, 1)
        thermal = None
        if self._thermal:
            table = np.asarray(self._thermal, dtype=float).reshape(n, len(THERMAL_COLUMNS))
            thermal = ThermalTrace(*(table[:, j].copy() for j in range(len(THERMAL_COLUMNS))))
        return Trace(
            t=np.asarray(self._t),
            tau_load=np.asarray(self._tau),
            signals={name: rows[:, j].copy() for j, name in enumerate(SIGNALS)},
            theta_m_ref=position[0],
            theta_m_hat=position[1],
            following_error_max=position[2],
            tau_ref=tau_ref,
            thermal=thermal,
        )


def _sparse(flat: list[float], n: int, width: int) -> list[np.ndarray | None]:
    """``width`` columns of ``n`` rows from records of a row and ``width`` values one after
    the other in ``flat``, NaN in the rows without one; ``width`` Nones without a record."""
    if not flat:
        return [None] * width
    table = np.asarray(flat, dtype=float).reshape(-1, width + 1)
    rows = table[:, 0].astype(int)
    cols: list[np.ndarray | None] = []
    for j in range(1, width + 1):
        col = np.full(n, math.nan)
        col[rows] = table[:, j]
        cols.append(col)
    return cols
