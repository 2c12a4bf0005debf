"""The control law and the supervisor of a PMSM drive, free of I/O.

Conventions used throughout the project
---------------------------------------
Units
    SI everywhere: A, V, ohm, H, Wb, N m, kg m^2, rad, rad/s, s. A name says when a value is
    not SI: ``speed_rpm`` is in revolutions per minute (mechanical), ``*_us`` in microseconds.
Symbols
    The paper's symbols with a frame suffix: ``i_dq`` (rotor frame), ``u_ab`` (stationary
    alpha-beta frame), ``i_a``/``i_b`` phase currents of phases a and b, ``w_m`` mechanical
    angular speed, ``w_e = p * w_m`` electrical angular speed, ``theta_e`` electrical angle,
    ``psi_f`` permanent-magnet flux linkage, ``tau_load`` load torque, ``p`` pole pairs.
Frames
    Amplitude-invariant Clarke transform (``i_alpha = i_a``), Park rotation by ``theta_e``;
    the d axis points along the magnet flux, so the back-EMF is ``w_e * psi_f`` on the q axis and
    the torque is ``1.5 * p * psi_f * i_q`` (eq. 2).
Time
    Sampling instants ``t_k = k * T_s``. The voltage computed from the samples taken at t_k is
    applied over [t_(k+1), t_(k+2)): one period of computation delay (docs/design.md, timing).
Parameters
    Physical parameters (``MotorParams``) are frozen dataclasses and describe one motor. The plant
    holds the motor's true parameters; each controller holds its own estimate. Tuning (gains,
    bandwidths, limits) lives in separate frozen dataclasses.
Cores
    Modules of this package do not import ``can``, ``threading`` or read a clock: inputs in,
    outputs out. ``compute``-style methods change nothing; ``update`` moves state forward with what
    was really applied.
"""
