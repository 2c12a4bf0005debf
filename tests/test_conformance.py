"""`drive conformance`: all checks pass against the simulated ECU, and each deliberate defect
of ``sim_backend.defects`` is caught by its own check."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from drive.conformance import (
    GROUP_CHECKS,
    KEYED_CHECKS,
    KEYED_SESSION,
    NEEDS_KEY,
    UNKEYED_CHECKS,
    VERSION_3_CHECKS,
    ConformanceConfig,
    ConformanceNode,
)
from drive.control import TABLE_1
from sim_backend.bench import MotorBench
from sim_backend.defects import DEFECTS
from sim_backend.ecu import EcuConfig
from sim_backend.experiments import run_conformance
from tests.test_fault_host import FlakyBus

T_S = 5e-4  # 2 kHz: the same checks in a fifth of the periods
KEY = bytes(range(16))


def judge(
    defect: str | None = None, key: bytes | None = None, **ecu_fields: object
) -> ConformanceNode:
    """The simulated ECU judged; with ``key`` (a keyed defect's by default), both hold it."""
    if key is None and defect is not None and DEFECTS[defect].keyed:
        key = KEY
    bench = MotorBench(TABLE_1, seed=0)
    ecu = EcuConfig.sized_for(
        bench.inverter.params, T_s=T_S, hold_speed_while_disabled=True, **ecu_fields
    )
    expected = ConformanceConfig(T_s=T_S, counts_per_rev=16384, key=key)
    return run_conformance(bench, ecu, expected, defect=defect)


def skipped(conf: ConformanceNode) -> tuple[list[str], set[str]]:
    return [s.name for s in conf.skipped], {s.reason for s in conf.skipped}


def test_the_simulated_ecu_passes_every_check_and_the_verdicts_repeat() -> None:
    conf = judge()
    failed = [r for r in conf.results if not r.passed]
    assert conf.passed, failed
    names = [r.name for r in conf.results]
    assert len(names) == len(set(names)) >= 30
    for family in ("identity.", "limits.", "rx.", "state.", "timing.", "watchdog.", "fault."):
        assert any(n.startswith(family) for n in names), family
    assert {"frames.crc", "frames.counter", "e2e.fault", "rx.counted"} <= set(names)
    by_name = {r.name: r for r in conf.results}
    assert by_name["watchdog.command"].measured == "WATCHDOG after 20 unanswered periods"
    assert by_name["rx.counted"].measured.startswith("crc +20, length +1, foreign +3, counter +4")
    # Version 3: every check of the drive placement run, none skipped; 20 ms of setpoint
    # timeout are 40 periods at 2 kHz, the ramp and hold 12 ms.
    assert set(VERSION_3_CHECKS) | {"identity.capabilities"} <= set(names)
    assert tuple(names) == UNKEYED_CHECKS  # every check of a board without a key, in order
    assert skipped(conf) == (list(KEYED_CHECKS), {NEEDS_KEY})  # only the keyed session's
    assert by_name["setpoint.timeout"].measured.startswith("SETPOINT_TIMEOUT 41 periods")
    assert by_name["setpoint.reaction"].measured.startswith("FAULT 24 periods (12.0 ms)")
    # With the GroupSetpoint checks' bad CRCs and repeats: crc +10 and counter +15.
    assert by_name["setpoint.rx.counted"].measured == "crc +10, length +5, counter +15, value +1"
    assert by_name["group.accepted"].measured == "acted on"
    assert by_name["group.other_slot"].measured.startswith("SETPOINT_TIMEOUT 41 periods")
    assert [r.to_dict() for r in judge().results] == [r.to_dict() for r in conf.results]


@pytest.mark.parametrize("defect", sorted(DEFECTS))
def test_each_defect_is_caught_by_its_check(defect: str) -> None:
    conf = judge(defect)
    verdict = {r.name: r for r in conf.results}
    check = DEFECTS[defect].caught_by
    assert check in verdict, sorted(verdict)
    assert not verdict[check].passed, verdict[check]
    assert not conf.passed


@pytest.mark.parametrize(
    ("version", "placements", "schemes", "reason"),
    [
        (2, 0, 0, "protocol version 2: no drive placement"),
        (3, 1, 0, "Identity announces no drive placement (placements bit 1)"),
    ],
)
def test_the_drive_placement_checks_are_skipped_with_a_reason_where_they_do_not_apply(
    monkeypatch: pytest.MonkeyPatch, version: int, placements: int, schemes: int, reason: str
) -> None:
    monkeypatch.setattr("sim_backend.ecu.PROTOCOL_VERSION", version)
    conf = judge(placements=placements, schemes=schemes)
    assert conf.passed, [r for r in conf.results if not r.passed]
    assert [s.name for s in conf.skipped] == [*VERSION_3_CHECKS, *KEYED_CHECKS]
    assert {s.reason for s in conf.skipped[: len(VERSION_3_CHECKS)]} == {reason}
    assert {s.reason for s in conf.skipped[len(VERSION_3_CHECKS) :]} == {NEEDS_KEY}
    names = {r.name for r in conf.results}
    assert "identity.capabilities" in names and not names & set(VERSION_3_CHECKS)


def test_the_group_setpoint_checks_are_skipped_on_a_board_without_it() -> None:
    conf = judge(group_setpoint=False)
    assert conf.passed, [r for r in conf.results if not r.passed]
    assert [s.name for s in conf.skipped] == [*GROUP_CHECKS, *KEYED_CHECKS]
    assert {s.reason for s in conf.skipped[: len(GROUP_CHECKS)]} == {
        "Encoder announces no GroupSetpoint (group_setpoint 0)"
    }


def test_the_keyed_session_runs_the_keyed_checks_only_and_passes_with_the_same_key() -> None:
    conf = judge(key=KEY)
    assert conf.passed, [r for r in conf.results if not r.passed]
    assert tuple(r.name for r in conf.results) == KEYED_CHECKS
    assert skipped(conf) == (list(UNKEYED_CHECKS), {KEYED_SESSION})
    by_name = {r.name: r for r in conf.results}
    assert by_name["setpoint.auth.accepted"].measured == "OPERATION_ENABLED, faults none"
    for kind in ("unauthenticated", "bad_mac", "replayed", "plain"):  # as without them
        assert by_name[f"setpoint.auth.{kind}"].measured.startswith("SETPOINT_TIMEOUT 41 periods")
    assert by_name["setpoint.auth.counted"].measured == "crc +0, length +0, counter +0, value +0"


def test_the_protocol_page_lists_every_defect_with_its_check() -> None:
    doc = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text("utf-8")
    section = doc.split("\n## Conformance test\n", 1)[1].split("\n## ", 1)[0]
    rows = {line.split("|")[1].strip(" `"): line for line in section.splitlines() if "| `" in line}
    for name, defect in DEFECTS.items():
        assert name in rows, name
        assert f"`{defect.caught_by}`" in rows[name].split("|")[3], name


def test_cli_json_report_and_exit_codes() -> None:
    runner = CliRunner()
    ok = runner.invoke(app, ["conformance", "--rate", "2000", "--json"])
    assert ok.exit_code == 0, ok.output
    report = json.loads(ok.stdout)
    assert report["passed"] is True and report["counts"]["failed"] == 0
    assert report["counts"]["skipped"] == len(KEYED_CHECKS)
    assert report["skipped"] == [{"name": n, "reason": NEEDS_KEY} for n in KEYED_CHECKS]
    assert report["counts"]["passed"] == len(report["checks"]) >= 65
    assert {"name", "passed", "measured", "expected"} == set(report["checks"][0])
    bad = runner.invoke(app, ["conformance", "--rate", "2000", "--defect", "no_e2e_fault"])
    assert bad.exit_code == 3
    fails = [line for line in bad.stdout.splitlines() if line.startswith("FAIL ")]
    assert fails == [
        "FAIL e2e.fault: 9 rejected in a row: no fault; 10: no fault (expected E2E after 10"
        " consecutive rejected frames, not before)"
    ]


def test_cli_keyed_session_with_a_key_file(tmp_path: Path) -> None:
    key = tmp_path / "node1.key"
    key.write_text(KEY.hex() + "\n")
    key.chmod(0o600)
    runner = CliRunner()
    ok = runner.invoke(app, ["conformance", "--rate", "2000", "--key", str(key), "--json"])
    assert ok.exit_code == 0, ok.output
    report = json.loads(ok.stdout)
    assert [c["name"] for c in report["checks"]] == list(KEYED_CHECKS)
    assert report["counts"] == {"passed": 7, "failed": 0, "skipped": len(UNKEYED_CHECKS)}
    assert report["target"] == "embedded simulated ECU (lockstep), keyed session"
    args = ["conformance", "--rate", "2000", "--key", str(key)]
    bad = runner.invoke(app, [*args, "--defect", "keyed_acts_on_plain_setpoint"])
    assert bad.exit_code == 3
    fails = [line for line in bad.stdout.splitlines() if line.startswith("FAIL ")]
    assert [f.split(":")[0] for f in fails] == ["FAIL setpoint.auth.plain"]
    shared = tmp_path / "shared.key"
    shared.write_text(KEY.hex() + "\n")
    shared.chmod(0o644)
    for extra, words in (
        (["--key", str(shared)], "accessible by group or others"),
        (["--key", str(key), "--defect", "no_watchdog"], "a board's without a key"),
        (["--defect", "setpoint_mac_unchecked"], "a keyed board's: give --key"),
    ):
        res = runner.invoke(app, ["conformance", *extra])
        assert res.exit_code == 2, extra
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and words in lines[0], lines


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--defect", "nope"], "unknown defect 'nope'"),
        (["-i", "virtual", "-c", "x", "--defect", "no_watchdog"], "--defect builds the embedded"),
        (["--node", "0"], "--node must lie in 1..15"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(args: list[str], words: str) -> None:
    res = CliRunner().invoke(app, ["conformance", *args])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0]


def test_cli_on_a_bus_runs_the_same_checks_in_real_time(monkeypatch: pytest.MonkeyPatch) -> None:
    """The bus path (real-time runner, wall clock): a lockstep ECU behind a python-can
    interface that advances on each answer, so the receiver and state-machine checks pass and
    the timing checks judge an ECU that does not keep time."""
    buses: list[FlakyBus] = []

    def open_board(*_: object) -> FlakyBus:
        bus = FlakyBus("none", after=10**9)
        buses.append(bus)
        return bus

    monkeypatch.setattr("cli.conformance.open_bus_or_fail", open_board)
    res = CliRunner().invoke(app, ["conformance", "-i", "virtual", "-c", "board", "--json"])
    assert res.exit_code in (0, 3), res.output
    verdict = {c["name"]: c["passed"] for c in json.loads(res.stdout)["checks"]}
    assert "state.transitions" in verdict  # run on the bus too
    # Checks that wait for nothing to change pass whatever the machine's load; those that wait
    # for a Status within settle_s (20 ms) of wall clock, state.transitions among them, judge
    # the load here (one failure in six full-suite runs) and are judged in lockstep above.
    for name in ("identity.protocol_version", "rx.bad_crc", "rx.extended_id"):
        assert verdict[name], name
    (bus,) = buses
    assert bus._is_shutdown and bus.ecu.foreign["extended_id"] + bus.ecu.foreign["unknown_id"] == 3
