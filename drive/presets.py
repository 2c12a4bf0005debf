"""Named controller configurations, as ``drive run --controller NAME`` spells them.

``improved_paper`` is the paper's tuning as printed (section 6). ``improved`` raises only the
ESO bandwidth w0 of the speed loop, 300 -> 1500 rad/s, and keeps the structure and everything
else: the dual ESO's slowest poles sit at 0.27 w0 and 0.29 w0 (paper-notes.md), so w0 = 300
estimates the load in about 12 ms, slower than the PI baseline reacts (its crossover is near
470 rad/s), and the load dip is then barely smaller than the baseline's. At w0 = 1500 the dip is
below 0.6x the baseline's, at the price of more encoder noise in i_q (measured in the README).
"""

from __future__ import annotations

from drive.controller import ControllerConfig, Scheme
from drive.tuning import AdrcSpeedTuning

ADRC_TUNED = AdrcSpeedTuning(w0=1500.0)
"""The ADRC tuning of the ``improved`` preset."""

PRESETS: dict[str, ControllerConfig] = {
    "baseline": ControllerConfig(scheme=Scheme.BASELINE),
    "improved": ControllerConfig(scheme=Scheme.IMPROVED, adrc=ADRC_TUNED),
    "improved_paper": ControllerConfig(scheme=Scheme.IMPROVED),
}
"""Controller configurations by name."""
