"""docs/protocol.md against the DBC: frame tables, cycle times and the protocol version."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from can_protocol import PROTOCOL_VERSION, dbc, spec
from can_protocol.codec import LAYOUTS
from can_protocol.identify import IdentifyIndex
from drive.host import HostConfig
from sim_backend.ecu import LOCKSTEP_TIMEOUT_S, EcuConfig

DOC = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text(encoding="utf-8")


def test_the_protocol_version_is_3_in_the_dbc_and_on_the_page() -> None:
    db = dbc.load_database()
    assert db.dbc is not None
    assert db.dbc.attributes["ProtocolVersion"].value == PROTOCOL_VERSION == 3
    assert db.version == f"pmsm-drive {PROTOCOL_VERSION}"
    assert spec.PROTOCOL_VERSION_LINE in DOC
    # The changelog's newest entry is this version.
    changelog = DOC[DOC.index("## Changelog") :]
    assert re.findall(r"^### (\d+)$", changelog, re.M)[0] == str(PROTOCOL_VERSION)


@pytest.mark.parametrize("name", list(LAYOUTS))
def test_every_frame_table_on_the_page_is_the_dbc_s(name: str) -> None:
    assert spec.frame_table_markdown(name) in DOC


def test_cycle_times_on_the_page_in_the_dbc_and_in_the_nodes_agree() -> None:
    assert spec.cycle_table_markdown() in DOC
    cycles = {n: layout.cycle_time_s for n, layout in LAYOUTS.items()}
    assert cycles["Status"] == EcuConfig().status_period_s == 0.01
    assert cycles["HostHeartbeat"] == HostConfig().heartbeat_period_s == 0.01
    assert cycles["Identity"] == cycles["Limits"] == cycles["Encoder"] == 1.0
    assert cycles["Diagnostics"] == 0.1
    # Per-period and event frames carry none: their period is the board's T_s or an event.
    assert {n for n, c in cycles.items() if c is None} == {
        "Feedback",
        "VoltageCommand",
        "Control",
        "CurrentSetpoint",
        "GroupSetpoint",
        "SecuredSetpoint",
        "TelemetrySpeed",
        "TelemetryCurrent",
        "TelemetryVoltage",
        "TelemetryObserver",
        "TelemetryThermal",
        "ConfigRequest",
        "ConfigValue",
        "IdentifyRequest",
        "IdentifyValue",
        "LoadCommand",
    }
    for text in ("| `Status` | 10 ms |", "| `Identity` | 1000 ms |", "| `Diagnostics` | 100 ms |"):
        assert text in DOC


def test_the_page_states_the_lockstep_timeout_the_simulator_uses() -> None:
    assert EcuConfig().lockstep_timeout_s == LOCKSTEP_TIMEOUT_S
    assert f"**{LOCKSTEP_TIMEOUT_S:g} s of wall clock**" in DOC
    assert "2 s of wall clock" not in DOC


def test_the_configuration_table_and_the_drive_placement_budget_on_the_page_are_the_code_s() -> (
    None
):
    assert spec.config_table_markdown() in DOC
    assert spec.placement_budget_markdown() in DOC
    assert spec.group_budget_markdown() in DOC


def test_the_board_identification_table_on_the_page_is_the_code_s() -> None:
    assert spec.identify_table_markdown() in DOC
    # Every index has its unit.
    assert set(spec.IDENTIFY_UNITS) == set(IdentifyIndex)
