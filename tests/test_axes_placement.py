"""Axes of mixed placements on one lockstep bus, and the bus budget of four axes.

Each axis of a mixed run is judged on its plant's true speed (``ProbedBench``), and against
the same axis run alone: with the same seeds it puts the same frames on the bus.
"""

from __future__ import annotations

import json
import signal
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from typer.testing import CliRunner

from can_protocol import Placement
from can_protocol.budget import BusTraffic, SharedBus, bus_load_percent, max_control_rate_hz
from can_protocol.errors import InvalidInput
from cli import exitcodes
from cli.busopts import AxisRate, check_axes_budget_or_fail
from cli.main import app
from drive.control import PRESETS, MotorParams
from drive.host import HostConfig, group_hosts
from drive.runtime import BusConfig
from sim_backend.experiments import (
    PAPER_SCENARIOS,
    BenchConfig,
    BusRunResult,
    StackNodes,
    make_nodes,
    run_axes,
)
from tests.test_axes import PerNode, alone

MOTOR = MotorParams()
HOLD = replace(PAPER_SCENARIOS["load_step"], duration=0.2)  # 300 r/min, 5 N m on at 0.1 s
ON_CAN0 = BusConfig("socketcan", "can0", 1_000_000)


def placed(
    node: int, seed: int, host_rate_hz: float | None, controller: str = "improved"
) -> StackNodes:
    """An axis at 10 kHz, in the host placement (``host_rate_hz`` None) or the drive one."""
    hc = HostConfig(node_id=node)
    if host_rate_hz is not None:
        hc = replace(hc, placement=Placement.DRIVE, setpoint_period_s=1.0 / host_rate_hz)
    return make_nodes(HOLD, PRESETS[controller], MOTOR, BenchConfig(seed=seed), hc)


def held_true_rpm(res: BusRunResult) -> float:
    """The true speed over the last 20 ms of the run, r/min."""
    t, w = res.trace.t, res.trace.true_speed_rpm
    assert w is not None  # a ProbedBench's run
    return float(np.mean(w[t >= t[-1] - 0.02]))


def test_four_axes_of_mixed_placements_each_run_as_alone_and_hold_their_true_speed() -> None:
    def specs() -> list[StackNodes]:  # fresh nodes: a run consumes them
        return [
            placed(1, 0, None),
            placed(2, 1, 1000.0),
            placed(3, 2, 2000.0),
            placed(4, 3, None, controller="baseline"),
        ]

    log = PerNode()
    results, _ = run_axes(specs(), log=log)
    # Host periods of each axis: its own rate (10 kHz, 1 kHz, 2 kHz, 10 kHz) over 0.2 s.
    assert [r.host.running_periods for r in results] == [2000, 200, 400, 2000]
    for nodes, res in zip(specs(), results, strict=True):
        assert res.host.faults == [] and res.ecu_fault == "NONE"
        # Measured: 300.00, 299.98, 300.05, 300.00 r/min with the 5 N m load on.
        assert abs(held_true_rpm(res) - 300.0) < 3.0
        node = nodes.host.config.node_id
        frames, single = alone(nodes)
        # Seeded: the same frames as the axis alone (a prefix: after its host is done an
        # axis's ECU goes on, power stage off, until every axis is done), the same true speeds.
        assert log.frames[node][: len(frames)] == frames
        assert res.trace.true_speed_rpm is not None and single.trace.true_speed_rpm is not None
        assert np.array_equal(res.trace.true_speed_rpm, single.trace.true_speed_rpm)


def drive_run(*args: str) -> tuple[int, dict[str, Any] | None, str]:
    res = CliRunner().invoke(app, ["run", *args])
    out = res.stdout.strip()
    return res.exit_code, json.loads(out) if out.startswith("{") else None, res.output


JOINT2 = Path(__file__).parent.parent / "examples" / "axes" / "joint2.toml"
"""The industrial motor, L/R = 4.2 ms: its outer loop resolves it at 500 Hz (the rules need
T_s <= L/(2 R); Table 1's motor, L/R = 3.0 ms, needs 673 Hz)."""


def axes_file(tmp_path: Path, host_rate_hz: float, n: int = 4) -> Path:
    path = tmp_path / "axes.toml"
    path.write_text(
        "".join(
            f'[axes.{node}]\nmotor = "{JOINT2}"\nplacement = "drive"\n'
            f"host_rate_hz = {host_rate_hz:g}\n"
            for node in range(1, n + 1)
        )
    )
    return path


