"""A run's per-period record of the host's signals, as columns.

Appending one tuple of plain floats a period to a list is the cheapest thing a 10 kHz loop can
do; the columns become NumPy arrays once, when the run is over.
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import itemgetter

import numpy as np

from drive.controller import ControlOutput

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
        Load torque commanded to the dynamometer, N m (NaN where unknown).
    signals : dict of str to numpy.ndarray
        One column per name of ``SIGNALS``: speed_rpm, speed_ref_rpm, i_d, i_q, i_q_ref, u_d,
        u_q, g_d_hat, g_q_hat, w_c0, f_hat.
    true_speed_rpm : numpy.ndarray or None
        The plant's true shaft speed at each t_k, r/min, where the run had a simulated plant
        to read it from (in process, lockstep); None on a real bench.
    """

    t: np.ndarray
    tau_load: np.ndarray
    signals: dict[str, np.ndarray]
    true_speed_rpm: np.ndarray | None = None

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
        # One row per period, the kept fields picked by one C call and stored with one
        # append: a list per column costs a Python-level loop iteration per signal.
        self._rows: list[tuple[float, ...]] = []
        self._pick = itemgetter(*(ControlOutput._fields.index(name) for name in SIGNALS))

    def append(self, t: float, out: ControlOutput, tau_load: float = float("nan")) -> None:
        """Record one period."""
        self._rows.append((t, tau_load, *self._pick(out)))

    def build(self) -> Trace:
        """The columns as arrays."""
        cols = list(zip(*self._rows, strict=True)) or [()] * (2 + len(SIGNALS))
        return Trace(
            t=np.asarray(cols[0]),
            tau_load=np.asarray(cols[1]),
            signals={name: np.asarray(col) for name, col in zip(SIGNALS, cols[2:], strict=True)},
        )
