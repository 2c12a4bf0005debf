"""Bus load of a drive configuration, and the highest control rate that fits.

Frame lengths are worst-case (11- or 29-bit identifiers, stuffing and the 3-bit interframe
space included; CAN FD's two rates counted as an upper bound); the formulas and the resulting
table are in docs/protocol.md ("Bus budget"). One Feedback and one VoltageCommand per period at
1 Mbit/s classic CAN (2 x 135 bits) fit 3.70 kHz at 100 % load. In the drive placement
(``BusTraffic.placement``) the per-period pair is a decimated Feedback and a CurrentSetpoint
at the host's setpoint rate, or a share of one GroupSetpoint (``BusTraffic.grouped``). Axes of
different placements or rates on one bus: ``SharedBus``, one ``BusTraffic`` per axis, summed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .codec import LAYOUTS
from .errors import InvalidInput
from .messages import GROUP_SLOTS

DEFAULT_LOAD_LIMIT_PERCENT = 80.0
"""Highest bus load a configuration may plan for: headroom for retransmissions and events."""

ANNOUNCED = ("Identity", "Limits", "Encoder", "Diagnostics")
"""The ECU's low-rate frames: identity and limits at 1 Hz, Diagnostics at 10 Hz (DBC cycle
times; the extra copies an ECU sends at start and for a new host are negligible)."""


def _cycle_s(name: str) -> float:
    cycle = LAYOUTS[name].cycle_time_s
    if cycle is None:
        raise ValueError(f"{name} has no GenMsgCycleTime in the DBC")
    return cycle


COMMAND_OF_PLACEMENT = {"host": "VoltageCommand", "drive": "CurrentSetpoint"}
"""The host's per-period answer to a Feedback, by placement."""

FD_DATA_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


@dataclass(frozen=True, slots=True)
class FrameBits:
    """Length of one frame, split by the bitrate each part is sent at.

    Attributes
    ----------
    nominal : int
        Bits at the nominal (arbitration) bitrate; all of a classic frame.
    data : int
        Bits at the data bitrate (CAN FD data phase); 0 for classic CAN.
    """

    nominal: int
    data: int = 0

    @property
    def total(self) -> int:
        """All bits of the frame."""
        return self.nominal + self.data

    def duration_s(self, bitrate: float, data_bitrate: float | None = None) -> float:
        """Time on the bus, s, at ``bitrate`` (and ``data_bitrate`` for the data phase), bit/s."""
        return self.nominal / bitrate + self.data / (data_bitrate or bitrate)


