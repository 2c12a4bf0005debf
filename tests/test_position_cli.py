"""`drive run --mode position`: a move's figures in the JSON, bad moves refused (exit 2, one
line, nothing on the bus), a scenario file's [move]."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
from typer.testing import CliRunner

from cli.main import app
from sim_backend.experiments.metrics import POSITION_KEYS
from tests.test_bad_input import nothing_sent, refused
from tests.test_json_schema import covered, documented, paths

MOVE = ["--mode", "position", "--move-turns", "2", "--v-max-rpm", "1000", "--a-max-rpm-s"]


def test_a_move_reports_its_figures_from_the_true_shaft() -> None:
    res = CliRunner().invoke(app, ["run", *MOVE, "20000", "--j-max-rpm-s2", "4e5", "--json", "-q"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["outcome"] == "completed"
    assert set(POSITION_KEYS) <= set(out["metrics"])
    assert abs(out["metrics"]["final_error_turn"]) < 0.005
    assert out["move"]["turns"] == 2.0
    assert out["move"]["j_max_rpm_s2"] == 4e5
    for key in ("controller", "frames", "faults", "host_fault", "startup"):
        assert key in out  # every key of a velocity run is still there
    keys, _ = documented("run")
    assert {p for p in paths(out) if not any(covered(p, k) for k in keys)} == set()


BAD = [
    ([*MOVE, "20000", "--v-max-rpm", "9000"], ["v_max", "r/min"]),
    ([*MOVE, "5e6"], ["A", "current limit"]),
    ([*MOVE, "nan"], ["a_max"]),
    ([*MOVE, "20000", "--j-max-rpm-s2", "-5"], ["j_max"]),
    ([*MOVE, "20000", "--following-error-max-turns", "0"], ["following-error"]),
    (["--mode", "position", "--v-max-rpm", "1000"], ["--move-turns", "--a-max-rpm-s"]),
    (["--move-turns", "3"], ["--move-turns", "--mode position"]),
    ([*MOVE, "20000", "--speed", "100"], ["--speed"]),
    ([*MOVE, "20000", "--scenario", "speed_step"], ["speed_step"]),
]


@pytest.mark.parametrize(("args", "words"), BAD)
def test_bad_moves_are_refused_before_anything_runs(
    channel: tuple[str, can.BusABC], args: list[str], words: list[str]
) -> None:
    name, bus = channel
    refused(CliRunner().invoke(app, ["run", *args, "-i", "virtual", "-c", name]), *words)
    nothing_sent(bus)


def test_a_voltage_the_link_cannot_give_isrefused(tmp_path: Path) -> None:
    motor = tmp_path / "motor.toml"
    motor.write_text(
        "[motor]\nR = 2.857\nL = 8.5e-3\npsi_f = 0.175\npole_pairs = 4\nJ = 0.003\nB = 0.008\n"
        "[inverter]\nu_dc = 60.0\n",
        encoding="utf-8",
    )
    refused(CliRunner().invoke(app, ["run", *MOVE, "20000", "--motor", str(motor)]), "V", "DC link")


def test_a_scenario_file_with_a_move(tmp_path: Path) -> None:
    path = tmp_path / "move.toml"
    path.write_text(
        'name = "short_move"\nkind = "position_move"\nduration = 0.3\nevents = [0.01]\n'
        "[move]\nturns = -1.5\nv_max_rpm = 1000\na_max_rpm_s = 20000\n",
        encoding="utf-8",
    )
    res = CliRunner().invoke(app, ["run", "--scenario", str(path), "--json", "-q"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["scenario"] == "short_move"
    assert out["move"]["turns"] == -1.5
    assert abs(out["metrics"]["final_error_turn"]) < 0.005
    path.write_text(
        path.read_text(encoding="utf-8").replace("turns = -1.5", "turns = 1.5\nfoo = 1")
    )
    refused(CliRunner().invoke(app, ["run", "--scenario", str(path)]), "foo")


def test_a_following_error_beyond_the_limit_is_a_fault_exit_3() -> None:
    args = [*MOVE, "20000", "--following-error-max-turns", "1e-5", "--json", "-q"]
    res = CliRunner().invoke(app, ["run", *args])
    assert res.exit_code == 3, res.output
    out = json.loads(res.stdout)
    assert out["outcome"] == "fault"
    assert out["faults"] == ["FOLLOWING_ERROR"]
    assert out["host_fault"].startswith("FOLLOWING_ERROR: following error")
    assert out["ecu"]["fault"] == "NONE"  # the host's fault: the ECU was only switched off
