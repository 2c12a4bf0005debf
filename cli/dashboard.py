"""`drive dashboard`: a live view of a drive and hands on it, as a web page on 127.0.0.1.

Without a bus it starts the embedded simulated drive (host, simulated ECU and dynamometer on a
virtual bus, paced to the wall clock); with ``-i``/``-c`` (or python-can's configuration) it is
the host of the drive on that bus, in real time, or with ``--listen-only`` a listener that
sends nothing. The URL, with its access token, is the one line on stdout.
"""

from __future__ import annotations

import asyncio
import math
import signal
import sys
import threading
from contextlib import suppress
from pathlib import Path
from typing import Annotated, Any

import typer

from cli.busopts import (
    Bitrate,
    BusKwargs,
    Channel,
    DataBitrate,
    Fd,
    Interface,
    SpinUs,
    bus_given,
    bus_kwargs_or_fail,
    check_budget_or_fail,
    open_bus_or_fail,
    spin_s_or_fail,
)
from cli.common import (
    WALL_DURATION,
    NodeOpt,
    PeerTimeoutOpt,
    SeedOpt,
    controller_from_option,
    fail,
    host_config,
    in_range_or_fail,
    motor_from_option,
    sample_period,
    stderr,
)
from cli.run import BUS_ERRORS, bus_error_line
from cli.web.live import (
    BusDrive,
    EmbeddedDrive,
    FrameRing,
    KeepAlive,
    ListenOnly,
    host_for,
    pin_process,
)
from cli.web.server import Dashboard, Source

SWITCH_INTERVAL_S = 1e-4
"""The interpreter's thread switch interval in ``drive dashboard``: a thread waiting for the GIL
asks the running one to drop it after this long (CPython's default is 5 ms, ten periods at
2 kHz). The loop thread, waiting while the server thread decodes a batch of frames, then waits
at most about this long (docs/dashboard.md, measured)."""

DEFAULT_RATE_HZ = 2000.0
"""The embedded drive's rate: the paced lockstep then needs a fifth of a core here, leaving
the rest to the page's server (at 10 kHz it needs about all of one, docs/dashboard.md)."""