def classic_frame_bits(
    n_bytes: int, worst_case_stuffing: bool = True, extended: bool = False
) -> int:
    """Bits of a classic CAN data frame with ``n_bytes`` (0..8) data bytes, with IFS; a
    standard (11-bit) identifier, or an extended (29-bit) one."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"a classic CAN frame has 0..8 data bytes, got {n_bytes}")
    extra = 20 if extended else 0  # SRR, IDE and 18 identifier bits, all stuffed
    bits = 47 + extra + 8 * n_bytes
    if worst_case_stuffing:
        bits += (34 + extra + 8 * n_bytes - 1) // 4
    return bits


def fd_frame_bits(n_bytes: int, worst_case_stuffing: bool = True) -> FrameBits:
    """Bits of a CAN FD standard data frame with bit-rate switching, split by phase."""
    if n_bytes not in FD_DATA_LENGTHS:
        raise ValueError(f"a CAN FD frame has one of {FD_DATA_LENGTHS} data bytes, got {n_bytes}")
    crc_bits = 17 if n_bytes <= 16 else 21
    fixed_stuff = 1 + (4 + crc_bits) // 4
    arbitration, tail = 17, 13
    data = 1 + 4 + 8 * n_bytes + 4 + crc_bits + fixed_stuff
    if worst_case_stuffing:
        stuff_total = (22 + 8 * n_bytes - 1) // 4
        stuff_arbitration = (arbitration - 1) // 4
        arbitration += stuff_arbitration
        data += stuff_total - stuff_arbitration
    return FrameBits(nominal=arbitration + tail, data=data)


def frame_bits(n_bytes: int, fd: bool = False, worst_case_stuffing: bool = True) -> FrameBits:
    """Bits of a standard data frame, classic or CAN FD (see the module docstring)."""
    if fd:
        return fd_frame_bits(n_bytes, worst_case_stuffing)
    return FrameBits(nominal=classic_frame_bits(n_bytes, worst_case_stuffing))


@dataclass(frozen=True, slots=True)
class BusTraffic:
    """The frames a drive configuration puts on one bus.

    Parameters
    ----------
    rate_hz : float
        Control rate: Feedback and VoltageCommand frames per second, per node; in the drive
        placement the host's setpoint rate (Feedback and CurrentSetpoint).
    bitrate : int
        Nominal bitrate, bit/s.
    fd : bool
        CAN FD frames (with bit-rate switching when ``data_bitrate`` is given).
    data_bitrate : int, optional
        CAN FD data-phase bitrate, bit/s; None means the nominal bitrate.
    telemetry_frames_per_s : float
        Telemetry frames per second at a fixed rate, per node.
    telemetry_frames_per_period : float
        Telemetry frames per control period, per node (the host's telemetry, 4 frames every
        N periods: its share grows with the rate).
    status_hz, heartbeat_hz : float
        Status and HostHeartbeat frames per second, per node.
    ecu_info : bool
        Count the ECU's low-rate frames (``ANNOUNCED``: Identity, Limits, Encoder at 1 Hz,
        Diagnostics at 10 Hz, the DBC's cycle times), per node.
    nodes : int
        Drives (node ids) on the bus, each with this traffic.
    other_load_percent : float
        Other devices' traffic on the same bus, percent of the nominal bitrate (for example
        a simulated background node, ``drive sim --background``).
    authenticated : bool
        SecOC on: the ECU adds one ``FreshnessSync`` per cyclic ``Status``.
    placement : str
        ``"host"`` (the host answers every Feedback with a VoltageCommand) or ``"drive"`` (a
        CurrentSetpoint answers every decimated Feedback).
    grouped : int
        Drive placement: the axes (1..4) whose setpoints share one ``GroupSetpoint`` with
        this one, each paying its share of the frame; 1: a CurrentSetpoint of its own.
    """

    rate_hz: float
    bitrate: int = 1_000_000
    fd: bool = False
    data_bitrate: int | None = None
    telemetry_frames_per_s: float = 0.0
    telemetry_frames_per_period: float = 0.0
    status_hz: float = 100.0
    heartbeat_hz: float = 100.0
    nodes: int = 1
    ecu_info: bool = True
    other_load_percent: float = 0.0
    authenticated: bool = False
    placement: str = "host"
    grouped: int = 1

    def __post_init__(self) -> None:
        names = (
            "rate_hz",
            "telemetry_frames_per_s",
            "telemetry_frames_per_period",
            "status_hz",
            "heartbeat_hz",
        )
        for name in (*names, "other_load_percent"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInput(f"{name} must be a finite number >= 0, got {value!r}")
        if self.bitrate <= 0 or (self.data_bitrate is not None and self.data_bitrate <= 0):
            raise InvalidInput("bitrates must be positive")
        if self.nodes < 1:
            raise InvalidInput(f"nodes must be >= 1, got {self.nodes}")
        if self.placement not in COMMAND_OF_PLACEMENT:
            raise InvalidInput(f"placement must be host or drive, got {self.placement!r}")
        if not 1 <= self.grouped <= GROUP_SLOTS or (self.grouped > 1 and self.placement != "drive"):
            raise InvalidInput(
                f"grouped must be 1..{GROUP_SLOTS} axes of the drive placement, got {self.grouped}"
            )

    def frame_time_s(self, message_name: str) -> float:
        """Worst-case time on the bus of one frame of a DBC message, s."""
        bits = frame_bits(LAYOUTS[message_name].dlc, self.fd)
        return bits.duration_s(self.bitrate, self.data_bitrate if self.fd else None)

    def period_time_s(self) -> float:
        """Bus time of the per-period frames of all nodes for one period, s."""
        if self.grouped > 1:
            command = self.frame_time_s("GroupSetpoint") / self.grouped
        else:
            command = self.frame_time_s(COMMAND_OF_PLACEMENT[self.placement])
        return self.nodes * (
            self.frame_time_s("Feedback")
            + command
            + self.telemetry_frames_per_period * self.frame_time_s("TelemetrySpeed")
        )

    def background_load(self) -> float:
        """Bus load (fraction) of everything but the per-period frames, other devices'
        traffic included."""
        return self.other_load_percent / 100.0 + self.nodes * (
            self.status_hz * self.frame_time_s("Status")
            + self.heartbeat_hz * self.frame_time_s("HostHeartbeat")
            + self.telemetry_frames_per_s * self.frame_time_s("TelemetrySpeed")
            + (sum(self.frame_time_s(n) / _cycle_s(n) for n in ANNOUNCED) if self.ecu_info else 0)
            + (self.status_hz * self.frame_time_s("FreshnessSync") if self.authenticated else 0.0)
        )


def bus_load_percent(traffic: BusTraffic) -> float:
    """Bus load of ``traffic`` with worst-case stuffing, percent."""
    return 100.0 * (traffic.rate_hz * traffic.period_time_s() + traffic.background_load())


def max_control_rate_hz(
    traffic: BusTraffic, limit_percent: float = DEFAULT_LOAD_LIMIT_PERCENT
) -> float:
    """Highest control rate whose load stays within ``limit_percent`` (``rate_hz`` is ignored).

    Returns
    -------
    float
        Hz; 0 when the background traffic alone exceeds the limit.
    """
    headroom = limit_percent / 100.0 - traffic.background_load()
    return max(0.0, headroom / traffic.period_time_s())


class BusBudgetError(InvalidInput):
    """A configuration does not fit the bus. The message gives the numbers.

    Attributes
    ----------
    load_percent, limit_percent, max_rate_hz : float
        The planned load, the limit and the highest control rate that fits.
    """

    def __init__(self, traffic: BusTraffic, load_percent: float, limit_percent: float) -> None:
        self.traffic = traffic
        self.load_percent = load_percent
        self.limit_percent = limit_percent
        self.max_rate_hz = max_control_rate_hz(traffic, limit_percent)
        telemetry_fps = (
            traffic.telemetry_frames_per_s + traffic.telemetry_frames_per_period * traffic.rate_hz
        )
        super().__init__(
            f"bus load {load_percent:.1f} % exceeds the {limit_percent:g} % limit at"
            f" {traffic.rate_hz:g} Hz on {_bus_kind(traffic)} ({traffic.nodes} node(s),"
            f" {telemetry_fps:g} telemetry frames/s"
            + _other_traffic(traffic)
            + f"); the highest control rate that fits is {math.floor(self.max_rate_hz):d} Hz"
        )


def _bus_kind(traffic: BusTraffic) -> str:
    """The bus of ``traffic`` as a refusal names it."""
    if traffic.fd:
        data = (traffic.data_bitrate or traffic.bitrate) / 1e6
        return f"CAN FD {traffic.bitrate / 1e6:g}/{data:g} Mbit/s"
    return f"classic CAN {traffic.bitrate / 1e3:g} kbit/s"


def _other_traffic(traffic: BusTraffic) -> str:
    """Other devices' share of the bus, as a refusal names it ("" for none)."""
    if not traffic.other_load_percent:
        return ""
    return f", {traffic.other_load_percent:g} % other traffic"


