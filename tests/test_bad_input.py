"""Bad input: exit code 2 and one line naming the problem, before any frame is sent."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from typer.testing import CliRunner, Result

from can_protocol.bus import unique_virtual_channel
from cli.main import app

GOOD = """[motor]
R = 2.857
L = 8.5e-3
psi_f = 0.175
pole_pairs = 4
J = 0.003
B = 0.008
[encoder]
counts_per_rev = 16384
offset = 0.0
"""


@pytest.fixture
def channel() -> Iterator[tuple[str, can.BusABC]]:
    """A virtual channel with a listener: whatever a command sends there is seen."""
    name = unique_virtual_channel("bad")
    bus = can.Bus(interface="virtual", channel=name)
    try:
        yield name, bus
    finally:
        bus.shutdown()


def refused(res: Result, *names: str) -> None:
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert res.stdout == ""
    for name in names:
        assert name in lines[0]


def nothing_sent(bus: can.BusABC) -> None:
    assert bus.recv(timeout=0.05) is None


MOTOR_CASES = [
    (GOOD.replace("R = 2.857\n", ""), ["R", "missing"]),
    (GOOD.replace("[motor]", "[motor"), ["not valid TOML"]),
    (GOOD.replace("L = 8.5e-3", 'L = "8.5 mH"'), ["L", "not a number"]),
    (GOOD.replace("J = 0.003", "J = 0"), ["J", "must be positive"]),
    (GOOD.replace("psi_f = 0.175", "psi_f = -0.175"), ["psi_f", "must be positive"]),
    (GOOD.replace("pole_pairs = 4", "pole_pairs = 0"), ["pole_pairs", "must be positive"]),
    (GOOD.replace("counts_per_rev = 16384", "counts_per_rev = -1"), ["counts_per_rev"]),
    ("", ["[motor]", "missing"]),
]


@pytest.mark.parametrize(("text", "names"), MOTOR_CASES)
@pytest.mark.parametrize("command", ["run", "sim"])
def test_bad_motor_files_are_refused_naming_the_key(
    tmp_path: Path, channel: tuple[str, can.BusABC], command: str, text: str, names: list[str]
) -> None:
    path = tmp_path / "motor.toml"
    path.write_text(text)
    name, bus = channel
    args = [command, "--motor", str(path), "-i", "virtual", "-c", name, "--duration", "1"]
    refused(CliRunner().invoke(app, args), str(path), *names)
    nothing_sent(bus)


def test_a_good_motor_file_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "motor.toml"
    path.write_text(GOOD)
    res = CliRunner().invoke(
        app, ["run", "--motor", str(path), "--speed", "100", "--duration", "0.03"]
    )
    assert res.exit_code == 0, res.output


def test_the_embedded_run_with_a_bad_motor_file_writes_nothing(tmp_path: Path) -> None:
    path = tmp_path / "motor.toml"
    path.write_text(GOOD.replace("B = 0.008", "B = -1"))
    out = tmp_path / "out"
    refused(CliRunner().invoke(app, ["run", "--motor", str(path), "--out", str(out)]), "B")
    assert not out.exists()  # no frame log: nothing ran


def test_unknown_scenario(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", "--scenario", "load_stpe", "--out", str(out)])
    refused(res, "unknown scenario 'load_stpe'", "load_step")
    assert not out.exists()


@pytest.mark.parametrize("command", ["run", "sim"])
def test_a_rate_over_the_bus_budget(command: str) -> None:
    res = CliRunner().invoke(
        app, [command, "-i", "socketcan", "-c", "can0", "-b", "500000", "--rate", "5000"]
    )
    refused(res, "exceeds the 80 % limit")


@pytest.mark.parametrize("command", ["run", "sim"])
def test_an_unknown_interface(command: str) -> None:
    refused(CliRunner().invoke(app, [command, "-i", "nosuchcan", "-c", "x"]), "'nosuchcan'")


@pytest.mark.parametrize("command", ["run", "sim"])
def test_an_ipv4_channel_is_refused(command: str) -> None:
    # Any IPv4 address is refused before a socket exists (IPv4 groups included); a
    # documentation address (RFC 5737) keeps IPv4 multicast groups out of the tree.
    res = CliRunner().invoke(app, [command, "-i", "udp_multicast", "-c", "192.0.2.1"])
    refused(res, "192.0.2.1", "IPv6")


@pytest.mark.parametrize(
    ("option", "names"),
    [
        ("loss=2", ["loss", "[0, 1]"]),
        ("bogus=1", ["unknown kind 'bogus'"]),
        ("seed", ["KIND=VALUE"]),
    ],
)
@pytest.mark.parametrize("command", ["run", "sim"])
def test_bad_inject_options(
    channel: tuple[str, can.BusABC], command: str, option: str, names: list[str]
) -> None:
    name, bus = channel
    args = [command, "--inject", option, "--duration", "1"]
    if command == "sim":
        args += ["-i", "virtual", "-c", name]
    refused(CliRunner().invoke(app, args), *names)
    nothing_sent(bus)


def test_inject_is_refused_for_a_remote_ecu(channel: tuple[str, can.BusABC]) -> None:
    name, bus = channel
    res = CliRunner().invoke(app, ["run", "-i", "virtual", "-c", name, "--inject", "loss=0.1"])
    refused(res, "--inject", "drive sim")
    nothing_sent(bus)


def test_sim_at_a_rate_too_low_for_the_encoder_check(channel: tuple[str, can.BusABC]) -> None:
    name, bus = channel
    res = CliRunner().invoke(app, ["sim", "-i", "virtual", "-c", name, "--rate", "150"])
    refused(res, "--rate 150 Hz", "encoder")
    nothing_sent(bus)