def dashboard(
    port: Annotated[int, typer.Option("--port", help="TCP port on 127.0.0.1 (0: a free one).")] = 0,
    listen_only: Annotated[
        bool, typer.Option("--listen-only", help="On a bus: only listen, send no frame.")
    ] = False,
    controller: Annotated[
        str, typer.Option("--controller", help="Preset at start: baseline, improved, ...")
    ] = "improved",
    rate: Annotated[
        float, typer.Option("--rate", help="Control rate, Hz (a bus: the ECU's rate).")
    ] = DEFAULT_RATE_HZ,
    motor: Annotated[Path | None, typer.Option("--motor", help="Motor file (TOML).")] = None,
    speed_limit: Annotated[
        float | None,
        typer.Option(
            "--speed-limit",
            help="Largest speed setpoint, r/min (default: the motor file's speed_max_rpm, "
            "else 3000).",
        ),
    ] = None,
    node: NodeOpt = 1,
    seed: SeedOpt = 0,
    telemetry_decimation: Annotated[
        int, typer.Option("--telemetry-decimation", help="Telemetry every N periods (1..).")
    ] = 10,
    peer_timeout: PeerTimeoutOpt = 0.05,
    duration: Annotated[
        float | None, typer.Option("--duration", help="Stop after S seconds (default: Ctrl-C).")
    ] = None,
    interface: Interface = None,
    channel: Channel = None,
    bitrate: Bitrate = None,
    fd: Fd = False,
    data_bitrate: DataBitrate = None,
    bus_kwargs: BusKwargs = None,
    spin_us: SpinUs = 0.0,
) -> None:
    """Serve a live dashboard of the drive on 127.0.0.1 (the URL is printed on stdout)."""
    spin_s = spin_s_or_fail(0.0 if spin_us is None else spin_us)  # it serves a page too: 0
    controller_from_option(controller)
    mf = motor_from_option(motor)
    T_s = sample_period(rate)
    if not 0 <= port <= 65535:
        fail(f"--port must lie in 0..65535, got {port}")
    if not 1 <= node <= 15:
        fail(f"--node must lie in 1..15, got {node}")
    if telemetry_decimation < 1:
        fail(f"--telemetry-decimation must be >= 1, got {telemetry_decimation}")
    if duration is not None:
        in_range_or_fail("--duration", duration, WALL_DURATION)
    if not peer_timeout > 0:
        fail(f"--peer-timeout must be positive, got {peer_timeout}")
    if speed_limit is None:
        speed_limit = mf.limits.speed_max_rpm if mf.limits is not None else 3000.0
    if not (math.isfinite(speed_limit) and speed_limit > 0):
        fail(f"--speed-limit must be positive, got {speed_limit}")
    remote = bus_given(interface, channel)
    options = bus_kwargs_or_fail(bus_kwargs)
    if options and not remote:
        fail("--bus-kwargs are options of a bus: give it with -i/-c")
    if listen_only and not remote:
        fail("--listen-only listens to a bus: give it with -i/-c")
    ring = FrameRing()
    keepalive = KeepAlive()
    info: dict[str, Any] = {"rate": f"{rate:g} Hz", "node": node, "controller": controller}
    loop: EmbeddedDrive | BusDrive | ListenOnly
    if not remote:
        loop = EmbeddedDrive(
            mf, controller, T_s, seed, ring, keepalive, speed_limit,
            telemetry_decimation=telemetry_decimation,
        )  # fmt: skip
        source = Source(ring, "simulated", loop.node, keepalive, node, loop.true_speed, info)
        bus = None
    else:
        fps = 4.0 * rate / telemetry_decimation
        check_budget_or_fail(interface, channel, bitrate, fd, data_bitrate, rate, fps, options)
        bus = open_bus_or_fail(interface, channel, bitrate, fd, data_bitrate, options)
        if listen_only:
            loop = ListenOnly(bus, ring)
            source = Source(
                ring, "listen-only", None, keepalive, node, info=info, dropped=loop.dropped
            )
        else:
            hc = host_config(node, T_s, telemetry_decimation, peer_timeout)
            host = host_for(mf, controller, T_s, hc)
            loop = BusDrive(bus, host, ring, keepalive, speed_limit, controller, spin_s)
            source = Source(
                ring, "bus", loop.node, keepalive, node, info=info, dropped=loop.dropped
            )
    stop = threading.Event()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    if remote:  # the embedded drive has no deadline on the wall clock: the OS balances it
        stderr.print(f"threads of this process: {pin_process()}")
    thread = threading.Thread(target=loop.run, args=(stop,), name="drive-loop", daemon=True)
    app = Dashboard(source)
    interrupted = False
    try:
        interrupted = asyncio.run(_serve(app, port, thread, duration))
    except KeyboardInterrupt:  # before the signal handlers were in place
        interrupted = True
    except OSError as exc:
        if thread.is_alive():
            raise
        fail(f"cannot serve on 127.0.0.1:{port} ({exc.strerror or exc})")
    finally:
        stop.set()
        if thread.is_alive():
            thread.join(5.0)
        if bus is not None:
            with suppress(*BUS_ERRORS):
                bus.shutdown()
    if loop.error is not None:
        if isinstance(loop.error, BUS_ERRORS):
            fail(f"{bus_error_line(loop.error)}; stopped, DISABLE_VOLTAGE requested")
        fail(f"the drive's loop failed ({type(loop.error).__name__}: {loop.error})")
    if interrupted:
        raise typer.Exit(130)


async def _serve(
    app: Dashboard, port: int, thread: threading.Thread, duration: float | None
) -> bool:
    """Serve until Ctrl-C or SIGTERM (returns True), ``duration`` or the loop's end."""
    url = await app.start(port)
    loop = asyncio.get_running_loop()
    signalled = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, signalled.set)
    thread.start()
    print(f"dashboard: {url}", flush=True)
    stderr.print(f"serving {app.source.mode} drive on 127.0.0.1:{app.port}; Ctrl-C stops it")
    end = math.inf if duration is None else loop.time() + duration
    try:
        while thread.is_alive() and not signalled.is_set() and loop.time() < end:
            with suppress(asyncio.TimeoutError):
                await asyncio.wait_for(signalled.wait(), 0.1)
    finally:
        await app.stop()
    if signalled.is_set():
        stderr.print("interrupted: stopping the drive")
    return signalled.is_set()
