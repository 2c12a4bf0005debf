"""`drive sim`: the simulated ECU (motor, inverter, sensors, dynamometer) on a bus."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import can
import typer

from can_protocol.runner import run_realtime
from cli.busopts import Bitrate, Channel, DataBitrate, Fd, Interface, open_bus_or_fail
from cli.common import fail, motor_from_option, print_json, sample_period, stderr
from cli.run import sigterm_as_interrupt
from drive.params import rpm_to_rad_s
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode

LOCKSTEP_IDLE_S = 0.1
"""Lockstep: with no answer for this long the ECU advances anyway (WATCHDOG if powered)."""


def sim(
    lockstep: Annotated[
        bool,
        typer.Option(
            "--lockstep/--realtime",
            help="Advance on each answer (as fast as the host allows) or on the wall clock.",
        ),
    ] = True,
    rate: Annotated[float, typer.Option("--rate", help="Sampling rate, Hz.")] = 10_000.0,
    motor: Annotated[
        Path | None, typer.Option("--motor", help="The simulated motor's TRUE parameters (TOML).")
    ] = None,
    initial_speed: Annotated[
        float,
        typer.Option("--initial-speed", help="Speed the dynamometer holds until enabled, r/min."),
    ] = 0.0,
    node: Annotated[int, typer.Option("--node", help="Node id (1..15).")] = 1,
    duration: Annotated[
        float | None, typer.Option("--duration", help="Stop after S seconds of wall clock.")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Sensor-noise seed.")] = 0,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print a JSON summary on stdout when stopped.")
    ] = False,
    interface: Interface = None,
    channel: Channel = None,
    bitrate: Bitrate = None,
    fd: Fd = False,
    data_bitrate: DataBitrate = None,
) -> None:
    """Run the simulated ECU and dynamometer on a bus until stopped (Ctrl-C or --duration)."""
    mf = motor_from_option(motor)
    T_s = sample_period(rate)
    if not 1 <= node <= 15:
        fail(f"--node must lie in 1..15, got {node}")
    if duration is not None and not duration > 0:
        fail(f"--duration must be positive, got {duration}")
    bench = MotorBench(mf.motor, encoder=mf.encoder, seed=seed)
    bench.plant.state.w_m = rpm_to_rad_s(initial_speed)
    ecu = EcuNode(
        bench,
        EcuConfig(
            node_id=node,
            T_s=T_s,
            lockstep=lockstep,
            lockstep_timeout_s=LOCKSTEP_IDLE_S,
            hold_speed_while_disabled=True,
        ),
    )
    bus = open_bus_or_fail(interface, channel, bitrate, fd, data_bitrate)
    mode = "lockstep" if lockstep else f"real time at {rate:g} Hz"
    stderr.print(f"simulated ECU node {node} running ({mode}); Ctrl-C stops it")
    t_end = None if duration is None else time.monotonic() + duration
    error = None
    try:
        with sigterm_as_interrupt():
            run_realtime(
                bus,
                [ecu],
                LOCKSTEP_IDLE_S / 10 if lockstep else T_s,
                lambda: t_end is not None and time.monotonic() >= t_end,
                first_frames=ecu.start(time.monotonic()),
                tick_after_frame=lockstep,
            )
    except KeyboardInterrupt:
        stderr.print("stopped")
    except can.CanError as exc:
        error = f"CAN error: {exc}"
    finally:
        bus.shutdown()
    summary = {
        "periods": ecu.k,
        "state": ecu.state.name,
        "fault": ecu.fault.name,
        "missed_deadlines": ecu.missed_deadlines,
        "late_commands": ecu.late_commands,
        "rejected": ecu.rejected,
    }
    if json_out:
        print_json(summary)
    else:
        stderr.print(summary)
    if error is not None:
        fail(error)
