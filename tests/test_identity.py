"""Identity and limits on the bus: what the ECU announces, and the host that refuses a mismatch."""

from __future__ import annotations

from collections import deque
from pathlib import Path

import pytest
from typer.testing import CliRunner

from can_protocol import (
    PROTOCOL_VERSION,
    Control,
    Encoder,
    HostHeartbeat,
    HostState,
    Identity,
    Limits,
    State,
    decode,
    encode,
)
from cli.main import app
from drive.control import (
    PRESETS,
    TABLE_1,
    DriveController,
    EncoderParams,
    InverterParams,
    RatedLimits,
    speed_setpoints,
)
from drive.host import HostConfig, HostNode, Refusal
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode
from tests.test_fault_host import FlakyBus

MOTORS = Path(__file__).resolve().parents[1] / "examples" / "motors"


def host(
    T_s: float = 1e-4,
    encoder: EncoderParams = EncoderParams(),  # noqa: B008 - frozen
    inverter: InverterParams = InverterParams(),  # noqa: B008 - frozen
    connect_timeout_s: float = 5.0,
) -> HostNode:
    ctrl = DriveController(TABLE_1, encoder, inverter, PRESETS["improved"], T_s)
    return HostNode(
        ctrl,
        speed_setpoints(lambda t: 0.0),
        1.0,
        HostConfig(T_s=T_s, connect_timeout_s=connect_timeout_s),
    )


def ecu(**config: object) -> EcuNode:
    return EcuNode(MotorBench(TABLE_1), EcuConfig(**config))  # type: ignore[arg-type]


def serve(
    h: HostNode, e: EcuNode, periods: int, drop: frozenset[int] = frozenset()
) -> list[tuple[int, bytes]]:
    """Lockstep by hand: the ECU's frames (but ``drop``'s ids) to the host, its answers back,
    ``tick`` every period; returns the host's frames."""
    sent: list[tuple[int, bytes]] = []
    pending = e.start(0.0)
    for _ in range(periods):
        while pending:
            frame = pending.pop(0)
            if frame[0] in drop:
                continue
            for answer in h.on_frame(*frame, e.t):
                sent.append(answer)
                pending += e.on_frame(*answer, e.t)
        pending = e.tick(e.t)
        sent += h.tick(e.t)
        if h.done:
            break
    return sent


def requests(frames: list[tuple[int, bytes]]) -> list[str]:
    out = []
    for frame in frames:
        d = decode(*frame)
        if isinstance(d, tuple) and isinstance(d.message, Control):
            out.append(d.message.request.name)
    return out


def test_the_ecu_announces_itself_at_start_for_a_new_host_and_every_second() -> None:
    e = ecu(T_s=1e-3, lockstep=False)
    names = [type(d.message).__name__ for d in map(lambda f: decode(*f), e.start(0.0))]
    assert names == ["Feedback", "Status", "Identity", "Limits", "Encoder"]
    ident, limits, enc = e.identity()
    assert ident == Identity(
        PROTOCOL_VERSION, 20, 1e-3, 0.05, e.config.placements, e.config.schemes
    )
    assert limits == Limits(35.0, 400.0, 700.0) and enc == Encoder(16384, 4000.0, 1)
    kinds: dict[str, list[int]] = {}
    beat = encode(HostHeartbeat(HostState.STARTING), 0)
    for k in range(1, 2001):
        frames = e.tick(k * 1e-3)  # real time, no host: one period a tick
        if k == 1500:
            frames += e.on_frame(*beat, 0.0)  # the first HostHeartbeat: announced at once
        for f in frames:
            d = decode(*f)
            assert isinstance(d, tuple)
            kinds.setdefault(type(d.message).__name__, []).append(e.k)
    assert kinds["Identity"] == kinds["Encoder"] == [1000, 1500, 2000]
    assert kinds["Diagnostics"] == list(range(100, 2001, 100))


def test_a_matching_host_walks_to_operation_enabled() -> None:
    h = host()
    sent = serve(h, ecu(), 600)
    assert requests(sent)[:3] == ["SHUTDOWN", "SWITCH_ON", "ENABLE_OPERATION"]
    assert h.report.refused is None and h.report.identity_at == 0.0
    assert h.ecu_state is State.OPERATION_ENABLED