def check_bus_budget(
    traffic: BusTraffic, limit_percent: float = DEFAULT_LOAD_LIMIT_PERCENT
) -> float:
    """Refuse a configuration that does not fit.

    Returns
    -------
    float
        The bus load, percent, when it is within ``limit_percent``.

    Raises
    ------
    BusBudgetError
        When it is not; the message gives the load, the limit and the highest rate that fits.
    """
    load = bus_load_percent(traffic)
    if load > limit_percent:
        raise BusBudgetError(traffic, load, limit_percent)
    return load


_BUS_FIELDS = ("bitrate", "fd", "data_bitrate", "other_load_percent")
"""What the axes of one ``SharedBus`` share: the bus, and the other devices on it."""


@dataclass(frozen=True, slots=True)
class SharedBus:
    """Axes of different placements or rates on one bus, each with its own traffic.

    Parameters
    ----------
    axes : tuple of BusTraffic
        One per axis (its ``nodes`` counts axes alike), all with the same bitrates, frames and
        other devices' traffic, which is counted once.
    """

    axes: tuple[BusTraffic, ...]

    def __post_init__(self) -> None:
        if not self.axes:
            raise InvalidInput("a shared bus needs at least one axis")
        first = self.axes[0]
        for name in _BUS_FIELDS:
            if any(getattr(a, name) != getattr(first, name) for a in self.axes):
                raise InvalidInput(f"the axes of one bus differ in {name}")

    def rated_load(self) -> float:
        """Bus load (fraction) of every axis's per-period frames at its own rate."""
        return sum(a.rate_hz * a.period_time_s() for a in self.axes)

    def background_load(self) -> float:
        """Bus load (fraction) of everything else, other devices' traffic counted once."""
        other = self.axes[0].other_load_percent / 100.0
        return other + sum(a.background_load() - other for a in self.axes)

    def load_percent(self) -> float:
        """Bus load with worst-case stuffing, percent."""
        return 100.0 * (self.rated_load() + self.background_load())

    def scale_that_fits(self, limit_percent: float = DEFAULT_LOAD_LIMIT_PERCENT) -> float:
        """The factor by which every axis's rate may be multiplied, alike, for the load to
        stay within ``limit_percent``: 0 when the rest alone exceeds it (for axes alike,
        ``max_control_rate_hz`` over their rate)."""
        headroom = limit_percent / 100.0 - self.background_load()
        return max(0.0, headroom / self.rated_load())

    def describe(self) -> str:
        """The axes by placement and rate, as a refusal names them ("2 in the host placement at
        10000 Hz, 1 in the drive placement at 1000 Hz")."""
        groups: dict[tuple[str, float], int] = {}
        for a in self.axes:
            groups[a.placement, a.rate_hz] = groups.get((a.placement, a.rate_hz), 0) + a.nodes
        return ", ".join(
            f"{n} in the {placement} placement at {rate:g} Hz"
            for (placement, rate), n in groups.items()
        )


