"""Settings of a commissioning run: the limits the user gives and the procedure's own tuning."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from can_protocol.errors import InvalidInput
from drive.control import rpm_to_rad_s
from drive.files import ENCODER_RANGES


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not (
            isinstance(value, (int, float)) and math.isfinite(value) and value > 0
        ):
            raise InvalidInput(f"{name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class CommissionLimits:
    """What commissioning never exceeds.

    The defaults are safe for the paper's motor (Table 1: rated 14.3 A, 540 V DC link) and for
    most servo motors of its size: a third of the rated current, a quarter of the speed the DC
    link allows, and a voltage far below the DC link.

    Parameters
    ----------
    i_max : float
        Largest stator current vector magnitude (= phase peak, amplitude-invariant frame), A.
        References stay at or below ``0.8 i_max``; a measurement beyond ``i_max`` aborts.
    speed_max_rpm : float
        Largest mechanical speed, r/min (either direction). The back-EMF test runs at half of
        it; a speed estimate beyond it aborts.
    u_max : float
        Largest commanded voltage vector magnitude, V. Every command is clipped to it (and to
        0.95 times the inscribed circle of the hexagon of the DC link reported in ``Status``).
    """

    i_max: float = 5.0
    speed_max_rpm: float = 1000.0
    u_max: float = 150.0

    def __post_init__(self) -> None:
        _positive(self, "i_max", "speed_max_rpm", "u_max")

    @property
    def speed_max(self) -> float:
        """``speed_max_rpm`` in rad/s (mechanical)."""
        return rpm_to_rad_s(self.speed_max_rpm)


class IdentifyAt(Enum):
    """Who runs the identification's steps (docs/protocol.md, "Board identification")."""

    HOST = "host"
    """The host, a ``VoltageCommand`` every period: the board's watchdog needs every one."""
    BOARD = "board"
    """The board on its own clock (``IdentifyRequest``); refused by a board without it."""
    AUTO = "auto"
    """The board where its ``Identity`` announces it (``placements`` bit 3), else the host."""


@dataclass(frozen=True)
class CommissionConfig:
    """Everything a commissioning run needs besides the frames.

    Parameters
    ----------
    pole_pairs : int
        Pole pairs of the motor (the one thing the user states; checked against the encoder).
    counts_per_rev : int
        Encoder counts of one mechanical turn.
    limits : CommissionLimits
        Current, speed and voltage never exceeded.
    node_id : int
        Node id of the axis (1..15).
    T_s : float
        Sampling period of the ECU, s.
    heartbeat_period_s : float
        HostHeartbeat period, s of ECU time (counted in Feedback periods).
    resend_after_s : float
        A Control request not reflected in Status after this long is sent again, s of ECU time.
    feedback_timeout_s : float
        Wall-clock time (the ``now`` handed in) without any frame after which the run is given
        up as an error, s. Longer than a lockstep ECU's own timeout (after which it sends a
        fresh Feedback to a host that started late), far longer than any real period.
    current_bandwidth : float
        Slower closed-loop pole of the PI current loop, rad/s (designed from the R and L found,
        the rate and the one-period delay: ``loops.CurrentLoop``); below about 2.9 kHz the rate,
        not this number, sets the loop (the fastest real double pole, at z = 1/2).
    speed_bandwidth : float
        Bandwidth of the speed loop of the back-EMF and stop steps, rad/s.
    standstill_rpm : float
        Largest speed accepted before the power stage is switched on, r/min: every method
        assumes a rotor at rest at the start.
    identify : IdentifyAt
        Who runs the steps: the host (the default: a lockstep run's results stay bit for bit
        the same), the board, or the board where it can.
    """

    pole_pairs: int = 4
    counts_per_rev: int = 16384
    limits: CommissionLimits = field(default_factory=CommissionLimits)
    node_id: int = 1
    T_s: float = 1e-4
    heartbeat_period_s: float = 0.01
    resend_after_s: float = 0.005
    feedback_timeout_s: float = 3.0
    current_bandwidth: float = 2000.0
    speed_bandwidth: float = 30.0
    standstill_rpm: float = 5.0
    identify: IdentifyAt = IdentifyAt.HOST

    def __post_init__(self) -> None:
        if isinstance(self.pole_pairs, bool) or int(self.pole_pairs) != self.pole_pairs:
            raise InvalidInput(f"pole_pairs must be a whole number, got {self.pole_pairs!r}")
        if not 1 <= self.pole_pairs <= 64:
            raise InvalidInput(f"pole_pairs must lie in 1..64, got {self.pole_pairs!r}")
        # Up to what a motor file and Feedback's 20-bit encoder_count carry.
        most = int(ENCODER_RANGES["counts_per_rev"].hi)
        if int(self.counts_per_rev) != self.counts_per_rev or not (
            64 <= self.counts_per_rev <= most
        ):
            raise InvalidInput(
                f"counts_per_rev must be a whole number in 64..{most}, got {self.counts_per_rev!r}"
            )
        if not (isinstance(self.node_id, int) and 1 <= self.node_id <= 15):
            raise InvalidInput(f"node_id must lie in 1..15, got {self.node_id!r}")
        _positive(
            self,
            "T_s",
            "heartbeat_period_s",
            "resend_after_s",
            "feedback_timeout_s",
            "current_bandwidth",
            "speed_bandwidth",
            "standstill_rpm",
        )

    @property
    def speed_estimate_bandwidth(self) -> float:
        """Bandwidth of the host's tracking speed estimate, rad/s: 500, or 0.25/T_s at low
        rates (its forward-Euler double pole at ``1 - w_b T_s`` stays at or above 0.75)."""
        return min(500.0, 0.25 / self.T_s)

    def periods(self, seconds: float) -> int:
        """Whole sampling periods in ``seconds`` (at least one)."""
        return max(1, round(seconds / self.T_s))
