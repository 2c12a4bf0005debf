"""The simulated ECU driven frame by frame by a scripted host: no bus, every byte from the codec."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from can_protocol import (
    Control,
    Diagnostics,
    Encoder,
    Fault,
    Feedback,
    HostHeartbeat,
    HostState,
    Identity,
    Limits,
    LoadCommand,
    Message,
    Receiver,
    Request,
    State,
    Status,
    Transmitter,
    VoltageCommand,
    decode,
    encode,
)
from can_protocol.codec import Decoded
from drive.control import TABLE_1, EncoderParams, rpm_to_rad_s
from sim_backend.bench import MotorBench
from sim_backend.ecu import LOCKSTEP_TIMEOUT_S, EcuConfig, EcuNode, Frame
from sim_backend.plant import PlantState

T_S = 1e-4
ECU_INFO = (Identity, Limits, Encoder, Diagnostics)
HANDSHAKE = (Request.SHUTDOWN, Request.SWITCH_ON, Request.ENABLE_OPERATION)


class Host:
    """A scripted host: encodes with its own Transmitter, decodes what the ECU sends."""

    def __init__(self, node: int = 1) -> None:
        self.tx = Transmitter(node)
        self.rx = Receiver(node, accept=[Feedback, Status, *ECU_INFO])
        self.info: list[Message] = []  # Identity, Limits, Encoder, Diagnostics
        self.feedback: list[Decoded] = []
        self.samples: list[Feedback] = []
        self.status: list[Status] = []

    def take(self, frames: list[Frame]) -> None:
        for fid, data in frames:
            d = self.rx.receive(fid, data)
            assert d is not None, f"ECU sent a frame its host rejects: {fid:#x} {data.hex()}"
            if isinstance(d.message, Feedback):
                self.feedback.append(d)
                self.samples.append(d.message)
            elif isinstance(d.message, ECU_INFO):
                self.info.append(d.message)
            else:
                assert isinstance(d.message, Status)
                self.status.append(d.message)

    def control(self, request: Request) -> Frame:
        return self.tx.encode(Control(request))

    def answer(self, u_ab: tuple[float, float] = (0.0, 0.0)) -> Frame:
        return self.tx.encode(VoltageCommand(self.feedback[-1].counter, *u_ab))

    def heartbeat(self) -> Frame:
        return self.tx.encode(HostHeartbeat(HostState.RUNNING))

    def load(self, torque: float) -> Frame:
        return encode(LoadCommand(torque), node=self.tx.node)


def send(ecu: EcuNode, host: Host, frame: Frame, now: float = 0.0) -> list[Frame]:
    out = ecu.on_frame(*frame, now)
    host.take(out)
    return out


def started(
    config: EcuConfig = EcuConfig(),  # noqa: B008 - frozen
    bench: MotorBench | None = None,
    now: float = 0.0,
) -> tuple[EcuNode, Host]:
    ecu = EcuNode(MotorBench(TABLE_1, seed=3) if bench is None else bench, config)
    host = Host(config.node_id)
    host.take(ecu.start(now))
    return ecu, host


def period(
    ecu: EcuNode, host: Host, u_ab: tuple[float, float] = (0.0, 0.0), now: float = 0.0
) -> list[Frame]:
    """One lockstep period: answer the latest Feedback, tick."""
    send(ecu, host, host.answer(u_ab), now)
    out = ecu.tick(now)
    host.take(out)
    return out


def enable_lockstep(ecu: EcuNode, host: Host) -> None:
    for request in HANDSHAKE:
        send(ecu, host, host.control(request))
        period(ecu, host)
    assert ecu.state is State.OPERATION_ENABLED


def run(
    ecu: EcuNode, host: Host, n: int, u: Callable[[int], tuple[float, float]] | None = None
) -> None:
    for _ in range(n):
        period(ecu, host, (0.0, 0.0) if u is None else u(ecu.k))


# -- state machine over the wire ------------------------------------------------------------


def test_time_is_k_periods_not_a_running_sum() -> None:
    ecu = EcuNode(MotorBench(TABLE_1), EcuConfig(T_s=1e-4, lockstep=True))
    ecu.start(0.0)
    seen = []
    for now in range(10):
        ecu.deadline(float(now))
        seen.append((ecu.k, ecu.t))
    # k * T_s exactly, as the frames are stamped (a running sum drifts from it).
    assert seen == [(k, k * 1e-4) for k in range(1, 11)]


def test_start_sends_feedback_0_and_status() -> None:
    ecu = EcuNode(MotorBench(TABLE_1), EcuConfig())
    assert ecu.state is State.NOT_READY_TO_SWITCH_ON
    with pytest.raises(RuntimeError):
        ecu.tick(0.0)
    with pytest.raises(RuntimeError):
        ecu.on_frame(0x11, bytes(8), 0.0)
    host = Host()
    host.take(ecu.start(0.0))
    assert [d.counter for d in host.feedback] == [0]
    assert host.status == [Status(State.SWITCH_ON_DISABLED, Fault.NONE, 540.0, 0)]
    assert (ecu.k, ecu.t, ecu.state, ecu.fault) == (0, 0.0, State.SWITCH_ON_DISABLED, Fault.NONE)
    with pytest.raises(RuntimeError):
        ecu.start(0.0)


def test_handshake_with_status_on_every_change() -> None:
    ecu, host = started()
    states = (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED)
    for request, state in zip(HANDSHAKE, states, strict=True):
        out = send(ecu, host, host.control(request))
        assert len(out) == 1 and host.status[-1].state is state
        assert ecu.power_stage_on is (state is State.OPERATION_ENABLED)
    # A request the state does not allow: ignored, counted, no Status.
    assert send(ecu, host, host.control(Request.FAULT_RESET)) == []
    assert ecu.ignored_requests == 1 and ecu.state is State.OPERATION_ENABLED
    send(ecu, host, host.control(Request.DISABLE_VOLTAGE))
    assert host.status[-1].state is State.SWITCH_ON_DISABLED


def test_cyclic_status_and_feedback_every_period() -> None:
    ecu, host = started()
    run(ecu, host, 300)
    assert [d.counter for d in host.feedback] == [k % 16 for k in range(301)]
    assert len(host.status) == 1 + 3  # start, then every 100 periods (10 ms)


def test_power_stage_off_unless_operation_enabled() -> None:
    ecu, host = started()
    big = (100.0, -50.0)
    for request in (Request.SHUTDOWN, Request.SWITCH_ON):
        send(ecu, host, host.control(request))
        run(ecu, host, 5, lambda _k: big)
        st = ecu.bench.plant.state
        assert (st.i_alpha, st.i_beta) == (0.0, 0.0) and ecu.u_ab_applied is None
    assert max(abs(f.i_a) for f in host.samples) < 0.2  # sensor noise only
    send(ecu, host, host.control(Request.ENABLE_OPERATION))
    run(ecu, host, 3, lambda _k: big)
    assert ecu.u_ab_applied == pytest.approx(big) and ecu.bench.plant.state.i_alpha > 1.0
    # Quick stop: the pulses stop at once, SWITCH_ON_DISABLED one period later.
    send(ecu, host, host.control(Request.QUICK_STOP))
    assert ecu.state is State.QUICK_STOP_ACTIVE and not ecu.power_stage_on
    period(ecu, host, big)
    assert ecu.state is State.SWITCH_ON_DISABLED and ecu.bench.plant.state.i_alpha == 0.0
    assert [s.state for s in host.status[-2:]] == [
        State.QUICK_STOP_ACTIVE,
        State.SWITCH_ON_DISABLED,
    ]


# -- timing ---------------------------------------------------------------------------------


def test_lockstep_applies_the_answer_to_k_over_the_period_after_next() -> None:
    """Bit-exact against a bench stepped by hand with the same seed."""
    ecu, host = started(bench=MotorBench(TABLE_1, seed=11))
    answers: list[tuple[float, float]] = []  # answers[j]: the voltage answering Feedback j
    loads: dict[int, float] = {}  # period j -> load torque delivered before its tick

    def step(u_ab: tuple[float, float]) -> None:
        fid, data = host.answer(u_ab)
        cmd = decode(fid, data)
        assert isinstance(cmd, Decoded) and isinstance(cmd.message, VoltageCommand)
        answers.append((cmd.message.u_alpha, cmd.message.u_beta))
        send(ecu, host, (fid, data))
        host.take(ecu.tick(0.0))

    for request in HANDSHAKE:  # periods 0, 1 open; 2 on (with the answer to 1, zeros)
        send(ecu, host, host.control(request))
        step((0.0, 0.0))
    for k in range(3, 60):
        if k == 20:
            send(ecu, host, host.load(2.5))
            loads[k] = 2.5
        step((40.0 * math.cos(0.2 * k), 40.0 * math.sin(0.2 * k)))
    assert ecu.tau_load == 2.5 and ecu.k == 60

    def replica(shift: int) -> tuple[list[Frame], PlantState]:
        bench = MotorBench(TABLE_1, seed=11)
        frames = []
        tau = 0.0
        for j in range(ecu.k + 1):
            frames.append(encode(Feedback(*bench.sample()), counter=j % 16))
            if j == ecu.k:
                break
            tau = loads.get(j, tau)
            if j < 2:
                bench.step_open(tau, T_S, hold_speed=False)
            else:
                bench.step(answers[j - shift], tau, T_S)
        return frames, bench.plant.state

    sent = [encode(d.message, counter=d.counter) for d in host.feedback]
    frames, state = replica(shift=1)
    assert sent == frames
    assert ecu.bench.plant.state == state
    # The same replica with no computation delay differs: the test sees the alignment.
    assert replica(shift=0)[0] != frames


def test_lockstep_waits_for_the_answer_to_the_latest_feedback() -> None:
    ecu, host = started()
    assert ecu.tick(0.0) == [] and ecu.k == 0
    period(ecu, host)
    stale = host.tx.encode(VoltageCommand(0, 1.0, 1.0))  # answers Feedback 0, not the latest 1
    send(ecu, host, stale)
    assert ecu.late_commands == 1
    assert ecu.tick(0.09) == [] and ecu.k == 1


def test_lockstep_wall_clock_timeout_is_a_watchdog_fault() -> None:
    ecu, host = started(EcuConfig(lockstep_timeout_s=2.0))
    enable_lockstep(ecu, host)
    period(ecu, host, now=10.0)  # Feedback k sent at wall clock 10 s
    assert ecu.tick(11.9) == []
    out = ecu.tick(12.0)
    host.take(out)
    assert ecu.fault is Fault.WATCHDOG and not ecu.power_stage_on
    assert host.status[-1].fault is Fault.WATCHDOG and ecu.missed_deadlines == 1
    assert len(host.feedback) == ecu.k + 1  # advanced anyway: a fresh Feedback to answer


def test_lockstep_timeout_with_power_stage_off_just_advances() -> None:
    ecu, host = started()
    assert ecu.config.lockstep_timeout_s == LOCKSTEP_TIMEOUT_S == 0.1
    send(ecu, host, host.control(Request.SHUTDOWN))  # a host there, with the drive engaged
    period(ecu, host)
    assert ecu.tick(0.09) == []
    host.take(ecu.tick(0.1))
    assert ecu.k == 2 and ecu.fault is Fault.NONE and ecu.missed_deadlines == 0


def test_lockstep_without_a_host_repeats_its_feedback_and_time_stands_still() -> None:
    """Finding (issue 24, item 8): a host started after `drive sim --lockstep` joined at
    whichever Feedback the timeouts had reached by then, so that every run was another."""
    ecu, host = started()
    first = host.feedback[-1]
    for n in range(1, 4):
        repeated = ecu.tick(0.1 * n)
        assert ecu.k == 0 and len(repeated) == 1
        assert decode(*repeated[0]) == first  # Feedback 0 again, byte for byte
    # A host answers it: from then on a timeout advances (its answer may have been lost).
    period(ecu, host, now=0.35)
    host.take(ecu.tick(0.45))
    assert ecu.k == 2


def realtime_enabled(max_missed_deadlines: int = 20) -> tuple[EcuNode, Host]:
    ecu, host = started(EcuConfig(lockstep=False, max_missed_deadlines=max_missed_deadlines))
    for request in HANDSHAKE:
        send(ecu, host, host.control(request), now=0.3 * T_S)
        send(ecu, host, host.answer(), now=0.4 * T_S)
        host.take(ecu.tick((ecu.k + 1.0) * T_S + 1e-9))
    assert ecu.state is State.OPERATION_ENABLED
    return ecu, host


def boundary(ecu: EcuNode, frac: float = 0.0) -> float:
    """Wall clock of the next period boundary (plus a fraction of a period)."""
    return (ecu.k + 1 + frac) * T_S


def test_realtime_missed_deadline_holds_the_last_voltage_then_watchdog() -> None:
    ecu, host = realtime_enabled(max_missed_deadlines=20)
    v1 = (30.0, -10.0)
    send(ecu, host, host.answer(v1), now=boundary(ecu, -0.5))
    host.take(ecu.tick(boundary(ecu)))
    assert ecu.u_ab_cmd == pytest.approx(v1) and ecu.missed_deadlines == 0
    held = v1
    for n in range(1, 6):  # no answers: the fallback holds v1 in the rotor frame
        counts = [d.message.encoder_count for d in host.feedback[-2:]]
        host.take(ecu.tick(boundary(ecu)))
        # Turned by the angle the encoder saw over the last period.
        turn = (counts[1] - counts[0]) * 2 * math.pi * TABLE_1.p / EncoderParams().counts_per_rev
        held = (
            math.cos(turn) * held[0] - math.sin(turn) * held[1],
            math.sin(turn) * held[0] + math.cos(turn) * held[1],
        )
        assert ecu.missed_deadlines == n and ecu.u_ab_cmd == pytest.approx(held)
    assert held != pytest.approx(v1)  # the rotor did turn
    # An answer after its boundary is late: counted, not applied, and the boundary is missed.
    # Here the tick itself runs late, as a busy runner's would: the frame's time decides.
    send(ecu, host, host.answer((-30.0, 0.0)), now=boundary(ecu, 0.1))
    host.take(ecu.tick(boundary(ecu, 0.2)))
    assert ecu.late_commands == 1 and ecu.missed_deadlines == 6
    assert math.hypot(*ecu.u_ab_cmd) == pytest.approx(math.hypot(*v1))  # still v1, held
    older = VoltageCommand((ecu.k - 1) % 16, 1.0, 1.0)
    send(ecu, host, host.tx.encode(older), now=boundary(ecu, -0.5))
    assert ecu.late_commands == 2  # answers an older Feedback
    # Back in time: the streak restarts, so 19 misses more do not trip ...
    send(ecu, host, host.answer(v1), now=boundary(ecu, -0.5))
    host.take(ecu.tick(boundary(ecu)))
    for _ in range(19):
        host.take(ecu.tick(boundary(ecu)))
    assert ecu.fault is Fault.NONE and ecu.missed_deadlines == 25
    # ... and the 20th consecutive does.
    host.take(ecu.tick(boundary(ecu)))
    assert ecu.fault is Fault.WATCHDOG and ecu.state is State.FAULT_REACTION_ACTIVE
    assert host.status[-1] == Status(State.FAULT_REACTION_ACTIVE, Fault.WATCHDOG, 540.0, 26)
    host.take(ecu.tick(boundary(ecu)))
    assert ecu.state is State.FAULT and ecu.bench.plant.state.i_alpha == 0.0
    assert ecu.missed_deadlines == 26  # not counted with the power stage off


def test_realtime_catch_up_is_bounded_and_reanchors() -> None:
    ecu, host = realtime_enabled(max_missed_deadlines=20)
    k0 = ecu.k
    out = ecu.tick(1.0)  # 10 000 boundaries late
    host.take(out)
    assert ecu.k - k0 == 21 and len([f for f in out if f[0] == 0x011]) == 21
    assert ecu.fault is Fault.WATCHDOG
    assert ecu.tick(1.0) == []  # the rest was dropped ...
    host.take(ecu.tick(1.0 + 1.01 * T_S))  # ... and the schedule follows the wall clock again
    assert ecu.k - k0 == 22


def test_realtime_without_power_stage_counts_nothing() -> None:
    ecu, host = started(EcuConfig(lockstep=False))
    for k in range(1, 50):
        host.take(ecu.tick(k * T_S + 1e-9))
    assert ecu.k == 49 and ecu.missed_deadlines == 0 and ecu.fault is Fault.NONE


# -- faults ---------------------------------------------------------------------------------


def test_heartbeat_lost() -> None:
    ecu, host = started()
    run(ecu, host, 200)  # no heartbeat seen yet: no supervision
    send(ecu, host, host.control(Request.SHUTDOWN))  # supervised once the host engages it
    for _ in range(10):
        send(ecu, host, host.heartbeat())
        run(ecu, host, 100)  # 100 Hz
    assert ecu.fault is Fault.NONE
    last = ecu.k - 100
    run(ecu, host, 400)
    assert ecu.fault is Fault.NONE
    run(ecu, host, 1)
    assert ecu.k - last == 501 and ecu.fault is Fault.HOST_HEARTBEAT_LOST
    assert host.status[-1].fault is Fault.HOST_HEARTBEAT_LOST


def test_a_host_that_disables_and_falls_silent_leaves_the_ecu_ready_for_the_next() -> None:
    """Finding (issue 24, item 2): a second `drive run` found HOST_HEARTBEAT_LOST latched by the
    first run's clean exit, and in lockstep its first answer rejected on the alive counter."""
    ecu, host = started()
    enable_lockstep(ecu, host)
    for _ in range(7):  # the first host's counters run on
        send(ecu, host, host.heartbeat())
        run(ecu, host, 10)
    send(ecu, host, host.control(Request.DISABLE_VOLTAGE))
    assert ecu.state is State.SWITCH_ON_DISABLED
    run(ecu, host, 600)  # silent for longer than the heartbeat timeout: it has left
    assert ecu.fault is Fault.NONE and host.status[-1].fault is Fault.NONE
    # The next host begins its counters anew: its first frames are accepted, and its first
    # heartbeat is a host appearing (the ECU announces itself at once).
    rejected = dict(ecu.rejected)
    second = Host()
    second.feedback = host.feedback
    info = len(second.info)
    send(ecu, second, second.heartbeat())
    assert [type(m) for m in second.info[info:]] == [Identity, Limits, Encoder]
    send(ecu, second, second.control(Request.SHUTDOWN))
    assert ecu.state is State.READY_TO_SWITCH_ON and ecu.rejected == rejected


