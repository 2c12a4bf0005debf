"""A run's per-period record of the host's signals, as columns.

Appending plain floats to lists is the cheapest thing a 10 kHz loop can do; the columns become
NumPy arrays once, when the run is over.
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import itemgetter

import numpy as np

from drive.control import ControlOutput

SIGNALS: tuple[str, ...] = tuple(
    name for name in ControlOutput._fields if name not in ("u_alpha", "u_beta", "theta_e")
)
"""The ControlOutput fields kept in a trace (the telemetry signal names of docs/design.md)."""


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
    """

    t: np.ndarray
    tau_load: np.ndarray
    signals: dict[str, np.ndarray]
    true_speed_rpm: np.ndarray | None = None
    true_theta_m: np.ndarray | None = None
    true_torque_nm: np.ndarray | None = None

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

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def __len__(self) -> int:
        return len(self.t)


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

    def append(self, t: float, out: ControlOutput, tau_load: float = float("nan")) -> None:
        """Record one period."""
        self._t.append(t)
        self._tau.append(tau_load)
        self._flat.extend(self._pick(out))

    def build(self) -> Trace:
        """The columns as arrays."""
        rows = np.asarray(self._flat, dtype=float).reshape(-1, len(SIGNALS))
        return Trace(
            t=np.asarray(self._t),
            tau_load=np.asarray(self._tau),
            signals={name: rows[:, j].copy() for j, name in enumerate(SIGNALS)},
        )
