"""The dashboard's mode selector: the page's ``mode`` command goes through drive.api's switch
(bumpless while enabled, refusals in one line), in lockstep with a clock of the test's own and
in headless Chromium against the embedded drive (skipped without Chromium, as
test_dashboard_browser.py)."""

from __future__ import annotations

import math

import pytest

from cli.web.live import Command, CommandRefused, parse_command, parse_mode
from drive.api import MoveCommand, TorqueCommand, VelocityCommand
from tests.test_dashboard import Stack


def test_the_page_s_mode_objects_become_api_commands() -> None:
    torque = parse_command({"cmd": "mode", "value": {"mode": "torque", "torque_nm": "0.5"}})
    assert torque == Command("mode", TorqueCommand(0.5))
    velocity = parse_mode({"mode": "velocity", "speed_rpm": 300, "accel_rpm_s": 3000})
    assert isinstance(velocity, VelocityCommand)
    assert velocity.w_m == pytest.approx(300 * math.pi / 30)
    move = parse_mode({"mode": "position", "turns": 1, "v_max_rpm": 600, "a_max_rpm_s": 6000})
    assert isinstance(move, MoveCommand) and move.limits.j_max == math.inf
    for bad in (
        "torque",
        {"mode": "spin"},
        {"mode": "torque"},
        {"mode": "velocity", "speed_rpm": "", "accel_rpm_s": 1000},
        {"mode": "position", "turns": 1, "v_max_rpm": -1, "a_max_rpm_s": 6000},
    ):
        with pytest.raises(CommandRefused) as info:
            parse_mode(bad)
        assert "\n" not in str(info.value)


def send_mode(stack: Stack, value: dict[str, object]) -> None:
    """The page's ``mode`` command, parsed as the server parses it, applied by the loop."""
    stack.keepalive.beat()
    stack.node.submit(parse_command({"cmd": "mode", "value": value}))
    stack.run_for(0.002)


def test_mode_commands_switch_the_running_host() -> None:
    stack = Stack()
    try:
        stack.command("enable")
        stack.run_for(0.05)
        modes: tuple[tuple[dict[str, object], str], ...] = (
            ({"mode": "velocity", "speed_rpm": 200, "accel_rpm_s": 4000}, "speed"),
            ({"mode": "torque", "torque_nm": 0.0}, "torque"),
            ({"mode": "velocity", "speed_rpm": 0, "accel_rpm_s": 4000}, "speed"),
            (
                {"mode": "position", "turns": 0.25, "v_max_rpm": 300, "a_max_rpm_s": 6000},
                "position",
            ),
        )
        for value, kind in modes:
            send_mode(stack, value)
            assert stack.node.answers[-1].ok, stack.node.answers[-1].message
            assert stack.host.controller.outer_loop.kind == kind
            assert stack.node.snapshot()["mode"] == kind
            stack.run_for(0.2)
        assert stack.host.report.faults == []
        send_mode(stack, {"mode": "velocity", "speed_rpm": 5000, "accel_rpm_s": 1000})
        answer = stack.node.answers[-1]
        assert not answer.ok and "beyond the limit" in answer.message
        assert stack.host.controller.outer_loop.kind == "position"  # nothing changed
    finally:
        for bus in stack.buses:
            bus.shutdown()