def test_a_lockstep_host_that_left_is_forgotten_at_the_first_timeout() -> None:
    ecu, host = started()
    enable_lockstep(ecu, host)
    send(ecu, host, host.control(Request.DISABLE_VOLTAGE))
    period(ecu, host, now=1.0)
    k = ecu.k
    host.take(ecu.tick(1.1))  # the host has gone: one idle period, then time stands still
    assert ecu.k == k + 1 and ecu.fault is Fault.NONE
    host.take(ecu.tick(1.2))
    assert ecu.k == k + 1
    second = Host()
    second.feedback = host.feedback
    rejected = dict(ecu.rejected)
    period(ecu, second, now=1.25)  # its first answer (alive counter 0) is accepted
    assert ecu.k == k + 2 and ecu.rejected == rejected


def reset_and_reenable(ecu: EcuNode, host: Host) -> None:
    period(ecu, host)
    assert ecu.state is State.FAULT
    send(ecu, host, host.control(Request.FAULT_RESET))
    assert (ecu.state, ecu.fault) == (State.SWITCH_ON_DISABLED, Fault.NONE)
    assert host.status[-1] == Status(State.SWITCH_ON_DISABLED, Fault.NONE, ecu.u_dc, 0)
    enable_lockstep(ecu, host)


def test_overcurrent_latched_first_fault_kept_and_reset() -> None:
    ecu, host = started()
    enable_lockstep(ecu, host)
    n = 0
    while ecu.fault is Fault.NONE and n < 50:
        period(ecu, host, (300.0, 0.0))  # about 3.5 A more per period at standstill
        n += 1
    assert ecu.fault is Fault.OVERCURRENT and 9 <= n <= 14
    assert host.samples[-1].i_a > 35.0 and not ecu.power_stage_on
    ecu.set_u_dc(300.0)  # a second fault while latched: the first stays
    period(ecu, host)
    assert ecu.fault is Fault.OVERCURRENT and ecu.bench.plant.state.i_alpha == 0.0
    ecu.set_u_dc(540.0)
    send(ecu, host, host.control(Request.FAULT_RESET))
    assert ecu.state is State.SWITCH_ON_DISABLED
    enable_lockstep(ecu, host)
    run(ecu, host, 5, lambda _k: (10.0, 0.0))
    assert ecu.fault is Fault.NONE


