"""Bus opening: virtual default, python-can's configuration, clear errors, SocketCAN, UDP."""

from __future__ import annotations

import importlib.util
import socket
from pathlib import Path

import can
import pytest

from drive.runtime import bus


@pytest.fixture
def no_can_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Hide the user's python-can configuration (environment and ~/.canrc)."""
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can, "rc", {})
    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf configures python-can on this machine")


def _socketcan_usable() -> bool:
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


def test_virtual_bus_round_trip() -> None:
    channel = bus.unique_virtual_channel()
    a = bus.open_bus(bus.BusConfig("virtual", channel))
    b = bus.open_bus(bus.BusConfig("virtual", channel))
    try:
        a.send(can.Message(arbitration_id=0x011, data=b"\x01\x02", is_extended_id=False))
        received = b.recv(1.0)
        assert received is not None and received.arbitration_id == 0x011
    finally:
        a.shutdown()
        b.shutdown()


def test_unique_virtual_channels_differ() -> None:
    assert len({bus.unique_virtual_channel() for _ in range(100)}) == 100


def test_default_is_virtual(no_can_config: None) -> None:
    config = bus.resolve_config()
    assert config["interface"] == "virtual"
    assert config["channel"] == bus.DEFAULT_VIRTUAL_CHANNEL
    b = bus.open_bus()
    b.shutdown()


def test_config_file_fills_missing_options(no_can_config: None, tmp_path: Path) -> None:
    path = tmp_path / "can.conf"
    path.write_text("[default]\ninterface = virtual\nchannel = from-file\nbitrate = 500000\n")
    config = bus.resolve_config(config_file=str(path))
    assert (config["interface"], config["channel"], config["bitrate"]) == (
        "virtual",
        "from-file",
        500000,
    )
    config = bus.resolve_config(bus.BusConfig(channel="given"), config_file=str(path))
    assert config["channel"] == "given"


def test_unknown_interface_is_one_clear_line() -> None:
    with pytest.raises(bus.BusOpenError) as info:
        bus.open_bus(bus.BusConfig("no_such_interface", "chan7"))
    message = str(info.value)
    assert "no_such_interface" in message and "chan7" in message
    assert "\n" not in message


def test_socketcan_failure_tells_how_to_bring_it_up() -> None:
    # Fails everywhere: without AF_CAN, or for want of the interface.
    with pytest.raises(bus.BusOpenError) as info:
        bus.open_bus(bus.BusConfig("socketcan", "pmsmnone0", bitrate=1_000_000))
    message = str(info.value)
    assert "interface='socketcan'" in message and "pmsmnone0" in message
    assert "ip link set pmsmnone0 up type can bitrate 1000000 restart-ms 100" in message
    assert "modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0" in message
    assert "\n" not in message


@pytest.mark.skipif(not _socketcan_usable(), reason="no AF_CAN sockets on this machine")
def test_socketcan_vcan_round_trip() -> None:
    if not Path("/sys/class/net/vcan0").exists():
        pytest.skip("vcan0 is not set up")
    a = bus.open_bus(bus.BusConfig("socketcan", "vcan0", options={"receive_own_messages": False}))
    b = bus.open_bus(bus.BusConfig("socketcan", "vcan0"))
    try:
        a.send(can.Message(arbitration_id=0x021, data=bytes(8), is_extended_id=False))
        received = b.recv(1.0)
        assert received is not None and received.arbitration_id == 0x021
    finally:
        a.shutdown()
        b.shutdown()


def test_udp_multicast_refuses_ipv4() -> None:
    # Any IPv4 address takes the same refusal as an IPv4 group; a documentation address
    # (RFC 5737) keeps IPv4 multicast groups out of the tree altogether.
    with pytest.raises(bus.BusOpenError, match="IPv4"):
        bus.open_bus(bus.BusConfig("udp_multicast", "192.0.2.1"))
    with pytest.raises(bus.BusOpenError, match="not an IP"):
        bus.open_bus(bus.BusConfig("udp_multicast", "can0"))


def test_udp_multicast_defaults_to_interface_local_group() -> None:
    config = bus.resolve_config(bus.BusConfig("udp_multicast"))
    assert config["channel"] == bus.UDP_MULTICAST_GROUP
    assert bus.UDP_MULTICAST_GROUP.startswith("ff11:")


@pytest.mark.skipif(
    importlib.util.find_spec("msgpack") is None, reason="python-can's multicast extra missing"
)
def test_udp_multicast_round_trip() -> None:
    a = bus.open_bus(bus.BusConfig("udp_multicast"))
    b = bus.open_bus(bus.BusConfig("udp_multicast"))
    try:
        a.send(can.Message(arbitration_id=0x041, data=b"\x07" * 8, is_extended_id=False))
        received = b.recv(2.0)
        assert received is not None and bytes(received.data) == b"\x07" * 8
    finally:
        a.shutdown()
        b.shutdown()