def test_four_axes_in_the_drive_placement_at_1khz_are_refused_and_at_500hz_accepted(
    tmp_path: Path,
) -> None:
    bus = ["-i", "socketcan", "-c", "can0", "-b", "1000000", "--speed", "300"]
    code, _, output = drive_run(*bus, "--axes", str(axes_file(tmp_path, 1000)))
    assert code == exitcodes.BAD_INPUT and len(output.strip().splitlines()) == 1
    # Measured: 100.6 % (Feedback, a quarter of the GroupSetpoint and the telemetry of every
    # 10th period: 0.4 frames a period, per axis); the highest rate that fits with it, 768 Hz
    # (141.1 % and 528 Hz with a CurrentSetpoint each).
    assert "bus load 100.6 % exceeds the 80 % limit at 1000 Hz" in output
    assert "4 node(s)" in output and "fits is 768 Hz" in output
    # 500 Hz divides the board's 10 kHz and fits: 76.3 % with a CurrentSetpoint each.
    telemetry = 4.0 * 500 / 10
    load = check_axes_budget_or_fail(ON_CAN0, [AxisRate("drive", 500.0, telemetry)] * 4)
    assert load == pytest.approx(76.3, abs=0.05)
    # Without telemetry, a CurrentSetpoint each fits up to 634 Hz, never 1 kHz (119.5 %).
    bare = BusTraffic(1000.0, nodes=4, placement="drive")
    assert bus_load_percent(bare) == pytest.approx(119.5, abs=0.05)


def test_four_axes_at_1khz_fit_the_bus_with_one_group_setpoint(tmp_path: Path) -> None:
    # The budget check agrees: 79.0 % with no telemetry, the plan accepted (it fails at once on
    # the absent can0, after the check: exit 2 on the bus, not on the budget).
    grouped = BusTraffic(1000.0, nodes=4, placement="drive", grouped=4)
    assert bus_load_percent(grouped) == pytest.approx(79.0, abs=0.05)
    assert check_axes_budget_or_fail(ON_CAN0, [AxisRate("drive", 1000.0, 0.0, 4)] * 4) == (
        pytest.approx(79.0, abs=0.05)
    )
    # Four one-axis traffics each paying a quarter: the same sum.
    assert SharedBus((replace(grouped, nodes=1),) * 4).load_percent() == pytest.approx(
        bus_load_percent(grouped)
    )
    bus = ["-i", "socketcan", "-c", "can0", "-b", "1000000", "--speed", "300"]
    _, _, output = drive_run(
        *bus, "--axes", str(axes_file(tmp_path, 1000)), "--telemetry-decimation", "0"
    )
    assert "bus load" not in output
    with pytest.raises(InvalidInput, match=r"grouped must be 1\.\.4 axes of the drive placement"):
        BusTraffic(1000.0, grouped=4)


class Ids(can.Listener):
    """How many frames of each identifier went over the bus."""

    def __init__(self) -> None:
        self.count: Counter[int] = Counter()

    def on_message_received(self, msg: can.Message) -> None:
        self.count[msg.arbitration_id] += 1


def test_four_axes_at_1khz_in_lockstep_share_one_group_setpoint_and_hold_their_true_speed() -> None:
    ids = Ids()
    results, _ = run_axes([placed(n, n, 1000.0) for n in (1, 2, 3, 4)], log=ids)
    for res in results:
        assert res.host.faults == [] and res.ecu_fault == "NONE"
        assert res.host.running_periods == 200  # 0.2 s at 1 kHz
        # Measured: 300.10, 300.00, 299.97, 299.63 r/min with the 5 N m load on.
        assert abs(held_true_rpm(res) - 300.0) < 3.0
    # No CurrentSetpoint (type 7); one GroupSetpoint (0x0C1) a period, each complete: 205 for
    # 227 Feedback frames of each axis (the ones before the commit answered by VoltageCommand).
    assert not any(fid >> 4 == 7 for fid in ids.count)
    feedback = [ids.count[0x010 | n] for n in (1, 2, 3, 4)]
    assert len(set(feedback)) == 1
    assert 200 <= ids.count[0x0C1] <= feedback[0]


def test_a_board_without_the_group_setpoint_is_refused_in_one_line() -> None:
    axes = [placed(n, n, 1000.0) for n in (1, 2, 5)]
    groups = group_hosts([a.host for a in axes])
    # Nodes 1 and 2 share group 1; node 5 is alone in group 2 and sends CurrentSetpoint.
    assert [g.group for g in groups] == [1] and axes[2].host.group is None
    host = axes[1].host
    identity, _, encoder = axes[1].ecu.identity()
    assert encoder.group_setpoint == 1 and host.check_identity(identity, encoder) is None
    refused = host.check_identity(identity, replace(encoder, group_setpoint=0))
    assert refused is not None and "Encoder.group_setpoint is 0" in refused
    assert "\n" not in refused and "bus budget" in refused
    assert axes[2].host.check_identity(identity, replace(encoder, group_setpoint=0)) is None


def test_four_axes_in_the_drive_placement_at_500hz_complete_in_lockstep(tmp_path: Path) -> None:
    code, summary, output = drive_run(
        "--axes", str(axes_file(tmp_path, 500)), "--speed", "300", "--duration", "0.5", "--json"
    )
    assert code == 0, output
    assert summary is not None
    for entry in summary["axes"]:
        assert entry["outcome"] == "completed" and entry["faults"] == []
        assert entry["periods"] == 250  # 0.5 s at 500 Hz
        # Measured, in one GroupSetpoint: -0.06 to -0.09 r/min of true speed error, 1.8-1.9
        # r/min peak to peak (a CurrentSetpoint each, nodes 1 and 5: -0.07 and -0.09 r/min).
        assert abs(entry["metrics"]["speed_error_true_rpm"]) < 6.0


