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

import can
import typer

from can_protocol.filters import host_ids
from cli import exitcodes
from cli.busopts import (
    NO_BUS,
    BusOptions,
    bus_error_line,
    check_budget_or_fail,
    open_bus_or_fail,
    spin_s_or_fail,
    with_bus_options,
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
from drive.runtime import BUS_ERRORS

SWITCH_INTERVAL_S = 1e-4
"""The interpreter's thread switch interval in ``drive dashboard``: a thread waiting for the GIL
asks the running one to drop it after this long (CPython's default is 5 ms, ten periods at
2 kHz). The loop thread, waiting while the server thread decodes a batch of frames, then waits
at most about this long (docs/dashboard.md, measured)."""

DEFAULT_RATE_HZ = 2000.0
"""The embedded drive's rate: the paced lockstep then needs a fifth of a core here, leaving
the rest to the page's server (at 10 kHz it needs about all of one, docs/dashboard.md)."""


@with_bus_options(realtime=True, spin_us=0.0)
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
    bus: BusOptions = NO_BUS,
) -> None:
    """Serve a live dashboard of the drive on 127.0.0.1 (the URL is printed on stdout)."""
    spin_s = spin_s_or_fail(0.0 if bus.spin_us is None else bus.spin_us)  # it serves a page too: 0
    controller_from_option(controller)
    mf = motor_from_option(motor)
    T_s = sample_period(rate)
    check_ranges_or_fail(port, node, telemetry_decimation, duration, peer_timeout)
    if speed_limit is None:
        speed_limit = mf.limits.speed_max_rpm if mf.limits is not None else 3000.0
    if not (math.isfinite(speed_limit) and speed_limit > 0):
        fail(f"--speed-limit must be positive, got {speed_limit}")
    remote = bus.given()
    config = bus.config_or_fail()
    if config.options and not remote:
        fail("--bus-kwargs are options of a bus: give it with -i/-c")
    if listen_only and not remote:
        fail("--listen-only listens to a bus: give it with -i/-c")
    ring = FrameRing()
    keepalive = KeepAlive()
    info: dict[str, Any] = {"rate": f"{rate:g} Hz", "node": node, "controller": controller}
    if not remote:
        drive = EmbeddedDrive(
            mf, controller, T_s, seed, ring, keepalive, speed_limit,
            telemetry_decimation=telemetry_decimation,
        )  # fmt: skip
        source = Source(ring, "simulated", drive.node, keepalive, node, drive.true_speed, info)
        serve_page(Dashboard(source), drive, port, duration, None)
        return
    check_budget_or_fail(config, rate, 4.0 * rate / telemetry_decimation)
    # Listening only, it reads the host's telemetry too: no filters.
    opened = open_bus_or_fail(config, None if listen_only else host_ids([node]))
    loop: BusDrive | ListenOnly
    if listen_only:
        loop = ListenOnly(opened, ring)
        source = Source(ring, "listen-only", None, keepalive, node, info=info, dropped=loop.dropped)
    else:
        hc = host_config(node, T_s, telemetry_decimation, peer_timeout)
        host = host_for(mf, controller, T_s, hc)
        loop = BusDrive(opened, host, ring, keepalive, speed_limit, controller, spin_s)
        source = Source(ring, "bus", loop.node, keepalive, node, info=info, dropped=loop.dropped)
    serve_page(Dashboard(source), loop, port, duration, opened)


def check_ranges_or_fail(
    port: int, node: int, telemetry_decimation: int, duration: float | None, peer_timeout: float
) -> None:
    """Exit 2 with one line for the first option out of its range."""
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


def serve_page(
    app: Dashboard,
    loop: EmbeddedDrive | BusDrive | ListenOnly,
    port: int,
    duration: float | None,
    bus: can.BusABC | None,
) -> None:
    """Serve the page while ``loop`` runs in its own thread, until Ctrl-C, SIGTERM (exit 130)
    or ``duration``; then stop the loop (which stops the drive) and shut ``bus`` (None: the
    embedded drive's own); exit 2 if the loop failed."""
    stop = threading.Event()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    if bus is not None:  # the embedded drive has no deadline on the wall clock: the OS balances it
        stderr.print(f"threads of this process: {pin_process()}")
    thread = threading.Thread(target=loop.run, args=(stop,), name="drive-loop", daemon=True)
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
        raise typer.Exit(exitcodes.INTERRUPTED)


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
