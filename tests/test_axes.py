"""Several axes from one host on one lockstep bus: each as it would be alone, and the fault
policy between them."""

from __future__ import annotations

from dataclasses import replace

import can
import pytest

from can_protocol.dbc import NODE_MASK
from can_protocol.inject import NO_INJECTION, InjectionSpec, parse_injection
from drive.axes import OnFault
from drive.host import HostConfig
from drive.params import MotorParams
from drive.presets import PRESETS
from sim_backend.bus_run import BusRunResult, StackNodes, make_nodes, run_axes, run_nodes
from sim_backend.closed_loop import BenchConfig
from sim_backend.scenarios import PAPER_SCENARIOS, Scenario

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