class SharedBusBudgetError(InvalidInput):
    """Axes of different placements or rates that do not fit their bus together.

    Attributes
    ----------
    load_percent, limit_percent, scale : float
        The planned load, the limit, and the factor by which every axis's rate may be
        multiplied to fit (``SharedBus.scale_that_fits``).
    """

    def __init__(self, bus: SharedBus, load_percent: float, limit_percent: float) -> None:
        self.bus = bus
        self.load_percent = load_percent
        self.limit_percent = limit_percent
        self.scale = bus.scale_that_fits(limit_percent)
        first = bus.axes[0]
        axes = sum(a.nodes for a in bus.axes)
        fitting = {(a.placement, math.floor(a.rate_hz * self.scale)) for a in bus.axes}
        rates = ", ".join(f"{placement} {hz:d} Hz" for placement, hz in sorted(fitting))
        super().__init__(
            f"bus load {load_percent:.1f} % exceeds the {limit_percent:g} % limit on"
            f" {_bus_kind(first)} ({axes} axes: {bus.describe()}{_other_traffic(first)});"
            f" every rate scaled alike, the highest that fit are {rates}"
        )


def check_shared_budget(bus: SharedBus, limit_percent: float = DEFAULT_LOAD_LIMIT_PERCENT) -> float:
    """Refuse axes that do not fit their bus together (``check_bus_budget`` for a
    ``SharedBus``).

    Returns
    -------
    float
        The bus load, percent, when it is within ``limit_percent``.

    Raises
    ------
    SharedBusBudgetError
        When it is not; the message gives the load, the limit and the rates that fit.
    """
    load = bus.load_percent()
    if load > limit_percent:
        raise SharedBusBudgetError(bus, load, limit_percent)
    return load


@dataclass(frozen=True, slots=True)
class BudgetRow:
    """One line of the bus-budget table of ``docs/protocol.md``."""

    name: str
    bits_no_stuffing: FrameBits
    bits_worst_case: FrameBits
    max_rate_100_hz: float
    max_rate_80_hz: float


REFERENCE_BUSES: tuple[tuple[str, BusTraffic], ...] = (
    ("classic CAN 1 Mbit/s", BusTraffic(0.0, 1_000_000)),
    ("classic CAN 500 kbit/s", BusTraffic(0.0, 500_000)),
    ("CAN FD 1/5 Mbit/s", BusTraffic(0.0, 1_000_000, fd=True, data_bitrate=5_000_000)),
    ("classic CAN 1 Mbit/s, SecOC on", BusTraffic(0.0, 1_000_000, authenticated=True)),
)
"""The buses of the documented budget table: one node, Status and HostHeartbeat at 100 Hz
(and, with SecOC, one FreshnessSync per Status)."""


def budget_table() -> list[BudgetRow]:
    """Bits of an 8-byte frame and the highest control rate at 100 % and 80 % load.

    The rates count one Feedback and one VoltageCommand per period plus Status and
    HostHeartbeat at 100 Hz, no telemetry, one node.
    """
    rows = []
    for name, traffic in REFERENCE_BUSES:
        rows.append(
            BudgetRow(
                name=name,
                bits_no_stuffing=frame_bits(8, traffic.fd, worst_case_stuffing=False),
                bits_worst_case=frame_bits(8, traffic.fd),
                max_rate_100_hz=max_control_rate_hz(traffic, 100.0),
                max_rate_80_hz=max_control_rate_hz(traffic, 80.0),
            )
        )
    return rows


def _bits(bits: FrameBits) -> str:
    return f"{bits.nominal} + {bits.data} (data phase)" if bits.data else str(bits.nominal)


def budget_table_markdown() -> str:
    """``budget_table()`` as the Markdown table of ``docs/protocol.md``."""
    lines = [
        "| bus | bits per 8-byte frame, no stuffing | worst-case stuffing"
        " | max control rate at 100 % | at 80 % |",
        "|---|---|---|---|---|",
    ]
    for r in budget_table():
        lines.append(
            f"| {r.name} | {_bits(r.bits_no_stuffing)} | {_bits(r.bits_worst_case)}"
            f" | {math.floor(r.max_rate_100_hz)} Hz | {math.floor(r.max_rate_80_hz)} Hz |"
        )
    return "\n".join(lines) + "\n"
