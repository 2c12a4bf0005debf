"""`drive commission`: identify a PMSM over the bus, with the frames of normal operation.

From what the host always sees (``Feedback``'s currents and counts, ``Status``'s DC link, the
voltage it commands) the steps find the encoder offset, R, L, psi_f, J and B, each planned from
what was found before it; the methods, the limits and the accuracy measured are in
docs/running.md ("Running, commissioning, dumping"). ``CommissionNode`` is the sans-I/O node
(``on_frame``/``tick``); ``drive.runtime`` moves its frames. ``HostPlacementCommit`` leaves a
board in the host placement after ``drive commission --placement drive``'s check on a bus.
``StepRunner`` runs the steps within the limits: the host's node on ``Feedback``, a board that
identifies on its own clock on its samples (docs/protocol.md, "Board identification").
"""

from __future__ import annotations

from drive.commission.config import CommissionConfig, CommissionLimits, IdentifyAt
from drive.commission.leave import HostPlacementCommit
from drive.commission.node import METHODS, CommissionNode
from drive.commission.result import CommissionResult, CommissionStats
from drive.commission.runner import StepRunner, Stopping
from drive.commission.steps import (
    CommissionError,
    Findings,
    PeriodInput,
    Reason,
    Step,
    default_plan,
)

__all__ = [
    "METHODS",
    "CommissionConfig",
    "CommissionError",
    "CommissionLimits",
    "CommissionNode",
    "CommissionResult",
    "CommissionStats",
    "Findings",
    "HostPlacementCommit",
    "IdentifyAt",
    "PeriodInput",
    "Reason",
    "Step",
    "StepRunner",
    "Stopping",
    "default_plan",
]
