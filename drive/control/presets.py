"""Named controller configurations, as ``drive run --controller NAME`` spells them.

``baseline`` and ``improved`` are rule-based: ``drive.control.rules`` computes every gain from the
motor file, the encoder and the control rate when the controller is built (docs/tuning.md), so they
hold on any motor the rules accept. ``baseline_2dof`` is ``baseline`` with integral action in
its current loop (``CurrentLoopTuning.integral``; docs/control.md). ``baseline_robust`` is
``baseline`` with its PI designed by the J-band rule for J 0.5-10x (``Bandwidths.j_ratio_max``;
docs/control.md, "The speed rule over a J band"). ``baseline_paper`` and
``improved_paper`` are the paper's printed gains (section 6), meant for Table 1's motor at
10 kHz: deadbeat current loops, the PI's kp = 0.14 A per r/min, ki = 6.4, ADRC kp = w0 = 300.
"""

from __future__ import annotations

from can_protocol.errors import InvalidInput
from drive.control.controller import ControllerConfig, Scheme
from drive.control.tuning import Bandwidths, CurrentLoopTuning

ROBUST_J_RATIO_MAX = 10.0
"""The J band of ``baseline_robust``: plant J from 0.5 to this times the model's."""

PRESETS: dict[str, ControllerConfig] = {
    "baseline": ControllerConfig(scheme=Scheme.BASELINE, rule=Bandwidths()),
    "improved": ControllerConfig(scheme=Scheme.IMPROVED, rule=Bandwidths()),
    "baseline_2dof": ControllerConfig(
        scheme=Scheme.BASELINE, rule=Bandwidths(), current=CurrentLoopTuning(integral=True)
    ),
    "baseline_robust": ControllerConfig(
        scheme=Scheme.BASELINE, rule=Bandwidths(j_ratio_max=ROBUST_J_RATIO_MAX)
    ),
    "baseline_paper": ControllerConfig(scheme=Scheme.BASELINE),
    "improved_paper": ControllerConfig(scheme=Scheme.IMPROVED),
}
"""Controller configurations by name."""


def preset(name: str) -> ControllerConfig:
    """The configuration named ``name``.

    Raises
    ------
    InvalidInput
        One line: the unknown name and the names there are.
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise InvalidInput(
            f"unknown controller {name!r}; choose from {', '.join(PRESETS)}"
        ) from None