@pytest.mark.parametrize(("speed_rpm", "fault"), [(1900.0, Fault.NONE), (2100.0, Fault.OVERSPEED)])
def test_overspeed(speed_rpm: float, fault: Fault) -> None:
    bench = MotorBench(TABLE_1, state=PlantState(w_m=rpm_to_rad_s(speed_rpm)))
    ecu, host = started(EcuConfig(overspeed_rpm=2000.0, hold_speed_while_disabled=True), bench)
    run(ecu, host, 20)
    assert ecu.fault is fault
    w_m = rpm_to_rad_s(speed_rpm)
    assert bench.plant.state.w_m == w_m  # the dynamometer held it, the angle advanced at it
    assert bench.plant.state.theta_m == pytest.approx(w_m * 20 * T_S, rel=1e-12)
    assert (bench.k, bench.t) == (ecu.k, pytest.approx(ecu.t))


def test_the_dynamometer_holds_the_speed_until_the_first_enable_then_lets_go() -> None:
    """Finding (issue 24, item 3): `drive sim` held the shaft whenever the power stage was off,
    so `drive commission`'s coast-down found a rotor that did not slow down."""
    w_m = rpm_to_rad_s(300.0)
    bench = MotorBench(TABLE_1, state=PlantState(w_m=w_m))
    config = EcuConfig(hold_speed_while_disabled=True, hold_until_enabled=True)
    ecu, host = started(config, bench)
    run(ecu, host, 20)
    assert bench.plant.state.w_m == w_m  # held while the host starts: a flying start
    enable_lockstep(ecu, host)
    send(ecu, host, host.control(Request.DISABLE_VOLTAGE))
    w_off = bench.plant.state.w_m
    run(ecu, host, 200)
    assert 0.0 < bench.plant.state.w_m < w_off  # it coasts under its friction


