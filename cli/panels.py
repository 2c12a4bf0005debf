"""What ``drive plot`` and a run's figure draw, apart from the drawing: the samples of each
signal per node (``Series``, ``Axes``) and the panels they go on, per mode of the run
(``panels_for``: ``PANELS``, ``POSITION_PANELS``, ``TORQUE_PANELS``; ``THERMAL_PANELS`` under
any), with no plotting library to import, so that the files are read and checked before
matplotlib loads."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Panel:
    """One axes of the figure: a title, a unit, the signals drawn on it, the quantity its
    axis is labelled with, and a signal drawn as a band of +- its value (a limit), if any."""

    title: str
    unit: str
    signals: tuple[str, ...]
    quantity: str = ""
    limit: str = ""

    @property
    def columns(self) -> tuple[str, ...]:
        """The signals it reads: those drawn and the limit."""
        return (*self.signals, self.limit) if self.limit else self.signals


PANELS: tuple[Panel, ...] = (
    Panel("speed", "r/min", ("speed_rpm", "speed_ref_rpm", "true_speed_rpm"), "speed"),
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
"""The panels of a velocity run and of a file of frames (a dump, a log), top to bottom."""

CURRENTS = Panel("rotor-frame currents (A)", "A", ("i_d", "i_q", "i_q_ref"), "current")
"""The currents under a mode's panels, titled with their unit as those are."""

POSITION_PANELS: tuple[Panel, ...] = (
    Panel(
        "position, reference and true (turn)",
        "turn",
        ("position_ref_turn", "true_position_turn", "position_turn"),
        "position",
    ),
    Panel(
        "following error, reference - position (turn)",
        "turn",
        ("following_error_turn",),
        "following error",
        limit="following_error_max_turn",
    ),
    Panel("speed (r/min)", "r/min", ("speed_ref_rpm", "true_speed_rpm", "speed_rpm"), "speed"),
    CURRENTS,
)
"""The panels of a position run (a trace with ``position_ref_turn``)."""

TORQUE_PANELS: tuple[Panel, ...] = (
    Panel("torque, reference and true (N m)", "N m", ("torque_ref_nm", "true_torque_nm"), "torque"),
    CURRENTS,
)
"""The panels of a torque run (a trace with ``torque_ref_nm``)."""

THERMAL_PANELS: tuple[Panel, ...] = (
    Panel(
        "winding and magnet, estimated (deg C)",
        "deg C",
        ("t_winding_hat_c", "t_magnet_hat_c"),
        "temperature",
    ),
    Panel("current limit, derated (share)", "1", ("current_limit_share",), "share"),
)
"""The panels under a mode's of a trace whose host tracked R and psi_f (``t_winding_hat_c``)."""

MODE_PANELS: dict[str, tuple[Panel, ...]] = {
    "position_ref_turn": POSITION_PANELS,
    "torque_ref_nm": TORQUE_PANELS,
}
"""A trace's mode by the reference column it has (docs/inputs.md, "Trace columns"), and
that mode's panels; a file with neither is drawn with ``PANELS``."""

ALL_PANELS: tuple[Panel, ...] = tuple(
    dict.fromkeys((*PANELS, *POSITION_PANELS, *TORQUE_PANELS, *THERMAL_PANELS))
)
"""Every panel ``drive plot`` knows, top to bottom."""

COLUMNS: frozenset[str] = frozenset(name for p in ALL_PANELS for name in p.columns)
"""Every signal a panel reads."""

LABELS: dict[str, str] = {
    "speed_rpm": "speed (measured)",
    "true_speed_rpm": "speed (true, plant)",
    "speed_ref_rpm": "speed reference",
    "torque_load": "load torque (dynamometer)",
    "tau_load_hat": "load torque (observer estimate)",
    "i_q_ref": "i_q reference",
    "position_ref_turn": "position reference",
    "true_position_turn": "position (true, plant)",
    "position_turn": "position (host's count)",
    "following_error_turn": "following error",
    "following_error_max_turn": "limit",
    "torque_ref_nm": "torque reference",
    "true_torque_nm": "torque (true, plant)",
    "g_d_hat": "d-axis estimate",
    "g_q_hat": "q-axis estimate",
    "f_hat": "f estimate",
    "w_c0": "observer bandwidth",
    "t_winding_hat_c": "winding (from R)",
    "t_magnet_hat_c": "magnet (from psi_f)",
    "current_limit_share": "share of i_max",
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


def panels_for(found: set[str]) -> list[Panel]:
    """The panels of the modes whose reference column is in ``found`` (the signals a file
    has values of; in ``MODE_PANELS`` order, each panel once), else of ``PANELS``, and
    ``THERMAL_PANELS`` under them; a panel without a signal in ``found`` is left out."""
    modes = [panels for column, panels in MODE_PANELS.items() if column in found]
    chosen = dict.fromkeys(p for panels in [*(modes or [PANELS]), THERMAL_PANELS] for p in panels)
    return [p for p in chosen if any(name in found for name in p.signals)]


def panels_of(signals: tuple[str, ...]) -> list[Panel]:
    """The panels that show ``signals`` (each on the first panel of ``ALL_PANELS`` that has
    it), in that order; a signal of no panel gets one of its own, below (unit unknown)."""
    home: dict[str, Panel] = {}
    for p in ALL_PANELS:
        for name in p.signals:
            home.setdefault(name, p)
    panels = [
        Panel(p.title, p.unit, kept, p.quantity, p.limit)
        for p in ALL_PANELS
        if (kept := tuple(n for n in p.signals if n in signals and home[n] is p))
    ]
    return panels + [Panel(name, "", (name,)) for name in signals if name not in home]
