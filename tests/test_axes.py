"""Several axes from one host on one lockstep bus: each as it would be alone, and the fault
policy between them."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import pytest
from typer.testing import CliRunner

from can_protocol.budget import BusTraffic, bus_load_percent
from can_protocol.dbc import NODE_MASK
from cli import exitcodes
from cli.main import app
from drive.control import PRESETS, MotorParams
from drive.files import load_motor_file
from drive.host import HostConfig, OnFault
from sim_backend.experiments import (
    PAPER_SCENARIOS,
    BenchConfig,
    BusRunResult,
    Scenario,
    StackNodes,
    make_nodes,
    run_axes,
    run_nodes,
)
from sim_backend.inject import NO_INJECTION, InjectionSpec, parse_injection

MOTOR = MotorParams()
T_S = 1e-4
SHORT = replace(PAPER_SCENARIOS["load_step"], duration=0.12)
SPEED = replace(PAPER_SCENARIOS["speed_step"], duration=0.12)


class PerNode(can.Listener):
    """Every frame on the bus, (id, data) in order, per node id (the identifier's low bits)."""

    def __init__(self) -> None:
        self.frames: dict[int, list[tuple[int, bytes]]] = {}

    def on_message_received(self, msg: can.Message) -> None:
        fid = msg.arbitration_id
        self.frames.setdefault(fid & NODE_MASK, []).append((fid, bytes(msg.data)))


def axis(
    node: int,
    seed: int,
    controller: str = "improved",
    scenario: Scenario = SHORT,
    inject: InjectionSpec = NO_INJECTION,
) -> StackNodes:
    bench = BenchConfig(T_s=T_S, seed=seed)
    hc = HostConfig(node_id=node, T_s=T_S)
    return make_nodes(scenario, PRESETS[controller], MOTOR, bench, hc, inject)


def alone(nodes: StackNodes) -> tuple[list[tuple[int, bytes]], BusRunResult]:
    log = PerNode()
    res = run_nodes(nodes, log=log)
    return log.frames[nodes.host.config.node_id], res


def test_each_of_three_axes_puts_the_frames_it_would_put_alone() -> None:
    def specs() -> list[StackNodes]:  # fresh nodes: a run consumes them
        return [
            axis(1, 0),
            axis(2, 1, controller="baseline", scenario=SPEED),
            axis(7, 2, inject=parse_injection(["loss=0.01", "seed=3"])),
        ]

    log = PerNode()
    results, _ = run_axes(specs(), log=log)
    for nodes, res in zip(specs(), results, strict=True):
        node = nodes.host.config.node_id
        frames, single = alone(nodes)
        # After its host is done an axis's ECU goes on (its power stage off) until every
        # axis is done: the frames of the single run are a prefix.
        assert log.frames[node][: len(frames)] == frames
        assert res.host.running_periods == single.host.running_periods
        assert res.host.faults == []
    assert results[2].injected["loss"] > 0


STALL = parse_injection(["stall_after_s=0.03"])


@pytest.mark.parametrize("policy", list(OnFault))
def test_a_silent_ecu_stops_its_axis_and_the_policy_decides_the_others(policy: OnFault) -> None:
    axes = [axis(1, 0), axis(2, 1, inject=STALL), axis(3, 2)]
    results, supervisor = run_axes(axes, on_fault=policy)
    assert "FEEDBACK_LOST" in results[1].host.faults
    full = round(SHORT.duration / T_S)
    for i in (0, 2):
        host = results[i].host
        assert host.faults == []
        assert host.final_state is not None and host.final_state.name == "SWITCH_ON_DISABLED"
        if policy is OnFault.STOP_ALL:
            assert supervisor.stopped_by[i] == 2
            assert host.running_periods < full
        else:
            assert supervisor.stopped_by[i] is None
            assert host.running_periods == full
    assert supervisor.stopped_by[1] is None


def drive_run(*args: str) -> tuple[int, dict[str, Any] | None, str]:
    res = CliRunner().invoke(app, ["run", *args])
    out = res.stdout.strip()
    return res.exit_code, json.loads(out) if out.startswith("{") else None, res.output


@pytest.mark.parametrize("policy", list(OnFault))
def test_drive_run_axes_file_reports_every_axis_and_the_worst_at_the_top(
    tmp_path: Path, policy: OnFault
) -> None:
    axes = tmp_path / "axes.toml"
    axes.write_text(
        '[axes.3]\ncontroller = "baseline"\n'
        '[axes.5]\nspeed_rpm = 900\ninject = ["stall_after_s=0.03"]\n'
    )
    code, summary, _ = drive_run(
        "--axes", str(axes), "--duration", "0.12", "--on-fault", policy.value, "--json"
    )
    assert code == exitcodes.FAULT
    assert summary is not None
    first, second = summary["axes"]
    assert (first["node"], first["controller"], second["scenario"]) == (3, "baseline", "hold")
    assert second["outcome"] == "fault" and "FEEDBACK_LOST" in second["faults"]
    assert first["final_state"] == "SWITCH_ON_DISABLED" and first["faults"] == []
    expected = "stopped" if policy is OnFault.STOP_ALL else "completed"
    assert (first["outcome"], first["stopped_by"]) == (
        expected,
        5 if policy is OnFault.STOP_ALL else None,
    )
    assert (summary["node"], summary["outcome"], summary["on_fault"]) == (5, "fault", policy.value)


def test_several_axes_over_the_bus_budget_are_refused_with_the_highest_rate_that_fits() -> None:
    bus = ["-i", "socketcan", "-c", "can0", "-b", "1000000", "--telemetry-decimation", "0"]
    axes = [a for n in range(1, 5) for a in ("--axis", str(n))]
    code, _, output = drive_run(*bus, "--rate", "1000", *axes)
    assert code == exitcodes.BAD_INPUT
    assert "4 node(s)" in output
    match = re.search(r"highest control rate that fits is (\d+) Hz", output)
    assert match is not None
    best = int(match.group(1))
    # Only four axes fail: one axis at 1 kHz fits that bus.
    assert bus_load_percent(BusTraffic(rate_hz=1000, nodes=1)) <= 80.0
    assert bus_load_percent(BusTraffic(rate_hz=best, nodes=4)) <= 80.0
    assert bus_load_percent(BusTraffic(rate_hz=best + 1, nodes=4)) > 80.0


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--axis", "0"], "node id"),
        (["--axis", "x:m.toml"], "NODE[:MOTOR.toml]"),
        (["--axis", "2", "--axis", "2"], "node 2 is given twice"),
        (["--axis", "2", "--node", "3"], "not both"),
        (["--axis", "2:"], "no motor file"),
    ],
)
def test_bad_axes_are_one_line_and_exit_2(args: list[str], says: str) -> None:
    code, _, output = drive_run(*args, "--speed", "100")
    assert code == exitcodes.BAD_INPUT
    assert says in output and len(output.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("[axes.1]\nmotr = 'm.toml'\n", "[axes.1] motr: unknown key"),
        ("[axes.16]\n", "must lie in 1..15"),
        ("[axes.1]\nspeed_rpm = 'fast'\n", "speed_rpm: not a number"),
        ("[axes.1]\nscenario = 'load_step'\nspeed_rpm = 100\n", "not both"),
        ("[axes]\n", "has no axis"),
        ("[axis.1]\n", "axis: unknown key"),
    ],
)
def test_a_bad_axes_file_is_one_line_and_exit_2(tmp_path: Path, text: str, says: str) -> None:
    axes = tmp_path / "axes.toml"
    axes.write_text(text)
    code, _, output = drive_run("--axes", str(axes), "--speed", "100")
    assert code == exitcodes.BAD_INPUT
    assert says in output and len(output.strip().splitlines()) == 1


def test_drive_commission_takes_several_nodes_in_turn_one_motor_file_each(
    tmp_path: Path,
) -> None:
    pattern = str(tmp_path / "joint{node}.toml")
    res = CliRunner().invoke(
        app, ["commission", "--node", "2", "--node", "5", "--out", pattern, "--json"]
    )
    assert res.exit_code == 0, res.output
    nodes = json.loads(res.stdout)["nodes"]
    assert [n["node"] for n in nodes] == [2, 5]
    for n in nodes:
        path = tmp_path / f"joint{n['node']}.toml"
        assert n["motor_file"] == str(path)
        assert load_motor_file(path).motor.p == n["pole_pairs"]
        assert n["final_state"] == "SWITCH_ON_DISABLED"


def test_several_nodes_need_a_file_name_per_node(tmp_path: Path) -> None:
    out = tmp_path / "motor_a.toml"
    res = CliRunner().invoke(app, ["commission", "--node", "2", "--node", "3", "--out", str(out)])
    assert res.exit_code == exitcodes.BAD_INPUT
    assert "{node}" in res.output
    assert not out.exists()
