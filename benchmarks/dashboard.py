"""What a page costs the control loop: `drive dashboard` with and without a page attached.

Real time on a bus (the ECU here times every round trip; ``drive run``, then the dashboard
without and with a headless Chromium page, as the host in another process) and embedded (the
paced lockstep's lag behind the wall clock). The method and the figures: docs/dashboard.md
("Measured").

    .venv/bin/python benchmarks/dashboard.py --json
    .venv/bin/python benchmarks/dashboard.py --periods 4000 --seconds 5 --no-baseline
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drive.runtime import BusConfig, open_bus, realtime_process, run_realtime  # noqa: E402
from sim_backend.experiments.perf import measuring_ecu, percentile  # noqa: E402
from sim_backend.timing import TimedEcu  # noqa: E402

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1400,1400",
)


def _api(url: str, path: str, obj: dict[str, Any] | None = None) -> Any:
    base, token = url.split("/?token=")
    data = None if obj is None else json.dumps(obj).encode()
    req = urllib.request.Request(
        base + path,
        data=data,
        headers={"X-Dashboard-Token": token, "Content-Type": "application/json"},
    )
    with urllib.request.urlopen(req, timeout=10) as r:
        return json.loads(r.read())


def client(url: str, page: bool, seconds: float, speed_rpm: float) -> None:
    """The attached side: enable, hold a speed, keep alive (or let the page do it)."""
    driver = None
    if page:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        opts = webdriver.ChromeOptions()
        opts.binary_location = "/usr/bin/chromium"
        for flag in (*CHROMIUM_FLAGS, f"--user-data-dir={tempfile.mkdtemp()}"):
            opts.add_argument(flag)
        driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
        driver.get(url)
    _api(url, "/api/command", {"cmd": "enable"})
    _api(url, "/api/command", {"cmd": "speed", "value": speed_rpm})
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            _api(url, "/api/keepalive", {})
            time.sleep(0.25)
    finally:
        if driver is not None:
            driver.quit()


def _start_dashboard(args: list[str], env: dict[str, str]) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "dashboard", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
        cwd=ROOT,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline().split()
    if len(line) != 2:
        proc.kill()
        raise RuntimeError("drive dashboard did not start")
    return proc, line[1]


def _start_client(url: str, page: bool, seconds: float, speed_rpm: float) -> subprocess.Popen[str]:
    argv = [sys.executable, __file__, "--client", url, "--seconds", f"{seconds:g}"]
    argv += ["--speed", f"{speed_rpm:g}"] + (["--page"] if page else [])
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, text=True)


def private_group() -> tuple[str, dict[str, str]]:
    """An interface-local group and a private UDP port (python-can's ``CAN_CONFIG``)."""
    rnd = random.Random()
    group = f"ff11::7079:{os.getpid() & 0xFFFF:x}:{rnd.getrandbits(16):x}"
    env = {**os.environ, "CAN_CONFIG": json.dumps({"port": rnd.randint(40000, 59999)})}
    return group, env


HOSTS = ("drive run", "dashboard", "dashboard + page")
"""The three hosts compared: no dashboard at all, a dashboard with no page, with a page."""


def realtime_with_host(
    host_kind: str, rate_hz: float, periods: int, speed_rpm: float = 300.0
) -> dict[str, Any]:
    """The ECU here, ``drive run`` or ``drive dashboard`` as its host; latency and missed
    deadlines."""
    group, env = private_group()
    os.environ["CAN_CONFIG"] = env["CAN_CONFIG"]
    T_s = 1.0 / rate_hz
    ecu = measuring_ecu(T_s, speed_rpm, ride_through_limits=True)
    timed = TimedEcu(ecu)
    bus = open_bus(BusConfig("udp_multicast", group))
    seconds = periods * T_s + 10.0
    common = ["-i", "udp_multicast", "-c", group, "--rate", f"{rate_hz:g}", "--spin-us", "1000"]
    # Ride through stalls, as the ECU here does: the benchmark measures the loop.
    common += ["--peer-timeout", "10"]
    url = None
    if host_kind == "drive run":
        argv = [sys.executable, "-m", "cli.main", "run", *common, "--speed", f"{speed_rpm:g}"]
        argv += ["--duration", f"{seconds:g}"]
        host = subprocess.Popen(
            argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, text=True
        )
        attached = host
    else:
        host, url = _start_dashboard(common, env)
        attached = _start_client(url, host_kind.endswith("page"), seconds, speed_rpm)
    measured_from = None
    try:
        with realtime_process(fifo_priority=10) as setup:

            def stop() -> bool:
                nonlocal measured_from
                timed.measuring = ecu.power_stage_on
                if timed.measuring and measured_from is None:
                    measured_from = ecu.missed_deadlines
                return len(timed.latencies_us) >= periods or attached.poll() is not None

            t_0 = time.monotonic()
            run_realtime(
                bus,
                [timed],
                T_s,
                stop,
                first_frames=timed.note(ecu.start(t_0), t_0),
                start=t_0,
                spin_s=150e-6,
                await_s=150e-6,
                rx_timestamps=True,
            )
        state = _api(url, "/api/state") if url is not None else None
    finally:
        bus.shutdown()
        for p in (attached, host):
            p.terminate()
        for p in (attached, host):
            p.wait(30)
    lat = sorted(timed.latencies_us)
    return {
        "host": host_kind,
        "rate_hz": rate_hz,
        "periods": len(lat),
        "missed_deadlines": ecu.missed_deadlines - (measured_from or 0),
        "late_commands": ecu.late_commands,
        "latency_p50_us": percentile(lat, 0.5),
        "latency_p99_us": percentile(lat, 0.99),
        "latency_max_us": percentile(lat, 1.0),
        "ecu_setup": setup,
        "ecu_state": ecu.state.name,
        "ecu_fault": ecu.fault.name,
        **(
            {}
            if state is None
            else {
                "host_state": state["host"]["host_state"],
                "host_faults": state["host"]["faults"],
                "ring_dropped": state["bus"]["ring_dropped"],
            }
        ),
    }


def embedded(page: bool, seconds: float) -> dict[str, Any]:
    """``drive dashboard`` with its simulated drive: how well it keeps to the wall clock."""
    proc, url = _start_dashboard([], dict(os.environ))
    attached = _start_client(url, page, seconds, 300.0)
    try:
        attached.wait(seconds + 60)
        loop = _api(url, "/api/state")["host"]["loop"]
    finally:
        proc.terminate()
        proc.wait(30)
    return {"page": page, "seconds": seconds, **loop}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=20_000, help="Round trips timed per run.")
    ap.add_argument("--rate", type=float, default=2000.0, help="Control rate, Hz.")
    ap.add_argument("--seconds", type=float, default=10.0, help="Embedded runs, s.")
    ap.add_argument(
        "--no-baseline", action="store_true", help="Skip the same run with `drive run` as host."
    )
    ap.add_argument("--json", action="store_true", help="One JSON object on stdout.")
    ap.add_argument("--client", help=argparse.SUPPRESS)
    ap.add_argument("--page", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--speed", type=float, default=300.0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        client(args.client, args.page, args.seconds, args.speed)
        return
    out: dict[str, Any] = {"load_average_at_start": os.getloadavg(), "realtime": []}
    out["embedded"] = []
    for kind in HOSTS[1:] if args.no_baseline else HOSTS:
        r = realtime_with_host(kind, args.rate, args.periods)
        out["realtime"].append(r)
        print(f"real time, {kind}: {r}", file=sys.stderr)
    for page in (False, True):
        e = embedded(page, args.seconds)
        out["embedded"].append(e)
        print(f"embedded, page={page}: {e}", file=sys.stderr)
    if args.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
