"""`drive commission`: identify a PMSM over the bus, with the frames of normal operation.

The host sees what it always sees: the phase currents and encoder counts of ``Feedback``, the
DC link of ``Status``, and the voltage it commands itself. From those alone, in the way real
drives commission a motor:

=============  ================================================================================
step           method
=============  ================================================================================
align          a DC voltage vector at electrical angle 0 pulls the d axis onto it (voltage mode:
               the back-EMF damps the swing); the count at rest gives the encoder offset
resistance     DC injection on the aligned d axis at four current levels; R is the slope of
               u(i), so the inverter's drop (the intercept) cancels
inductance     voltage steps on the d axis; L = R int (i_end - i) dt / (i_end - i_start), which
               needs no model of the one-period delay
rotate         a PI-controlled current vector turns 2.25 electrical turns: the count change
               checks the pole pairs and the direction; aligned again at pi/2: second offset
spin_up        constant i_q (i_d = 0) from rest: the acceleration record of the inertia fit
back_emf       a PI speed loop holds half the speed limit; psi_f = (u_q - R i_q) / w_e averaged
coast_down     i_d = i_q = 0 (regulated, not open terminals): only friction decelerates; then
               J and B by least squares over acceleration, steady speed and coast-down
stop           the speed loop, now tuned from J, brings the rotor to rest
=============  ================================================================================

``CommissionNode`` is the sans-I/O node (``on_frame``/``tick``, like ``drive.host.HostNode``);
``can_protocol.runner`` moves its frames. Limits (``CommissionLimits``) are never exceeded:
every command is clipped to the voltage limit, references stay at 80 % of the current limit
and at half the speed limit, and a measurement beyond a limit stops the run.
"""

from __future__ import annotations

from drive.commission.config import CommissionConfig, CommissionLimits
from drive.commission.node import (
    METHODS,
    CommissionNode,
    CommissionResult,
    CommissionStats,
)
from drive.commission.steps import CommissionError, Findings, PeriodInput, Step, default_plan

__all__ = [
    "METHODS",
    "CommissionConfig",
    "CommissionError",
    "CommissionLimits",
    "CommissionNode",
    "CommissionResult",
    "CommissionStats",
    "Findings",
    "PeriodInput",
    "Step",
    "default_plan",
]
