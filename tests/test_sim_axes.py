"""One `drive sim` process simulating several ECUs (a board of several axes) on one bus
connection, driven by one `drive run` host in another process over udp_multicast."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from cli.main import app
from tests.udp import ROOT, requires_msgpack, run_against_sim


@requires_msgpack
def test_one_sim_process_serves_two_axes_each_with_its_own_motor(tmp_path: Path) -> None:
    # Node 5's motor file has another encoder resolution than the default: a host refuses an
    # ECU that announces another one, so node 5 runs only if its ECU simulates that motor.
    rig = tmp_path / "rig.toml"
    motor = ROOT / "examples" / "motors" / "industrial_600v_2pp.toml"
    rig.write_text(f'[axes.2]\nseed = 4\n[axes.5]\nmotor = "{motor}"\n')
    host, sim_out, sim_err = run_against_sim(
        ["--axes", str(rig), "--initial-speed", "300", "--json"],
        ["--axes", str(rig), "--speed", "300", "--duration", "0.1", "--json"],
    )
    assert host.returncode == 0, host.stderr
    axes = json.loads(host.stdout)["axes"]
    assert [(a["node"], a["outcome"], a["faults"], a["periods"]) for a in axes] == [
        (2, "completed", [], 1000),
        (5, "completed", [], 1000),
    ]
    ecus = json.loads(sim_out)
    assert [e["node"] for e in ecus["axes"]] == [2, 5], sim_err
    for ecu in ecus["axes"]:
        assert (ecu["fault"], ecu["missed_deadlines"], ecu["power_stage_on"]) == ("NONE", 0, False)
        # Each ECU answers only its own node's commands, and every one it was sent is timed.
        assert ecu["periods"] >= 1000 and ecu["answers_timed"] >= 1000
        assert 0.0 < ecu["latency_p50_us"] <= ecu["latency_p99_us"] <= ecu["latency_max_us"]
    assert ecus["node"] == 2 and ecus["outcome"] == "interrupted"


def test_sim_nodes_and_axes_file_are_refused_together_and_twice(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text("[axes.1]\n")
    runner = CliRunner()
    both = runner.invoke(app, ["sim", "--node", "1", "--axes", str(rig)])
    assert (both.exit_code, "give either --node or --axes" in both.output) == (2, True)
    twice = runner.invoke(app, ["sim", "--node", "3", "--node", "3"])
    assert (twice.exit_code, "node 3 is given twice" in twice.output) == (2, True)
    bad = runner.invoke(app, ["sim", "--node", "1", "--node", "16"])
    assert bad.exit_code == 2 and "--node" in bad.output


NO_TELEMETRY = ("--telemetry-decimation", "0")


@requires_msgpack
def test_four_axes_at_1khz_on_one_group_setpoint_across_processes(tmp_path: Path) -> None:
    # The four ECUs of one drive sim take their slots of one GroupSetpoint (through their
    # acceptance filters, which pass their group's identifier): were it dropped, each would end
    # in SETPOINT_TIMEOUT. Measured: 200 periods each, no fault, encoder speed within 0.011 r/min.
    motor = ROOT / "examples" / "axes" / "joint2.toml"
    rig = tmp_path / "rig.toml"
    rig.write_text(
        "".join(
            f'[axes.{n}]\nmotor = "{motor}"\nplacement = "drive"\nhost_rate_hz = 1000\n'
            for n in (1, 2, 3, 4)
        )
    )
    host, sim_out, sim_err = run_against_sim(
        ["--axes", str(rig), "--initial-speed", "300", "--json"],
        [*("--axes", str(rig), "--speed", "300", "--duration", "0.2"), *NO_TELEMETRY, "--json"],
    )
    assert host.returncode == 0, host.stderr
    axes = json.loads(host.stdout)["axes"]
    assert [(a["node"], a["outcome"], a["faults"], a["periods"]) for a in axes] == [
        (n, "completed", [], 200) for n in (1, 2, 3, 4)
    ]
    for a in axes:
        assert abs(a["metrics"]["speed_error_rpm"]) < 3.0
    ecus = json.loads(sim_out)["axes"]
    assert [(e["node"], e["fault"]) for e in ecus] == [(n, "NONE") for n in (1, 2, 3, 4)], sim_err
