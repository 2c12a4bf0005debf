"""The parts of ``docs/protocol.md`` that are generated from the DBC (and tested to match).

``frame_table_markdown(name)`` is a message's signal table; ``cycle_table_markdown()`` the
cycle times of the DBC's ``GenMsgCycleTime``; ``config_table_markdown()`` the drive placement's
configuration table; ``identify_table_markdown()`` the board identification's table;
``placement_budget_markdown()`` the drive placement's bus budget by axis count,
``group_budget_markdown()`` with one ``GroupSetpoint`` per group;
``PROTOCOL_VERSION_LINE`` the sentence that states the protocol version.
``tests/test_protocol_spec.py`` checks that the page holds each of them verbatim, so the page
cannot drift from the file firmware is built from.
"""

from __future__ import annotations

import math

from .budget import BusTraffic, bus_load_percent, max_control_rate_hz
from .codec import LAYOUTS, PROTOCOL_VERSION
from .config import CONFIG_TABLE
from .identify import PARAMETERS, RESULTS, IdentifyIndex

PROTOCOL_VERSION_LINE = f"This page describes **protocol version {PROTOCOL_VERSION}**."
"""The sentence of docs/protocol.md that names the protocol version."""


def frame_table_markdown(name: str) -> str:
    """The heading and signal table of one message, as docs/protocol.md shows it."""
    layout = LAYOUTS[name]
    fid = layout.frame_id()
    lines = [
        f"### {name} (type {layout.message_type}, ID 0x{fid:03X} for node 1, DLC {layout.dlc})",
        "",
        "| signal | byte | bits | type | scale | range | unit |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in layout.signals:
        first, last = s.start // 8, (s.start + s.length - 1) // 8
        byte = f"{first}" if first == last else f"{first}..{last}"
        bits = "all" if s.length % 8 == 0 else f"{s.start % 8}..{s.start % 8 + s.length - 1}"
        kind = f"{'int' if s.signed else 'uint'}{s.length}"
        span = "value table" if s.kind == "enum" else f"{s.minimum:.10g} .. {s.maximum:.10g}"
        lines.append(
            f"| `{s.name}` | {byte} | {bits} | {kind} | {s.scale:g} | {span} | {s.unit or '-'} |"
        )
    lines.append("")
    if layout.e2e:
        lines.append(
            f"E2E data ID 0x{fid:04X} (= the frame ID; node n: (type << 4) | n),"
            f" max_delta {layout.max_delta}."
        )
    else:
        lines.append("No E2E protection.")
    return "\n".join(lines) + "\n"


def cycle_table_markdown() -> str:
    """Every message's cycle time (DBC ``GenMsgCycleTime``), as docs/protocol.md shows it."""
    lines = ["| message | GenMsgCycleTime |", "|---|---|"]
    for name, layout in LAYOUTS.items():
        cycle = layout.cycle_time_s
        text = f"{1e3 * cycle:g} ms" if cycle is not None else "- (per period or on event)"
        lines.append(f"| `{name}` | {text} |")
    return "\n".join(lines) + "\n"


def config_table_markdown() -> str:
    """The configuration table (``can_protocol.config.CONFIG_TABLE``), as docs/protocol.md
    shows it."""
    lines = ["| index | name | unit | one count | range | 0 means |", "|---|---|---|---|---|---|"]
    for index, e in CONFIG_TABLE.items():
        none = "none (off)" if e.zero_means_none else "-"
        lines.append(
            f"| {int(index)} | `{index.name}` | {e.unit} | {e.scale:g} |"
            f" {e.minimum:.10g} .. {e.maximum:.10g} | {none} |"
        )
    return "\n".join(lines) + "\n"


IDENTIFY_UNITS = {
    IdentifyIndex.I_MAX: "A",
    IdentifyIndex.SPEED_MAX: "rad/s",
    IdentifyIndex.U_MAX: "V",
    IdentifyIndex.POLE_PAIRS: "-",
    IdentifyIndex.R_OHM: "Ohm",
    IdentifyIndex.L_H: "H",
    IdentifyIndex.PSI_F_WB: "Wb",
    IdentifyIndex.J_KGM2: "kg m^2",
    IdentifyIndex.B_NMS: "N m s",
    IdentifyIndex.ENCODER_OFFSET_RAD: "rad",
    IdentifyIndex.P_MEASURED: "-",
}
"""The SI unit of each identification index."""


def identify_table_markdown() -> str:
    """The board identification's table (``can_protocol.identify``), as docs/protocol.md
    shows it."""
    lines = ["| index | name | unit | written / read | range |", "|---|---|---|---|---|"]
    for index, (low, high) in PARAMETERS.items():
        whole = ", whole" if index is IdentifyIndex.POLE_PAIRS else ""
        lines.append(
            f"| {int(index)} | `{index.name}` | {IDENTIFY_UNITS[index]} | written |"
            f" {low:.10g} .. {high:.10g}{whole} |"
        )
    for index in RESULTS:
        lines.append(f"| {int(index)} | `{index.name}` | {IDENTIFY_UNITS[index]} | read | - |")
    return "\n".join(lines) + "\n"


PLACEMENT_BUDGET_AXES = (1, 2, 4)
PLACEMENT_BUDGET_RATES_HZ = (1000.0, 250.0)


def placement_budget_markdown() -> str:
    """The drive placement's bus load on classic CAN 1 Mbit/s by axes and setpoint rate, and
    the highest setpoint rate at 80 % (``can_protocol.budget``, worst-case stuffing)."""
    rates = " | ".join(f"load at {r:g} Hz" for r in PLACEMENT_BUDGET_RATES_HZ)
    lines = [f"| axes | {rates} | max setpoint rate at 80 % |", "|---|---|---|---|"]
    for n in PLACEMENT_BUDGET_AXES:
        loads = " | ".join(
            f"{bus_load_percent(BusTraffic(r, nodes=n, placement='drive')):.1f} %"
            for r in PLACEMENT_BUDGET_RATES_HZ
        )
        top = max_control_rate_hz(BusTraffic(0.0, nodes=n, placement="drive"))
        lines.append(f"| {n} | {loads} | {math.floor(top)} Hz |")
    return "\n".join(lines) + "\n"


def group_budget_markdown() -> str:
    """The drive placement's bus load on classic CAN 1 Mbit/s with the axes' setpoints in one
    ``GroupSetpoint``, by axes and telemetry, and the highest setpoint rate at 80 %."""
    lines = [
        "| axes in one GroupSetpoint | telemetry frames per period and axis | load at 1000 Hz"
        " | max setpoint rate at 80 % |",
        "|---|---|---|---|",
    ]
    for n in (2, 3, 4):
        for telemetry in (0.0, 0.04, 0.4):
            traffic = BusTraffic(
                1000.0,
                nodes=n,
                placement="drive",
                grouped=n,
                telemetry_frames_per_period=telemetry,
            )
            lines.append(
                f"| {n} | {telemetry:g} | {bus_load_percent(traffic):.1f} %"
                f" | {math.floor(max_control_rate_hz(traffic))} Hz |"
            )
    return "\n".join(lines) + "\n"
