"""What ``drive plot`` and a run's figure draw, apart from the drawing: the samples of each
signal per node (``Series``, ``Axes``) and the panels they go on (``PANELS``), with no plotting
library to import, so that the files are read and checked before matplotlib loads."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Panel:
    """One axes of the figure: a title, a unit, the signals drawn on it and the quantity
    its axis is labelled with."""

    title: str
    unit: str
    signals: tuple[str, ...]
    quantity: str = ""


PANELS: tuple[Panel, ...] = (
    Panel("speed", "r/min", ("speed_rpm", "speed_ref_rpm"), "speed"),
    Panel("load torque", "N m", ("torque_load", "tau_load_hat"), "torque"),
    Panel("rotor-frame currents", "A", ("i_d", "i_q", "i_q_ref"), "current"),
    Panel("phase currents", "A", ("i_a", "i_b"), "current"),
    Panel("rotor-frame voltages", "V", ("u_d", "u_q"), "voltage"),
    Panel("stationary-frame voltages", "V", ("u_alpha", "u_beta"), "voltage"),
    Panel("DC link", "V", ("u_dc",), "voltage"),
    Panel("current disturbance observer", "A/s", ("g_d_hat", "g_q_hat"), "disturbance"),
    Panel("ADRC total disturbance", "rad/s²", ("f_hat",), "disturbance"),
    Panel("ADRC observer bandwidth", "rad/s", ("w_c0",), "bandwidth"),
)
"""Everything ``drive plot`` knows how to draw, top to bottom."""

LABELS: dict[str, str] = {
    "speed_rpm": "speed (measured)",
    "true_speed_rpm": "speed (true, plant)",
    "speed_ref_rpm": "speed reference",
    "torque_load": "load torque (dynamometer)",
    "tau_load_hat": "load torque (observer estimate)",
    "i_q_ref": "i_q reference",
    "g_d_hat": "d-axis estimate",
    "g_q_hat": "q-axis estimate",
    "f_hat": "f estimate",
    "w_c0": "observer bandwidth",
}
"""Legend labels where the signal's name is not one already."""


def is_reference(name: str) -> bool:
    """A reference is drawn dashed, under what follows it."""
    return name.endswith("_ref") or "_ref_" in name


@dataclass(frozen=True, slots=True)
class Series:
    """One signal's samples: time from the first row of the file, s, and values."""

    t: list[float]
    values: list[float]


Axes = dict[int | None, dict[str, Series]]
"""Per node (None: a file without a node column, a run's trace), the samples per signal."""


def panels_of(signals: tuple[str, ...]) -> list[Panel]:
    """The panels that show ``signals``, in ``PANELS`` order; a signal of no panel gets one
    of its own, below (unit unknown)."""
    known = {name for p in PANELS for name in p.signals}
    panels = [
        Panel(p.title, p.unit, tuple(n for n in p.signals if n in signals), p.quantity)
        for p in PANELS
        if any(n in signals for n in p.signals)
    ]
    return panels + [Panel(name, "", (name,)) for name in signals if name not in known]
