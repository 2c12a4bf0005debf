"""What SecOC costs: per authenticated frame on each end, and per run (a benchmark, not a test).

Per frame: E2E alone, SecOC's ``protect``, ``verify`` of a genuine and of a replayed frame. Per
run: the embedded load step with and without a key. On the bus: the bits per second SecOC adds.
The figures: docs/protocol.md ("Authenticated commands (SecOC)").

    .venv/bin/python benchmarks/secoc.py --json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from can_protocol import Control, Request, Transmitter
from can_protocol.budget import BusTraffic, bus_load_percent
from can_protocol.secoc import SecOC
from drive.control import PRESETS, TABLE_1
from sim_backend.experiments import PAPER_SCENARIOS, run_lockstep

KEY = bytes(range(16))


def per_frame_us(make: Callable[[], Callable[[int], object]], frames: int, repeat: int) -> float:
    """Median over ``repeat`` batches (each with a fresh ``make()``) of the time per call, us."""
    times = []
    for _ in range(repeat):
        fn = make()
        t0 = time.perf_counter()
        for i in range(frames):
            fn(i)
        times.append((time.perf_counter() - t0) / frames * 1e6)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    n = args.frames

    tx = Transmitter(1)
    message = Control(Request.ENABLE_OPERATION)
    encode_us = per_frame_us(lambda: lambda i: tx.encode(message), n, args.repeat)
    plain = [tx.encode(message) for _ in range(n)]

    def protector() -> Callable[[int], object]:
        sender = SecOC(KEY)
        return lambda i: sender.protect(*plain[i])

    protect_us = per_frame_us(protector, n, args.repeat)
    sender = SecOC(KEY)
    genuine = [(fid, sender.protect(fid, data)) for fid, data in plain]

    def verifier() -> Callable[[int], object]:
        receiver = SecOC(KEY)
        return lambda i: receiver.verify(*genuine[i])

    def replayed() -> Callable[[int], object]:
        receiver = SecOC(KEY)
        receiver.verify(*genuine[-1])  # everything before it is now a replay
        return lambda i: receiver.verify(*genuine[i])

    verify_us = per_frame_us(verifier, n, args.repeat)
    replay_us = per_frame_us(replayed, n // 4, args.repeat)

    scenario = replace(PAPER_SCENARIOS["load_step"], duration=0.3)
    runs: dict[str, float] = {}
    for name, key in (("plain", None), ("secoc", KEY)):
        rates = []
        for _ in range(3):
            t0 = time.perf_counter()
            res = run_lockstep(scenario, PRESETS["improved"], TABLE_1, key=key)
            rates.append(res.periods / (time.perf_counter() - t0))
        runs[name] = statistics.median(rates)

    bus_plain = BusTraffic(2000.0, 1_000_000, telemetry_frames_per_s=0.0)
    bus_secoc = replace(bus_plain, authenticated=True)
    result = {
        "encode_control_us": round(encode_us, 3),
        "protect_us": round(protect_us, 3),
        "verify_us": round(verify_us, 3),
        "verify_replayed_us": round(replay_us, 3),
        "lockstep_periods_per_s": {k: round(v) for k, v in runs.items()},
        "bus_load_percent_2khz_classic_1mbit": {
            "plain": round(bus_load_percent(bus_plain), 2),
            "secoc": round(bus_load_percent(bus_secoc), 2),
        },
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for k, v in result.items():
            print(f"{k:>38}: {v}")


if __name__ == "__main__":
    main()
