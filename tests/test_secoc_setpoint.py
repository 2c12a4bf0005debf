"""The drive placement's setpoint under SecOC: ``SecuredSetpoint``'s bytes, the ECU's refusal
of unauthenticated, forged and replayed setpoints, and runs with a key, in lockstep and across
two processes. Judged on the plant's true speed (``ProbedBench``)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from can_protocol import (
    LAYOUT_OF,
    CurrentSetpoint,
    Frame,
    Placement,
    SecuredSetpoint,
    codec,
    e2e,
    frame_id,
)
from can_protocol.dbc import dbc_text
from can_protocol.secoc import AUTHENTICATED_FLAG, SETPOINT_MAC_BYTES, SecOC, cmac
from drive.control import PRESETS, MotorParams
from drive.host import HostConfig
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, make_nodes
from sim_backend.experiments.bus_run import BusRunResult, StackNodes, run_nodes
from sim_backend.experiments.closed_loop import ProbedBench
from tests.udp import requires_msgpack, run_against_sim

KEY = bytes(range(16))
MOTOR = MotorParams()
RPM = 60.0 / (2.0 * math.pi)
SECURED_ID = frame_id(LAYOUT_OF[SecuredSetpoint].message_type, 1)
PLAIN_ID = frame_id(LAYOUT_OF[CurrentSetpoint].message_type, 1)


def test_golden_bytes_of_the_authenticated_setpoint() -> None:
    # SecuredSetpoint(-2.5 A), alive counter 5, node 1, FV 0x00000200 (the ECU's last 0x1FF).
    fid, plain = codec.encode(SecuredSetpoint(-2.5), counter=5)
    assert (fid, plain.hex(" ")) == (0x0D1, "16 05 0c fe 00 00 00 00")
    sec = SecOC(KEY)
    sec.sync(fid, 0x1FF)
    frame = sec.protect(fid, plain, SETPOINT_MAC_BYTES)
    # The MAC over data ID | bytes 1..3 (flag set) | FV, as docs/protocol.md states it.
    tag = cmac(KEY, bytes.fromhex("00d1 15 0c fe 00000200"))
    assert frame[5:] == tag[:3] and frame[4] == 0x00 and frame[1] == 0x15
    assert frame[0] == e2e.e2e_crc(fid, frame)
    assert frame.hex(" ") == "da 15 0c fe 00 8b e2 ec"
    ecu = SecOC(KEY)
    ecu.accepted[fid] = 0x1FF
    assert ecu.verify(fid, frame, SETPOINT_MAC_BYTES) and ecu.accepted[fid] == 0x200
    db = cantools.database.load_string(dbc_text(), database_format="dbc")
    assert db.decode_message(fid, frame) == {
        "crc": frame[0],
        "counter": 5,
        "authenticated": 1,
        "i_q_ref": -2.5,
        "freshness": 0,
        "mac": int.from_bytes(tag[:3], "little"),
    }


@given(
    st.integers(-32768, 32767),
    st.integers(0, 15),
    st.integers(0, 0xFFFF_0000),
    st.integers(1, 7),
    st.integers(1, 255),
)
def test_authenticated_setpoints_round_trip_and_any_changed_byte_fails(
    raw: int, counter: int, fv: int, at: int, flip: int
) -> None:
    fid, plain = codec.encode(SecuredSetpoint(raw * 0.005), counter=counter)
    tx, rx = SecOC(KEY), SecOC(KEY)
    tx.sync(fid, fv)
    rx.accepted[fid] = fv
    frame = tx.protect(fid, plain, SETPOINT_MAC_BYTES)
    decoded = codec.decode(fid, frame)
    assert isinstance(decoded, codec.Decoded) and decoded.counter == counter
    assert decoded.message == SecuredSetpoint(raw * 0.005)
    changed = bytearray(frame)
    changed[at] ^= flip
    changed[0] = e2e.e2e_crc(fid, changed)  # a forger can always fix the CRC
    assert not SecOC(KEY).fresh_fv(fid, changed, fv, SETPOINT_MAC_BYTES)
    assert rx.verify(fid, frame, SETPOINT_MAC_BYTES)
    assert not rx.verify(fid, frame, SETPOINT_MAC_BYTES)  # replayed


class SetpointForger:
    """An attacker node: from ``at_s`` on, after each of the host's SecuredSetpoints, one frame
    of ``kind`` with a correct CRC and a large current: ``replayed`` (the host's first one),
    ``bad_mac`` (the latest with its reference changed), ``unauthenticated`` (flag clear,
    no MAC), ``plain`` (a CurrentSetpoint)."""

    def __init__(self, kind: str, at_s: float) -> None:
        self.kind = kind
        self.at_s = at_s
        self.heard: list[bytes] = []
        self.sent = 0
        self._due: Frame | None = None
        self._tx = codec.Transmitter(1)

    def on_frame(self, fid: int, data: bytes, now: float) -> list[Frame]:
        if fid != SECURED_ID:
            return []
        self.heard.append(data)
        if now >= self.at_s:
            self._due = self._forge(data)
        return []

    def _forge(self, latest: bytes) -> Frame:
        if self.kind == "replayed":
            return SECURED_ID, self.heard[0]
        if self.kind == "plain":
            return self._tx.encode(CurrentSetpoint(0.0, 8.0, 0.0))
        frame = bytearray(latest)
        frame[2:4] = (1600).to_bytes(2, "little", signed=True)  # 8 A
        if self.kind == "unauthenticated":
            frame[1] &= ~AUTHENTICATED_FLAG
            frame[4:8] = bytes(4)
        frame[0] = e2e.e2e_crc(SECURED_ID, frame)
        return SECURED_ID, bytes(frame)

    def tick(self, now: float) -> list[Frame]:
        due, self._due = self._due, None
        if due is None:
            return []
        self.sent += 1
        return [due]


def drive_run(
    key: bytes | None, others: tuple[SetpointForger, ...] = (), duration: float = 0.4
) -> tuple[BusRunResult, list[float], StackNodes]:
    """A lockstep speed step in the drive placement (1 kHz host, 10 kHz board): the result,
    the true speed (r/min) from the host's start on, the nodes."""
    sc = replace(PAPER_SCENARIOS["speed_step"], duration=duration)
    host = HostConfig(placement=Placement.DRIVE, setpoint_period_s=1e-3)
    nodes = make_nodes(sc, PRESETS["improved"], MOTOR, BenchConfig(seed=1), host, key=key)
    result = run_nodes(nodes, others=others)
    b = nodes.ecu.bench
    assert isinstance(b, ProbedBench)
    k0 = nodes.host.started_period
    w = [b.true_w_m[k] * RPM for k in sorted(b.true_w_m) if k >= k0]
    return result, w, nodes


def test_a_drive_placement_run_with_a_key_holds_the_true_speed() -> None:
    result, w, _ = drive_run(KEY)
    assert result.host.faults == [] and result.ecu_fault == "NONE"
    assert result.host.running_periods == 400
    assert sum(result.ecu_rejected.values()) == 0
    # Measured: 400.07 r/min over the last 50 ms of the 400 r/min step, as without a key
    # (the speed step plans no acceleration and no torque feedforward).
    assert abs(sum(w[-500:]) / 500 - 400.0) < 4.0
    _, w_plain, _ = drive_run(None)
    assert w == w_plain


@pytest.mark.parametrize("kind", ["replayed", "bad_mac", "unauthenticated", "plain"])
def test_forged_and_replayed_setpoints_are_refused(kind: str) -> None:
    forger = SetpointForger(kind, at_s=0.15)
    result, w, _ = drive_run(KEY, (forger,))
    # One forged frame after each of the host's 250 setpoints from 0.15 s: an 8 A reference
    # acted on even once would move the true speed off the unforged run's.
    assert forger.sent > 200
    assert result.host.faults == [] and result.ecu_fault == "NONE"
    # Each counted as auth (the last one may come after the board's end of the run).
    assert forger.sent - 1 <= result.ecu_rejected["auth"] <= forger.sent
    _, w_clean, _ = drive_run(KEY)
    assert w == w_clean


def test_without_a_key_the_board_never_acts_on_a_secured_setpoint() -> None:
    # The host without a key sends CurrentSetpoint; a SecuredSetpoint from anyone is auth.
    result, _, nodes = drive_run(None, duration=0.05)
    assert result.host.faults == [] and result.ecu_rejected["auth"] == 0
    fid, plain = codec.encode(SecuredSetpoint(8.0))
    for frame in (SecOC(KEY).protect(fid, plain, SETPOINT_MAC_BYTES), plain):
        before = dict(nodes.ecu.rejected)
        nodes.ecu.on_frame(fid, frame, 0.0)
        assert nodes.ecu.rejected == {**before, "auth": before["auth"] + 1}


def write_key(tmp_path: Path) -> Path:
    path = tmp_path / "node1.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o600)
    return path


RUN = ["--placement", "drive", "--host-rate", "1000", "--speed", "300", "--duration", "0.3"]


@requires_msgpack
def test_drive_run_with_a_key_against_drive_sim_with_it_across_processes(tmp_path: Path) -> None:
    key = str(write_key(tmp_path))
    host, _, _ = run_against_sim(["--key", key], [*RUN, "--key", key, "--json"])
    assert host.returncode == 0, host.stderr
    summary = json.loads(host.stdout)
    assert summary["faults"] == [] and summary["outcome"] == "completed"
    assert summary["periods"] == 300  # every setpoint period of 0.3 s at 1 kHz
    assert summary["frames"]["rejected"]["auth"] == 0


@requires_msgpack
def test_a_host_without_the_key_is_refused_by_a_drive_sim_with_it(tmp_path: Path) -> None:
    key = str(write_key(tmp_path))
    host, _, _ = run_against_sim(["--key", key], RUN)
    assert host.returncode == 2, host.stderr
    last = host.stderr.strip().splitlines()[-1]
    assert last.startswith("error: --key: refused to enable the drive: mixed configuration: ")