def test_mixed_axes_over_the_budget_are_refused_with_the_sum_and_the_rates_that_fit(
    tmp_path: Path,
) -> None:
    path = tmp_path / "axes.toml"
    path.write_text('[axes.1]\n[axes.2]\nplacement = "drive"\nhost_rate_hz = 1000\n')
    bus = ["-i", "socketcan", "-c", "can0", "-b", "1000000", "--speed", "300"]
    code, _, output = drive_run(*bus, "--rate", "4000", "--axes", str(path))
    assert code == exitcodes.BAD_INPUT and len(output.strip().splitlines()) == 1
    host = BusTraffic(4000.0, telemetry_frames_per_period=0.4)
    drive = BusTraffic(1000.0, telemetry_frames_per_period=0.4, placement="drive")
    shared = SharedBus((host, drive))
    # The sum of the axes, the announcements and heartbeats of each, and no more.
    assert shared.load_percent() == pytest.approx(bus_load_percent(host) + bus_load_percent(drive))
    assert f"bus load {shared.load_percent():.1f} % exceeds the 80 % limit" in output
    assert "(2 axes: 1 in the host placement at 4000 Hz, 1 in the drive placement at 1000 Hz)" in (
        output.replace("\n", " ")
    )
    scale = shared.scale_that_fits()
    assert f"drive {int(1000 * scale)} Hz, host {int(4000 * scale)} Hz" in output
    fits = SharedBus(tuple(replace(t, rate_hz=t.rate_hz * scale) for t in shared.axes))
    assert fits.load_percent() == pytest.approx(80.0)


@pytest.mark.parametrize(
    ("table", "says"),
    [
        ('placement = "sideways"', "[axes.1] placement: one of host, drive, got 'sideways'"),
        ("host_rate_hz = 500", "[axes.1] host_rate_hz is the drive placement's"),
        ('placement = "drive"\nhost_rate_hz = "fast"', "host_rate_hz: expected a number"),
        (
            'placement = "drive"\nhost_rate_hz = 300',
            "[axes.1] host_rate_hz must divide --rate 10000 Hz (a whole number of periods),"
            " got 300",
        ),
        (
            'placement = "drive"\nhost_rate_hz = 50',
            "[axes.1] host_rate_hz must lie between 100 and 2000 Hz, got 50",
        ),
    ],
)
def test_a_bad_placement_of_an_axis_is_one_line_and_exit_2(
    tmp_path: Path, table: str, says: str
) -> None:
    path = tmp_path / "axes.toml"
    path.write_text(f"[axes.1]\n{table}\n[axes.2]\n")
    code, _, output = drive_run("--axes", str(path), "--speed", "100", "--duration", "0.1")
    assert code == exitcodes.BAD_INPUT
    assert says in output.replace("\n", " ") and len(output.strip().splitlines()) == 1


def test_a_shared_bus_of_axes_alike_is_their_nodes_and_refuses_different_buses() -> None:
    one = BusTraffic(
        1000.0, telemetry_frames_per_period=0.4, placement="drive", other_load_percent=5
    )
    four = replace(one, nodes=4)
    shared = SharedBus((one,) * 4)
    # The other devices' 5 % counted once, as nodes of one traffic count it.
    assert shared.load_percent() == pytest.approx(bus_load_percent(four))
    assert 1000.0 * shared.scale_that_fits() == pytest.approx(max_control_rate_hz(four))
    with pytest.raises(InvalidInput, match="differ in bitrate"):
        SharedBus((one, replace(one, bitrate=500_000)))
    with pytest.raises(InvalidInput, match="at least one axis"):
        SharedBus(())


def test_a_refused_axis_beside_one_in_its_configuration_exchange_ends_the_run() -> None:
    """A board without the drive placement is refused while the other axis configures: the
    other host, aborted in its handshake, finds its drive already switched off and stops
    (its DISABLE_VOLTAGE, which changed no state, was resent for ever: the run hung)."""
    ok, refused = placed(1, 1, 1000.0), placed(5, 5, 1000.0)
    refused.ecu.config = replace(refused.ecu.config, placements=1, schemes=0)

    def hung(signum: int, frame: object) -> None:
        raise TimeoutError("the run did not end")

    before = signal.signal(signal.SIGALRM, hung)
    signal.alarm(60)
    try:
        results, _ = run_axes([ok, refused])
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, before)
    assert results[1].host.refused is not None and "placements bit 1" in results[1].host.refused
    assert results[0].host.refused is None and results[0].host.faults == []
    assert results[0].host.running_periods == 0 and results[0].ecu_fault == "NONE"