@pytest.mark.parametrize(
    ("u_dc", "fault"),
    [(350.0, Fault.UNDERVOLTAGE), (720.0, Fault.OVERVOLTAGE), (650.0, Fault.NONE)],
)
def test_dc_link_limits(u_dc: float, fault: Fault) -> None:
    ecu, host = started()
    enable_lockstep(ecu, host)
    ecu.set_u_dc(u_dc)
    period(ecu, host)
    assert ecu.fault is fault and ecu.power_stage_on is (fault is Fault.NONE)
    if fault is not Fault.NONE:
        assert host.status[-1] == Status(State.FAULT_REACTION_ACTIVE, fault, u_dc, 0)
        ecu.set_u_dc(540.0)
        period(ecu, host)
        assert ecu.fault is fault  # latched after the cause went away
        send(ecu, host, host.control(Request.FAULT_RESET))
        enable_lockstep(ecu, host)


def test_encoder_jump() -> None:
    ecu, host = started()
    enable_lockstep(ecu, host)
    ecu.bench.encoder.glitch(221)  # above the derived 220 counts: not motion
    period(ecu, host)
    assert ecu.fault is Fault.ENCODER
    reset_and_reenable(ecu, host)
    ecu.bench.encoder.glitch(200)  # plausible as a count step, but faster than overspeed
    period(ecu, host)
    assert ecu.fault is Fault.OVERSPEED


