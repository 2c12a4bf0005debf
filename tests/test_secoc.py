"""SecOC: AES-CMAC against RFC 4493, freshness, replay/forgery/reorder, keys, mixed setups."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import can
import pytest
from typer.testing import CliRunner

from can_protocol import (
    LAYOUT_OF,
    Control,
    Fault,
    FreshnessSync,
    HostHeartbeat,
    HostState,
    Receiver,
    Request,
    State,
    Status,
    Transmitter,
    codec,
    e2e,
    frame_id,
)
from can_protocol.secoc import (
    AUTHENTICATED_FLAG,
    KeyFileError,
    SecOC,
    cmac,
    reconstruct,
)
from cli.main import app
from drive.control import PRESETS, TABLE_1
from drive.files import load_key
from drive.host import Refusal
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode
from sim_backend.experiments import PAPER_SCENARIOS, run_lockstep
from tests.test_one_master import Replayer, new_host
from tests.udp import requires_msgpack, run_against_sim

RFC_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
RFC_MESSAGE = bytes.fromhex(
    "6bc1bee22e409f96e93d7e117393172a"
    "ae2d8a571e03ac9c9eb76fac45af8e51"
    "30c81c46a35ce411e5fbc1191a0a52ef"
    "f69f2445df4f9b17ad2b417be66c3710"
)
KEY = bytes(range(16))
CONTROL_ID = frame_id(LAYOUT_OF[Control].message_type, 1)
HEARTBEAT_ID = frame_id(LAYOUT_OF[HostHeartbeat].message_type, 1)
SHORT = replace(PAPER_SCENARIOS["load_step"], duration=0.25)


@pytest.mark.parametrize(
    ("length", "tag"),
    [
        (0, "bb1d6929e95937287fa37d129b756746"),
        (16, "070a16b46b4d4144f79bdd9dd04a287c"),
        (40, "dfa66747de9ae63030ca32611497c827"),
        (64, "51f0bebf7e3b9d92fc49741779363cfe"),
    ],
)
def test_aes_cmac_matches_rfc_4493(length: int, tag: str) -> None:
    assert cmac(RFC_KEY, RFC_MESSAGE[:length]).hex() == tag


def test_worked_example_of_protocol_md() -> None:
    """The bytes docs/protocol.md shows firmware authors, recomputed."""
    tx, sec = Transmitter(1), SecOC(KEY)
    for _ in range(5):
        tx.encode(Control(Request.SHUTDOWN))  # alive counter 5 next
    sec.sync(CONTROL_ID, 0x0000_01FF)  # the ECU's last accepted freshness: next is 0x200
    fid, plain = tx.encode(Control(Request.ENABLE_OPERATION))
    assert plain.hex(" ") == "48 05 02 00 00 00 00 00"
    frame = sec.protect(fid, plain)
    data_to_authenticator = bytes.fromhex("0031 15 02 00000200")
    mac = cmac(KEY, data_to_authenticator)
    assert frame[1] == 0x15 and frame[3] == 0x00 and frame[4:8] == mac[:4]
    assert frame[0] == e2e.e2e_crc(fid, frame)
    assert mac.hex() == "7c865ce015fa17c3735f52a60c714052"
    assert frame.hex(" ") == "30 15 02 00 7c 86 5c e0"
    ecu = SecOC(KEY)
    ecu.accepted[CONTROL_ID] = 0x1FF
    assert ecu.verify(fid, frame) and ecu.accepted[CONTROL_ID] == 0x200


def test_reconstruction_follows_secoc() -> None:
    assert reconstruct(0x1FF, 0x00) == 0x200
    assert reconstruct(0x105, 0x07) == 0x107
    assert reconstruct(0x105, 0x05) == 0x205  # the same low byte: the next block, never equal
    assert reconstruct(0x105, 0x03) == 0x203


def frames(n: int, sec: SecOC, message: Control | HostHeartbeat) -> list[tuple[int, bytes]]:
    tx = Transmitter(1)
    out = []
    for _ in range(n):
        fid, data = tx.encode(message)
        out.append((fid, sec.protect(fid, data)))
    return out


def test_replayed_reordered_forged_frames_never_verify() -> None:
    sent = frames(6, SecOC(KEY), Control(Request.SWITCH_ON))
    rx = SecOC(KEY)
    assert [rx.verify(*f) for f in sent[:3]] == [True, True, True]
    assert not rx.verify(*sent[1])  # replayed
    assert not rx.verify(*sent[0])  # older still
    assert rx.verify(*sent[4])  # one lost: fine, freshness only has to grow
    assert not rx.verify(*sent[3])  # reordered: older than the last accepted
    forged = bytearray(sent[5][1])
    forged[2] = Request.DISABLE_VOLTAGE  # another request, MAC unchanged
    forged[0] = e2e.e2e_crc(CONTROL_ID, forged)  # a correct CRC does not help
    assert not rx.verify(CONTROL_ID, bytes(forged))
    other_key = frames(6, SecOC(bytes(16)), Control(Request.SWITCH_ON))
    assert not rx.verify(*other_key[5])
    assert rx.verify(*sent[5])  # the genuine one still passes
    assert rx.accepted[CONTROL_ID] == 6


def test_a_long_gap_is_bridged_within_the_verify_attempts() -> None:
    sent = frames(1100, SecOC(KEY), HostHeartbeat(HostState.RUNNING))
    rx = SecOC(KEY)
    assert rx.verify(*sent[0])
    assert rx.verify(*sent[900])  # 899 lost: four blocks of 256 are tried
    assert not rx.verify(*sent[899])


def test_replayed_control_is_rejected_by_an_ecu_with_a_key() -> None:
    """Finding: a replayed old Control moved the ECU from OPERATION_ENABLED to SWITCHED_ON.
    With SecOC it is rejected (counted as ``auth``) and never acted on: the run completes."""
    replayer = Replayer(at_s=0.1, picks=(0, 1))
    res = run_lockstep(SHORT, PRESETS["improved"], TABLE_1, others=[replayer], key=KEY)
    assert replayer.replayed
    assert res.ecu_rejected["auth"] == 2 and res.ecu_rejected["counter"] == 0
    assert res.host.faults == [] and res.ecu_fault == "NONE"
    assert res.host.running_periods == 2500  # not a period lost


def test_authenticated_run_equals_the_plain_run() -> None:
    plain = run_lockstep(SHORT, PRESETS["improved"], TABLE_1)
    secured = run_lockstep(SHORT, PRESETS["improved"], TABLE_1, key=KEY)
    assert secured.host.faults == [] and secured.host.refused is None
    assert sum(secured.ecu_rejected.values()) == 0 and sum(secured.frames.rejected.values()) == 0
    assert SHORT.evaluate(secured.trace) == SHORT.evaluate(plain.trace)


def test_same_seed_same_bytes_with_secoc() -> None:
    class Collect(can.Listener):
        def __init__(self) -> None:
            self.frames: list[tuple[int, bytes]] = []

        def on_message_received(self, msg: can.Message) -> None:
            self.frames.append((msg.arbitration_id, bytes(msg.data)))

    runs = []
    for _ in range(2):
        log = Collect()
        run_lockstep(replace(SHORT, duration=0.05), PRESETS["improved"], TABLE_1, log=log, key=KEY)
        runs.append(log.frames)
    assert runs[0] == runs[1]
    assert any(fid == CONTROL_ID and data[1] & AUTHENTICATED_FLAG for fid, data in runs[0])


def started_ecu(secoc: SecOC | None) -> tuple[EcuNode, list[tuple[int, bytes]]]:
    ecu = EcuNode(MotorBench(TABLE_1, seed=2), EcuConfig(), secoc)
    return ecu, ecu.start(0.0)


def test_ecu_with_a_key_advertises_it_and_syncs_freshness() -> None:
    _, out = started_ecu(SecOC(KEY))
    rx = Receiver(1, accept=[Status, FreshnessSync])
    decoded = [d.message for d in (rx.receive(*f) for f in out) if d is not None]
    assert FreshnessSync(3, 0) in decoded and FreshnessSync(5, 0) in decoded
    assert any(isinstance(m, Status) and m.authentication == 1 for m in decoded)
    _, plain = started_ecu(None)
    decoded = [d.message for d in (rx.receive(*f) for f in plain) if d is not None]
    assert not any(isinstance(m, FreshnessSync) for m in decoded)


def test_mixed_configurations_are_refused_by_the_host_and_counted_by_the_ecu() -> None:
    # Host without a key, ECU with one: the ECU rejects the plain command as `auth`, and goes on
    # (any node can send one: it says nothing about the host).
    ecu, _ = started_ecu(SecOC(KEY))
    ecu.on_frame(*Transmitter(1).encode(Control(Request.SHUTDOWN)), 0.0)
    assert ecu.state is State.SWITCH_ON_DISABLED and ecu.rejected["auth"] == 1
    # Host with a key, ECU without: the same, the other way round.
    ecu, _ = started_ecu(None)
    ecu.on_frame(*frames(1, SecOC(KEY), Control(Request.SHUTDOWN))[0], 0.0)
    assert ecu.state is State.SWITCH_ON_DISABLED and ecu.rejected["auth"] == 1
    ecu.on_frame(*Transmitter(1).encode(Control(Request.SHUTDOWN)), 0.0)
    assert ecu.state is State.READY_TO_SWITCH_ON
    # The host sees it in Status.authentication, before it sends any command.
    for host_key, ecu_key in ((KEY, None), (None, KEY)):
        host = new_host()
        host.secoc = None if host_key is None else SecOC(host_key)
        _, out = started_ecu(None if ecu_key is None else SecOC(ecu_key))
        sent = [f for fid, data in out for f in host.on_frame(fid, data, 0.0)]
        assert host.report.refused is not None and "mixed configuration" in host.report.refused
        assert host.report.refusal is Refusal.KEY and "--key" not in host.report.refused
        assert host.done and not any(fid == CONTROL_ID for fid, _ in sent)


def write_key(path: Path, text: str, mode: int) -> Path:
    path.write_text(text)
    os.chmod(path, mode)
    return path


def test_key_files_are_checked(tmp_path: Path) -> None:
    good = write_key(tmp_path / "k", "# node 1\n000102030405060708090a0b0c0d0e0f\n", 0o600)
    assert load_key(good) == KEY
    with pytest.raises(KeyFileError, match="accessible by group or others"):
        load_key(write_key(tmp_path / "shared", KEY.hex(), 0o644))
    with pytest.raises(KeyFileError, match="32 hexadecimal digits"):
        load_key(write_key(tmp_path / "short", "0011", 0o600))
    with pytest.raises(KeyFileError, match="32 hexadecimal digits"):
        load_key(write_key(tmp_path / "two", f"{KEY.hex()}\n{KEY.hex()}\n", 0o600))
    with pytest.raises(KeyFileError):
        load_key(tmp_path / "missing")


def test_drive_run_refuses_a_shared_key_file_and_runs_with_a_private_one(tmp_path: Path) -> None:
    runner = CliRunner()
    shared = write_key(tmp_path / "shared.key", KEY.hex(), 0o640)
    res = runner.invoke(app, ["run", "--key", str(shared), "--speed", "100", "--duration", "0.05"])
    assert res.exit_code == 2
    assert "accessible by group or others (mode 0640)" in res.output
    assert len(res.output.strip().splitlines()) == 1
    private = write_key(tmp_path / "node1.key", KEY.hex(), 0o600)
    res = runner.invoke(
        app, ["run", "--key", str(private), "--speed", "100", "--duration", "0.05", "--json"]
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["faults"] == [] and summary["ecu"]["rejected"]["auth"] == 0


def test_secoc_signals_sit_where_the_dbc_says() -> None:
    layout = codec.LAYOUTS["Control"]
    where = {s.name: (s.start, s.length) for s in layout.signals if s.kind == "secoc"}
    assert where == {"authenticated": (12, 1), "freshness": (24, 8), "mac": (32, 32)}
    assert layout.secoc and codec.LAYOUTS["HostHeartbeat"].secoc
    assert not codec.LAYOUTS["VoltageCommand"].secoc  # no room in 8 bytes: see protocol.md
    assert Fault.SECOND_MASTER.value == 11


@requires_msgpack
@pytest.mark.parametrize("keyed", ["sim", "run"])
def test_a_mixed_configuration_across_processes_is_refused_in_one_line(
    tmp_path: Path, keyed: str
) -> None:
    key = write_key(tmp_path / "node1.key", KEY.hex(), 0o600)
    sim_key = ["--key", str(key)] if keyed == "sim" else []
    run_key = ["--key", str(key)] if keyed == "run" else []
    host, _, _ = run_against_sim(sim_key, ["--speed", "100", "--duration", "0.1", *run_key])
    assert host.returncode == 2, host.stderr
    last = host.stderr.strip().splitlines()[-1]
    assert last.startswith("error: --key: refused to enable the drive: mixed configuration: ")
    assert ("this host has a SecOC key" in last) == (keyed == "run")
