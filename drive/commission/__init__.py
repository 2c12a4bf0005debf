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
               u(i), so the inverter's drop (the intercept, dead time included) cancels
inductance     voltage steps on the d axis; the sum of the errors to the new steady state gives
               tau exactly at any rate, L = R tau; a tau the rate cannot resolve stops the run,
               naming the rate that would do
rotate         a current vector turns 2.25 electrical turns, paced by the rotor's lag: the count
               change checks the pole pairs and the direction; aligned again at pi/2
spin_up        a slow current ramp probes k_t / J, then the constant i_q that reaches half the
               speed limit in 0.3 s
back_emf       a PI speed loop holds the test speed with a d-axis bias current, +i_d then -i_d
               (the dead-time error falls on d, and what it leaves on q reverses with i_d);
               psi_f = (u_q - R i_q - w_e L i_d - e_q) / w_e, the mean of the two
inertia        a sinusoidal q voltage on top of the one holding the test speed (voltage mode:
               the sensors' noise is not turned into torque); J from the complex amplitudes
               of angle and current at that frequency (``fit.oscillation_fit``)
coast_down     the power stage off (DISABLE_OPERATION: the bridge open, no current, Feedback
               still sent): friction alone decelerates; B = J / tau from the angle's decay,
               then ENABLE_OPERATION again at speed with the back-EMF as the first voltage
stop           the speed loop, now tuned from J, ramps the rotor to rest at a planned rate
=============  ================================================================================

Every current loop is designed in discrete time for the sampling period and the one-period
computation delay (``loops.CurrentLoop``: real closed-loop poles, no overshoot), so the steps
run at the 1-4 kHz a classic CAN bus carries as well as at 10 kHz.

``CommissionNode`` is the sans-I/O node (``on_frame``/``tick``, like ``drive.host.node.HostNode``);
``drive.runtime.runner`` moves its frames. Limits (``CommissionLimits``) are never exceeded:
every command is clipped to the voltage limit (and to the DC link of ``Status``), references
stay at 80 % of the current limit and at half the speed limit, and a measurement beyond a limit
stops the run.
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