@pytest.mark.parametrize(
    ("make_host", "make_ecu", "reason"),
    [
        (
            lambda: host(T_s=5e-4),
            lambda: ecu(T_s=1e-4),
            "control period: the ECU runs at 10000 Hz (100 us), this host at 2000 Hz (500 us)",
        ),
        (
            lambda: host(encoder=EncoderParams(counts_per_rev=4096)),
            lambda: ecu(),
            "encoder: the ECU counts 16384 per turn, the motor file 4096",
        ),
    ],
    ids=["rate", "counts"],
)
def test_a_mismatch_is_refused_with_its_reason_and_nothing_is_enabled(
    make_host: object, make_ecu: object, reason: str
) -> None:
    h, e = make_host(), make_ecu()  # type: ignore[operator]
    sent = serve(h, e, 600)
    assert h.report.refused == reason and h.report.refusal is Refusal.IDENTITY
    assert h.done and requests(sent) == []
    assert e.state is State.SWITCH_ON_DISABLED


def test_limits_the_host_will_run_into_are_warnings() -> None:
    h = host(inverter=InverterParams(u_dc=48.0))
    limits = EcuConfig.sized_for(InverterParams(), RatedLimits(i_max=10.0, speed_max_rpm=3000))
    serve(h, EcuNode(MotorBench(TABLE_1), limits), 600)
    assert h.report.refused is None and h.ecu_state is State.OPERATION_ENABLED
    assert h.report.warnings == [
        "current limit: the controller may ask 20 A, the ECU trips at 17.5 A",
        "DC link: the motor file's 48 V is outside the ECU's 399.6..702 V window",
    ]


def test_a_protocol_version_mismatch_is_refused() -> None:
    h = host()
    e = ecu()
    frames = e.start(0.0)
    old = encode(Identity(PROTOCOL_VERSION - 2, 20, 1e-4, 0.05), 0)
    for f in frames:
        h.on_frame(*(old if f[0] == old[0] else f), 0.0)
    assert h.report.refused == (
        f"protocol version: the ECU speaks {PROTOCOL_VERSION - 2}, this host {PROTOCOL_VERSION}"
    )


def test_an_ecu_that_never_announces_itself_is_refused_after_the_connect_timeout() -> None:
    h = host(connect_timeout_s=0.02)
    e = ecu()
    sent = serve(h, e, 1000, drop=frozenset(encode(m, 0)[0] for m in e.identity()))
    assert h.report.refused == (
        f"no Identity, Limits, Encoder from the ECU within 0.02 s (protocol version"
        f" {PROTOCOL_VERSION} announces them)"
    )
    assert h.done and requests(sent) == [] and e.k == 201


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--rate", "2000"], "control period: the ECU runs at 10000 Hz (100 us), this host at"),
        (
            ["--motor", str(MOTORS / "outrunner_24v_14pp.toml")],
            "encoder: the ECU counts 16384 per turn, the motor file 4096",
        ),
    ],
    ids=["rate", "counts"],
)
def test_drive_run_refuses_a_mismatched_board_with_exit_2_and_one_line(
    monkeypatch: pytest.MonkeyPatch, args: list[str], words: str
) -> None:
    buses: list[FlakyBus] = []

    def open_board(*_: object, **__: object) -> FlakyBus:
        bus = FlakyBus("none", after=10**9)  # never fails: a board at 10 kHz, 16384 counts
        bus.ecu = ecu(T_s=1e-4)
        bus.queue = deque(bus.ecu.start(0.0))
        buses.append(bus)
        return bus

    monkeypatch.setattr("drive.api.batch.open_bus", open_board)
    res = CliRunner().invoke(app, ["run", "-i", "virtual", "-c", "board", "--speed", "100", *args])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert lines[-1].startswith("error: refused to enable the drive: ") and words in lines[-1]
    (bus,) = buses
    assert bus.ecu.state is State.SWITCH_ON_DISABLED