def test_encoder_threshold_is_derived_from_overspeed() -> None:
    config = EcuConfig()
    assert config.overspeed_counts(16384) == pytest.approx(4000 / 60 * 16384 * T_S)
    assert config.max_encoder_jump(16384) == 220  # ceil(2 x 109.2) + 1
    assert EcuConfig(encoder_max_jump=50).max_encoder_jump(16384) == 50
    with pytest.raises(ValueError, match="half a turn"):
        EcuNode(MotorBench(TABLE_1), EcuConfig(encoder_max_jump=8192))


# -- E2E --------------------------------------------------------------------------------------


def flip(frame: Frame, bit: int) -> Frame:
    fid, data = frame
    raw = bytearray(data)
    raw[bit // 8] ^= 1 << (bit % 8)
    return fid, bytes(raw)


def test_corrupted_frames_are_rejected_counted_and_never_acted_on() -> None:
    ecu, host = started()
    for bit in range(24):  # every bit of a Control SHUTDOWN
        assert send(ecu, host, flip(encode(Control(Request.SHUTDOWN), counter=0), bit)) == []
        send(ecu, host, host.heartbeat())  # a good frame between: no E2E fault
    assert ecu.state is State.SWITCH_ON_DISABLED and ecu.fault is Fault.NONE
    assert ecu.rejected["crc"] == 24
    # A corrupted answer does not release the lockstep ECU; a corrupted load is not taken.
    send(ecu, host, flip(host.answer((50.0, 0.0)), 17))
    assert ecu.tick(0.0) == [] and ecu.k == 0
    send(ecu, host, (0x701, b"\x10"))  # LoadCommand has no CRC: a wrong length is caught
    assert ecu.tau_load == 0.0
    assert ecu.rejected == {
        "crc": 25,
        "counter": 0,
        "length": 1,
        "unknown_id": 0,
        "value": 0,
        "auth": 0,
    }


def test_e2e_fault_after_consecutive_rejections() -> None:
    ecu, host = started(EcuConfig(max_consecutive_e2e_errors=10))
    garbage = flip(host.heartbeat(), 20)
    for _ in range(9):
        send(ecu, host, garbage)
    send(ecu, host, host.heartbeat())  # resets the streak
    for _ in range(9):
        send(ecu, host, garbage)
    assert ecu.fault is Fault.NONE
    out = send(ecu, host, garbage)
    assert ecu.fault is Fault.E2E and host.status[-1].fault is Fault.E2E and len(out) == 1


def test_load_command_sets_the_dynamometer_torque() -> None:
    ecu, host = started()
    send(ecu, host, host.load(3.0))
    assert ecu.tau_load == 3.0
    run(ecu, host, 10)
    # At rest with the power stage off, a positive load drives negative rotation (eq. 2).
    b_j = TABLE_1.B / TABLE_1.J
    w_exact = -3.0 / TABLE_1.B * -math.expm1(-b_j * 10 * T_S)
    assert ecu.bench.plant.state.w_m == pytest.approx(w_exact, rel=1e-12)


def test_two_nodes_ignore_each_other() -> None:
    ecu1, _ = started(EcuConfig(node_id=1))
    ecu2, host2 = started(EcuConfig(node_id=2))
    shutdown2 = host2.control(Request.SHUTDOWN)
    for ecu in (ecu1, ecu2):
        ecu.on_frame(*shutdown2, 0.0)
        ecu.on_frame(*host2.load(1.0), 0.0)
    out1 = ecu1.tick(0.0)
    ecu2.on_frame(*host2.answer(), 0.0)
    host2.take(ecu2.tick(0.0))
    for fid, data in out1:  # node 1's own Feedback and Status, seen by node 2
        assert ecu2.on_frame(fid, data, 0.0) == []
    assert (ecu1.state, ecu1.tau_load) == (State.SWITCH_ON_DISABLED, 0.0)
    assert (ecu2.state, ecu2.tau_load) == (State.READY_TO_SWITCH_ON, 1.0)
    assert sum(ecu1.rejected.values()) == sum(ecu2.rejected.values()) == 0
    assert host2.feedback[-1].node == 2 and ecu2.k == 1 and ecu1.k == 0
