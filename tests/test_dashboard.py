"""`drive dashboard`: the host's command API, the keep-alive stop, the server's token, the
stream's decoding, and the command line. Back to back in lockstep on a virtual bus (no clock
but a test's own); the browser test is test_dashboard_browser.py."""

from __future__ import annotations

import re
import subprocess
import sys
import urllib.error
import urllib.request

import can
import pytest

from can_protocol import (
    Control,
    LoadCommand,
    Status,
    TelemetrySpeed,
    Transmitter,
    decode,
    encode,
)
from can_protocol.values import HostState, Request, State
from cli.web.live import (
    Command,
    CommandRefused,
    EmbeddedDrive,
    FrameRing,
    KeepAlive,
    SupervisedHost,
    idle_scenario,
    new_host,
    parse_command,
    peak_torque,
)
from cli.web.server import Dashboard, ServerThread, Source, Streamer
from drive.control import PRESETS, EncoderParams, MotorParams, Scheme
from drive.files import MotorFile
from drive.host import HostConfig
from drive.runtime import Lockstep, unique_virtual_channel
from sim_backend.experiments import BenchConfig, make_nodes

T_S = 5e-4  # 2 kHz, the dashboard's default: short runs
MF = MotorFile(MotorParams(), EncoderParams())


class Clock:
    """The keep-alive's clock, moved by the test."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Stack:
    """Host (with the dashboard's supervision), simulated ECU and dyno in lockstep, and a
    listener that decodes what went on the bus."""

    def __init__(self) -> None:
        bench = BenchConfig(T_s=T_S)
        hc = HostConfig(T_s=T_S, pre_roll_s=bench.pre_roll_s)
        nodes = make_nodes(idle_scenario(), PRESETS["improved"], MF.motor, bench, host_config=hc)
        self.ecu, self.dyno = nodes.ecu, nodes.dyno
        self.host = new_host(nodes.host, 1000.0)
        self.clock = Clock()
        self.keepalive = KeepAlive(1.0, self.clock)
        self.node = SupervisedHost(self.host, self.keepalive, self.dyno, peak_torque(MF, 20.0))
        ch = unique_virtual_channel("dash")
        self.buses = [
            can.Bus(interface="virtual", channel=ch, preserve_timestamps=True) for _ in range(2)
        ]
        self.frames: list[tuple[float, int, bytes]] = []
        self.sched = Lockstep(
            self.buses,
            [self.ecu, (self.node, self.dyno)],
            timestamp=lambda: self.ecu.t,
            monitor=lambda m: self.frames.append((m.timestamp, m.arbitration_id, bytes(m.data))),
            node_clock=lambda: self.ecu.t,
            pacer=self.ecu,
        )
        self.sched.start([self.ecu.start(0.0), self.dyno.start()])

    def run_for(self, seconds: float) -> None:
        end = self.ecu.t + seconds
        self.sched.run(lambda: self.ecu.t >= end)

    def run_until(self, cond: object, limit_s: float = 1.0) -> None:
        end = self.ecu.t + limit_s
        self.sched.run(lambda: cond() or self.ecu.t >= end)  # type: ignore[operator]
        assert cond(), f"not reached within {limit_s} s of ECU time"  # type: ignore[operator]

    def command(self, name: str, value: float | str | None = None) -> None:
        self.keepalive.beat()
        self.node.submit(Command(name, value))
        self.run_for(4 * T_S)  # a tick drains the queue; the request goes with a Feedback

    def decoded(self, kind: type) -> list:
        out = []
        for _, fid, data in self.frames:
            res = decode(fid, data)
            if isinstance(res, tuple) and isinstance(res.message, kind):
                out.append(res.message)
        return out

    def requests(self) -> list[str]:
        return [Request(m.request).name for m in self.decoded(Control)]

    def close(self) -> None:
        for b in self.buses:
            b.shutdown()


@pytest.fixture
def stack():
    s = Stack()
    yield s
    s.close()


def enabled(s: Stack) -> bool:
    return s.ecu.state is State.OPERATION_ENABLED and s.host.state is HostState.RUNNING


def test_starts_stopped_and_enables_with_the_handshake_requests(stack: Stack) -> None:
    stack.run_for(0.05)
    assert stack.host.state is HostState.STOPPED
    assert stack.ecu.state is State.SWITCH_ON_DISABLED
    assert stack.requests() == []  # nothing switched before the page asks
    stack.command("enable")
    stack.run_until(lambda: enabled(stack))
    assert stack.requests() == ["SHUTDOWN", "SWITCH_ON", "ENABLE_OPERATION"]


def test_setpoints_and_load_reach_the_bus_and_the_motor(stack: Stack) -> None:
    stack.command("enable")
    stack.run_until(lambda: enabled(stack))
    stack.command("speed", 200.0)
    stack.run_for(0.3)
    stack.keepalive.beat()
    stack.command("load", 3.0)
    stack.run_for(0.2)
    refs = [m.speed_ref_rpm for m in stack.decoded(TelemetrySpeed)]
    assert refs[-1] == pytest.approx(200.0)
    assert stack.decoded(LoadCommand)[-1].torque_load == pytest.approx(3.0)
    assert stack.ecu.tau_load == pytest.approx(3.0)
    # The plant follows the setpoint under load (ADRC rejects it).
    w_rpm = stack.ecu.bench.plant.state.w_m * 60 / (2 * 3.141592653589793)
    assert w_rpm == pytest.approx(200.0, abs=10.0)


def test_refusals_change_nothing(stack: Stack) -> None:
    stack.command("enable")
    stack.run_until(lambda: enabled(stack))
    for name, value, why in [
        ("speed", 5000.0, "beyond the limit"),
        ("speed", float("nan"), "finite"),
        ("load", 1e3, "load torque must lie within"),
        ("preset", "baseline", "only with the drive disabled"),
        ("preset", "nonsense", "unknown preset"),
        ("speed_kp", 1e6, "speed kp must lie in"),
        ("fault_reset", None, "no fault latched"),
    ]:
        stack.command(name, value)
        answer = stack.node.answers[-1]
        assert not answer.ok and why in answer.message, (name, answer)
    assert stack.node.stats.refused == 7
    assert enabled(stack)
    assert stack.host.controller.config.scheme is Scheme.IMPROVED
    stack.command("speed_kp", 100.0)  # live: ADRC's kp only scales the error
    assert stack.node.answers[-1].ok
    assert stack.host.controller.outer_loop.tuning.kp == 100.0


def test_preset_switch_while_disabled(stack: Stack) -> None:
    stack.command("enable")
    stack.run_until(lambda: enabled(stack))
    stack.command("disable")
    stack.run_until(lambda: stack.host.state is HostState.STOPPED)
    assert stack.requests()[-1] == "DISABLE_VOLTAGE"
    assert stack.ecu.state is State.SWITCH_ON_DISABLED
    stack.command("preset", "baseline")
    assert stack.node.answers[-1].ok
    assert stack.host.controller.config.scheme is Scheme.BASELINE
    stack.command("speed_kp", 50.0)
    assert "baseline has none" in stack.node.answers[-1].message
    stack.command("enable")
    stack.run_until(lambda: enabled(stack), limit_s=2.0)


def test_page_silence_quick_stops_an_enabled_drive(stack: Stack) -> None:
    stack.command("enable")
    stack.run_until(lambda: enabled(stack))
    stack.command("speed", 300.0)
    stack.run_for(0.2)
    stack.clock.now += 0.9  # within the timeout: still running
    stack.run_for(0.01)
    assert enabled(stack)
    assert "QUICK_STOP" not in stack.requests()
    stack.clock.now += 0.2  # 1.1 s without a keep-alive
    stack.run_until(lambda: stack.host.state is HostState.STOPPED)
    assert stack.requests()[-1] == "QUICK_STOP"
    states = [State(m.state) for m in stack.decoded(Status)]
    assert State.QUICK_STOP_ACTIVE in states
    assert stack.ecu.state is State.SWITCH_ON_DISABLED
    assert stack.node.stats.keepalive_stops == 1
    stack.run_for(0.05)  # stopped: no further stop requested
    assert stack.requests().count("QUICK_STOP") == 1


def test_fault_reset_after_a_fault(stack: Stack) -> None:
    stack.command("enable")
    stack.run_until(lambda: enabled(stack))
    stack.ecu.set_u_dc(300.0)  # below the undervoltage trip
    stack.run_until(lambda: stack.ecu.state is State.FAULT)
    stack.command("enable")
    assert "reset the fault first" in stack.node.answers[-1].message
    stack.ecu.set_u_dc(540.0)
    stack.command("fault_reset")
    stack.run_until(lambda: stack.host.state is HostState.STOPPED)
    assert stack.requests()[-1] == "FAULT_RESET"
    assert stack.ecu.state is State.SWITCH_ON_DISABLED
    assert "UNDERVOLTAGE" in stack.host.report.faults
    stack.command("enable")
    stack.run_until(lambda: enabled(stack))


@pytest.mark.parametrize(
    ("obj", "why"),
    [
        ([], "JSON object"),
        ({"cmd": "explode"}, "unknown command"),
        ({"cmd": "speed", "value": "fast"}, "not a number"),
        ({"cmd": "speed", "value": True}, "not a number"),
        ({"cmd": "preset", "value": 3}, "a name"),
    ],
)
def test_parse_command_refuses(obj: object, why: str) -> None:
    with pytest.raises(CommandRefused, match=why):
        parse_command(obj)


def test_parse_command() -> None:
    assert parse_command({"cmd": "speed", "value": "250", "id": 7}) == Command("speed", 250.0, 7)
    assert parse_command({"cmd": "enable", "value": 1}) == Command("enable", None, 0)


def test_streamer_decodes_and_counts_rejections() -> None:
    ring = FrameRing(capacity=8)
    tx = Transmitter(1)
    good = tx.encode(TelemetrySpeed(123.4, 150.0, 0.0))
    bad = bytearray(tx.encode(TelemetrySpeed(1.0, 1.0, 0.0))[1])
    bad[3] ^= 0x10  # one flipped bit: the CRC catches it
    ring.push(0.0, *good)
    ring.push(0.001, good[0], bytes(bad))
    ring.push(0.002, *tx.encode(Status(State.OPERATION_ENABLED, 0, 540.0, 3)))
    src = Source(ring, "listen-only", None, KeepAlive())
    msg = Streamer(src).collect()
    assert msg["series"]["TelemetrySpeed.speed_rpm"] == [[0.0, 123.4]]
    assert msg["bus"]["rejected"]["crc"] == 1
    assert msg["ecu_state"] == "OPERATION_ENABLED"
    assert msg["bus"]["missed_deadlines"] == 3
    for i in range(20):
        ring.push(0.01 + i, *encode(LoadCommand(1.0)))
    assert ring.dropped == 12  # capacity 8: the oldest 12 were dropped, and counted


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str]]:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, dict(r.headers)
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers)


def test_token_is_required_and_loopback_only() -> None:
    src = Source(FrameRing(), "listen-only", None, KeepAlive())
    app = Dashboard(src)
    with ServerThread(app) as server:
        url = server.url
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/\?token=[\w-]{32}", url)
        base = url.split("?")[0]
        assert _get(base)[0] == 401
        assert _get(base + "?token=wrong")[0] == 401
        assert _get(base + "ws")[0] == 401
        assert _get(base + "api/state")[0] == 401
        status, headers = _get(url)
        assert status == 200
        assert "HttpOnly" in headers["Set-Cookie"] and "SameSite=Strict" in headers["Set-Cookie"]
        assert _get(base + "static/app.js", {"Cookie": f"dashboard_token={app.token}"})[0] == 200
        assert _get(base + "api/state", {"X-Dashboard-Token": app.token})[0] == 200
        # Another name for this address (DNS rebinding) and another site's page: refused.
        assert _get(url, {"Host": "evil.example:80"})[0] == 403
        assert _get(url, {"Origin": "http://evil.example"})[0] == 403
        assert _get(base + "static/../live.py?token=" + app.token)[0] == 404


def test_command_line_prints_one_url_line() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "cli.main", "dashboard", "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 1
    assert re.fullmatch(r"dashboard: http://127\.0\.0\.1:\d+/\?token=[\w-]{32}", lines[0])


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (["--listen-only"], "--listen-only listens to a bus"),
        (["--port", "70000"], "--port must lie in"),
        (["--controller", "fast"], "unknown controller"),
        (["--speed-limit", "-5"], "--speed-limit must be positive"),
    ],
)
def test_command_line_refuses(args: list[str], why: str) -> None:
    from typer.testing import CliRunner

    from cli.main import app

    res = CliRunner().invoke(app, ["dashboard", *args])
    assert res.exit_code == 2
    assert why in res.output


def _wait_for(cond: object, limit_s: float = 20.0) -> bool:
    """Poll ``cond`` until true or ``limit_s`` of wall clock (a bound, not a measurement)."""
    import time

    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.01)
    return bool(cond())  # type: ignore[operator]


def test_bus_host_and_listen_only_on_a_bus() -> None:
    """``drive dashboard -i ...`` and ``--listen-only``: the host against a lockstep ECU served
    by the real-time runner in a thread (as ``drive sim --lockstep`` serves it), a listener
    beside them that must send nothing."""
    import threading

    from cli.web.live import BusDrive, ListenOnly, host_for
    from drive.runtime import run_realtime
    from sim_backend.bench import MotorBench
    from sim_backend.ecu import EcuConfig, EcuNode

    ch = unique_virtual_channel("dash-bus")
    ecu_bus, host_bus, listen_bus, spy = (can.Bus(interface="virtual", channel=ch) for _ in "1234")
    ecu = EcuNode(MotorBench(MF.motor, seed=0), EcuConfig(T_s=T_S, lockstep=True))
    keepalive = KeepAlive(30.0)
    drive = BusDrive(
        host_bus,
        host_for(MF, "improved", T_S, HostConfig(T_s=T_S, feedback_timeout_s=5.0)),
        FrameRing(),
        keepalive,
        1000.0,
        "improved",
    )
    listen_ring = FrameRing()
    listener = ListenOnly(listen_bus, listen_ring)
    stop, stop_ecu, stop_listen = threading.Event(), threading.Event(), threading.Event()

    def serve_ecu() -> None:
        first = ecu.start(0.0)
        run_realtime(
            ecu_bus, [ecu], 0.01, stop_ecu.is_set, first_frames=first, tick_after_frame=True
        )

    threads = [
        threading.Thread(target=drive.run, args=(stop,), daemon=True),
        threading.Thread(target=serve_ecu, daemon=True),
        threading.Thread(target=listener.run, args=(stop_listen,), daemon=True),
    ]
    try:
        for t in threads:
            t.start()
        keepalive.beat()
        drive.node.submit(Command("enable"))
        assert _wait_for(lambda: ecu.state is State.OPERATION_ENABLED)
        drive.node.submit(Command("load", 1.0))
        assert _wait_for(lambda: len(drive.node.answers) >= 2)
        assert "dynamometer" in drive.node.answers[-1].message  # no bench on a real bus
        stop.set()  # the dashboard stops: DISABLE_VOLTAGE, then SWITCH_ON_DISABLED
        threads[0].join(10.0)
        assert ecu.state is State.SWITCH_ON_DISABLED
        stop_ecu.set()
        threads[1].join(10.0)
        sent = []
        while (m := spy.recv(0.0)) is not None:
            sent.append(m)
        # The listener heard every frame and said nothing: all are the ECU's or the host's.
        assert _wait_for(lambda: listen_ring.pushed == len(sent))
    finally:
        for e in (stop, stop_ecu, stop_listen):
            e.set()
        for t in threads:
            t.join(10.0)
        for b in (ecu_bus, host_bus, listen_bus, spy):
            b.shutdown()
    requests = [
        Request(r.message.request).name
        for m in sent
        if isinstance(r := decode(m.arbitration_id, bytes(m.data)), tuple)
        and isinstance(r.message, Control)
    ]
    assert requests == ["SHUTDOWN", "SWITCH_ON", "ENABLE_OPERATION", "DISABLE_VOLTAGE"]
    # The host's ring holds each of its own frames once (and the ECU's until it stopped).
    # Feedback, Status, FreshnessSync, Identity, Limits, Encoder and Diagnostics of node 1
    ecu_ids = {0x11, 0x41, 0x61, 0x601, 0x611, 0x621, 0x631}
    ring_own = [(fid, data) for _, fid, data in drive.ring.drain() if fid not in ecu_ids]
    bus_own = [(m.arbitration_id, bytes(m.data)) for m in sent if m.arbitration_id not in ecu_ids]
    assert ring_own == bus_own
    src = Source(listen_ring, "listen-only", None, KeepAlive())
    answer = Dashboard(src).submit({"cmd": "enable", "id": 3})
    assert answer is not None and not answer["ok"] and "listen-only" in answer["message"]


def test_answers_are_kept_for_a_page_that_connects_later(stack: Stack) -> None:
    src = Source(FrameRing(), "simulated", stack.node, stack.keepalive)
    app = Dashboard(src)
    refused = app.submit({"cmd": "speed", "value": "fast", "id": 7})
    assert refused is not None and not refused["ok"]
    stack.node.submit(Command("speed", 250.0, 8))
    stack.run_for(4 * T_S)
    sent = app._answers()  # what the stream sends the pages open now
    assert [a["id"] for a in sent] == [8]
    # A page that (re)loads gets them all in its hello, oldest first.
    assert [(a["id"], a["ok"]) for a in app.hello()["answers"]] == [(7, False), (8, True)]
    # The speed box of that page shows the reference in force.
    assert app.streamer.status()["host"]["speed_ref_rpm"] == 250.0


def test_hello_gives_each_signal_its_dbc_unit() -> None:
    units = Dashboard(Source(FrameRing(), "listen-only", None, KeepAlive())).hello()["units"]
    assert units["Status.u_dc"] == "V"
    assert units["Feedback.i_a"] == units["Feedback.i_b"] == "A"
    assert units["Feedback.encoder_count"] == ""  # counts: a plot of its own on the page
    assert units["TelemetrySpeed.f_hat"] != units["TelemetryObserver.tau_load_hat"] == "N m"


def test_embedded_drive_gives_up_time_beyond_its_lag_bound() -> None:
    """A machine that stalls the loop: the drive catches up at most MAX_LAG_S, gives the
    rest up (slipped), and says how fast it really ran (speed)."""
    import threading

    wall = [0.0]

    def clock() -> float:
        wall[0] += 0.003  # one reading a 2 ms slice: the machine runs the drive at 2/3
        return wall[0]

    ring = FrameRing()
    drive = EmbeddedDrive(MF, "improved", 1.0 / 2000.0, 0, ring, KeepAlive(), 1000.0)
    stop = threading.Event()
    slices = [0]
    original = drive._sample

    def sample() -> None:
        original()
        slices[0] += 1
        if slices[0] == 3000:
            stop.set()
        elif slices[0] == 1000:
            wall[0] += 5.0  # a stall of 5 s

    drive._sample = sample  # type: ignore[method-assign]
    drive.run(stop, clock=clock)
    stats = drive.node.stats.to_dict()
    assert stats["lag_p99_ms"] <= 1e3 * (EmbeddedDrive.MAX_LAG_S + 0.003)
    assert stats["slipped_s"] >= 5.0
    assert stats["speed"] == pytest.approx(2 / 3, rel=0.02)
