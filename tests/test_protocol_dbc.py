"""The DBC file: loadable, ID layout and priorities, value tables, node copies, docs in sync."""

from __future__ import annotations

import re
from enum import IntEnum
from pathlib import Path

import cantools
import pytest

from can_protocol import budget, codec, dbc
from can_protocol.values import Fault, HostState, Request, State

PER_PERIOD = ("Feedback", "VoltageCommand")
EXPECTED_TYPES = {
    "Feedback": 1,
    "VoltageCommand": 2,
    "Control": 3,
    "Status": 4,
    "HostHeartbeat": 5,
    "FreshnessSync": 6,
    "CurrentSetpoint": 7,
    "TelemetrySpeed": 8,
    "TelemetryCurrent": 9,
    "TelemetryVoltage": 10,
    "TelemetryObserver": 11,
    "GroupSetpoint": 12,
    "SecuredSetpoint": 13,
    "TelemetryThermal": 14,
    "Identity": 0x60,
    "Limits": 0x61,
    "Encoder": 0x62,
    "Diagnostics": 0x63,
    "ConfigRequest": 0x64,
    "ConfigValue": 0x65,
    "IdentifyRequest": 0x66,
    "IdentifyValue": 0x67,
    "LoadCommand": 0x70,
}


def test_shipped_dbc_loads_with_cantools_from_the_file() -> None:
    path = Path(dbc.__file__).with_name("drive.dbc")
    db = cantools.database.load_file(str(path))
    assert isinstance(db, cantools.database.can.Database)
    assert {m.name: m.frame_id for m in db.messages} == {
        name: (t << 4) | 1 for name, t in EXPECTED_TYPES.items()
    }
    assert all(not m.is_extended_frame and not m.is_fd for m in db.messages)


def test_per_period_frames_of_every_node_win_arbitration() -> None:
    layouts = codec.LAYOUTS.values()
    worst_per_period = max(
        layout.frame_id(n) for layout in layouts if layout.name in PER_PERIOD for n in range(1, 16)
    )
    best_other = min(
        layout.frame_id(n)
        for layout in layouts
        if layout.name not in PER_PERIOD
        for n in range(1, 16)
    )
    assert worst_per_period < best_other
    order = sorted(codec.LAYOUTS, key=lambda name: codec.LAYOUTS[name].message_type)
    assert order[:5] == ["Feedback", "VoltageCommand", "Control", "Status", "HostHeartbeat"]
    assert order[5] == "FreshnessSync"
    assert order[-1] == "LoadCommand"


@pytest.mark.parametrize(
    ("message", "signal", "enum_cls"),
    [
        ("Status", "state", State),
        ("Status", "fault", Fault),
        ("Control", "request", Request),
        ("HostHeartbeat", "state", HostState),
    ],
)
def test_value_tables_match_values_py(message: str, signal: str, enum_cls: type[IntEnum]) -> None:
    choices = dbc.load_database().get_message_by_name(message).get_signal_by_name(signal).choices
    assert choices is not None
    assert {k: str(v) for k, v in choices.items()} == {int(e): e.name for e in enum_cls}


def test_design_value_names_present() -> None:
    names = {s.name for s in State}
    assert {"SWITCH_ON_DISABLED", "OPERATION_ENABLED", "QUICK_STOP_ACTIVE", "FAULT"} <= names
    assert {"SHUTDOWN", "SWITCH_ON", "ENABLE_OPERATION", "FAULT_RESET"} <= {r.name for r in Request}


def test_e2e_attributes_and_comments() -> None:
    db = dbc.load_database()
    for message in db.messages:
        protected = message.name != "LoadCommand"
        names = {s.name for s in message.signals}
        assert ({"crc", "counter"} <= names) == protected
        assert message.comment
        if protected:
            assert message.dbc is not None
            assert message.dbc.attributes[dbc.DATA_ID_ATTRIBUTE].value == message.frame_id
    text = dbc.dbc_text()
    assert 'CM_ "' in text and "0x2F" in text and "node id" in text


@pytest.mark.parametrize("node", [2, 7, 15])
def test_dbc_for_node_shifts_ids_and_data_ids(node: int) -> None:
    db = dbc.dbc_for_node(node)
    for message in db.messages:
        assert message.frame_id == (EXPECTED_TYPES[message.name] << 4) | node
        if message.dbc is not None and dbc.DATA_ID_ATTRIBUTE in message.dbc.attributes:
            assert message.dbc.attributes[dbc.DATA_ID_ATTRIBUTE].value == message.frame_id
    reloaded = cantools.database.load_string(dbc.dbc_text_for_node(node))
    assert isinstance(reloaded, cantools.database.can.Database)
    assert sorted(m.frame_id for m in reloaded.messages) == sorted(m.frame_id for m in db.messages)


def test_node_ids_are_checked() -> None:
    assert dbc.dbc_text_for_node(1) == dbc.dbc_text()
    for bad in (0, 16, -3):
        with pytest.raises(ValueError):
            dbc.dbc_for_node(bad)
    assert dbc.frame_id(2, 3) == 0x023
    assert (dbc.message_type_of(0x023), dbc.node_of(0x023)) == (2, 3)


def test_protocol_doc_budget_table_is_current() -> None:
    doc = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
    text = doc.read_text(encoding="utf-8")
    assert budget.budget_table_markdown() in text
    assert "## State machine" in text and "## Timing" in text


def test_dbc_and_protocol_doc_carry_the_same_protocol_version() -> None:
    db = dbc.load_database()
    version = db.dbc.attributes["ProtocolVersion"].value if db.dbc is not None else None
    assert version == 3 and db.version == f"pmsm-drive {version}"
    doc = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text("utf-8")
    assert f"**Protocol version {version}**" in doc
    assert re.search(rf"^### {version}$", doc, re.M)
    assert "SECOND_MASTER" in dbc.dbc_text()
