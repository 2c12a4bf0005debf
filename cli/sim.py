"""`drive sim`: the simulated ECU (motor, inverter, sensors, dynamometer) on a bus.

With ``--inject`` the ECU's traffic (both directions) and its encoder are subject to the
faults of ``docs/faults.md``, timed by the wall clock from the start (``stall_after_s``) or,
with ``--lockstep``, by the ECU's own time.
"""

from __future__ import annotations

import time
from contextlib import suppress
from pathlib import Path
from typing import Annotated

import can
import typer

from can_protocol.secoc import SecOC
from cli import exitcodes
from cli.busopts import (
    Bitrate,
    BusKwargs,
    Channel,
    DataBitrate,
    Fd,
    Interface,
    KeyFile,
    SpinUs,
    bus_kwargs_or_fail,
    check_budget_or_fail,
    key_or_fail,
    open_bus_or_fail,
    spin_s_or_fail,
)
from cli.common import (
    NODE,
    SEED,
    WALL_DURATION,
    fail,
    in_range_or_fail,
    motor_from_option,
    print_json,
    sample_period,
    stderr,
    summary_lines,
)
from cli.run import (
    BUS_ERRORS,
    Background,
    Inject,
    background_from_option,
    bus_error_line,
    injection_from_option,
    sigterm_as_interrupt,
)
from drive.inputs import Range
from drive.params import rpm_to_rad_s
from drive.runtime.realtime import realtime_process
from drive.runtime.runner import Segment, run_realtime, to_message
from sim_backend.bench import MotorBench
from sim_backend.ecu import LOCKSTEP_TIMEOUT_S, EcuConfig, EcuNode, InjectedEcu
from sim_backend.scenarios import SPEED_RPM

LOCKSTEP_TIMEOUT = Range(0.0, 60.0, "s", open_lo=True)
"""``--lockstep-timeout``."""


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
    free_shaft: Annotated[
        bool,
        typer.Option(
            "--free-shaft",
            help="No dynamometer: with the power stage off the rotor coasts under its own"
            " friction instead of being held at its speed (drive commission's coast-down).",
        ),
    ] = False,
    node: Annotated[int, typer.Option("--node", help="Node id (1..15).")] = 1,
    duration: Annotated[
        float | None, typer.Option("--duration", help="Stop after S seconds of wall clock.")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Sensor-noise seed.")] = 0,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print a JSON summary on stdout when stopped.")
    ] = False,
    lockstep_timeout: Annotated[
        float,
        typer.Option(
            "--lockstep-timeout",
            help="Lockstep: advance anyway after this long without an answer, s (WATCHDOG"
            " if powered). Raise it on a loaded machine, where a process can stall 0.1 s.",
        ),
    ] = LOCKSTEP_TIMEOUT_S,
    inject: Inject = None,
    background: Background = None,
    key_file: KeyFile = None,
    interface: Interface = None,
    channel: Channel = None,
    bitrate: Bitrate = None,
    fd: Fd = False,
    data_bitrate: DataBitrate = None,
    bus_kwargs: BusKwargs = None,
    spin_us: SpinUs = 0.0,
) -> None:
    """Run the simulated ECU and dynamometer on a bus until stopped (Ctrl-C or --duration)."""
    spec = injection_from_option(inject)
    spin_s = spin_s_or_fail(spin_us)
    mf = motor_from_option(motor)
    T_s = sample_period(rate)
    in_range_or_fail("--node", node, NODE)
    in_range_or_fail("--initial-speed", initial_speed, SPEED_RPM)
    in_range_or_fail("--seed", seed, SEED)
    if duration is not None:
        in_range_or_fail("--duration", duration, WALL_DURATION)
    in_range_or_fail("--lockstep-timeout", lockstep_timeout, LOCKSTEP_TIMEOUT)
    options = bus_kwargs_or_fail(bus_kwargs)
    key = key_or_fail(key_file)
    others = background_from_option(background, seed, node, bitrate)
    # The per-period frames (and the background) must fit whatever the host adds; refused
    # before the bus opens.
    check_budget_or_fail(
        interface,
        channel,
        bitrate,
        fd,
        data_bitrate,
        rate,
        0.0,
        options,
        background or 0.0,
        authenticated=key is not None,
    )
    bench = MotorBench(mf.motor, inverter=mf.inverter, encoder=mf.encoder, seed=seed)
    bench.plant.state.w_m = rpm_to_rad_s(initial_speed)
    ecu_config = EcuConfig.sized_for(
        mf.inverter,
        mf.limits,
        node_id=node,
        T_s=T_s,
        lockstep=lockstep,
        lockstep_timeout_s=lockstep_timeout,
        hold_speed_while_disabled=not free_shaft,
    )
    try:
        ecu = EcuNode(bench, ecu_config, None if key is None else SecOC(key))
    except ValueError as exc:  # e.g. a rate so low that the encoder check is ambiguous
        fail(f"--rate {rate:g} Hz: {exc}")
    node_ = InjectedEcu(ecu, spec) if spec.active else ecu
    # The ECU hears the other devices it shares the bus with, as on a real bus.
    served = node_ if others is None else Segment([node_, others])
    bus = open_bus_or_fail(interface, channel, bitrate, fd, data_bitrate, options)
    mode = "lockstep" if lockstep else f"real time at {rate:g} Hz"
    stderr.print(f"simulated ECU node {node} running ({mode}); Ctrl-C stops it")
    t_end = None if duration is None else time.monotonic() + duration
    error = None
    stopped = False
    try:
        with sigterm_as_interrupt(), realtime_process(fifo_priority=None if lockstep else 10):
            t_0 = time.monotonic()
            try:
                run_realtime(
                    bus,
                    [served],
                    LOCKSTEP_TIMEOUT_S / 10 if lockstep else T_s,
                    lambda: (
                        ecu.mixed_configuration is not None
                        or (t_end is not None and time.monotonic() >= t_end)
                    ),
                    first_frames=node_.start(t_0),
                    start=t_0,
                    tick_after_frame=lockstep,
                    spin_s=spin_s,
                    await_s=spin_s,
                    rx_timestamps=not lockstep,
                )
            finally:
                # Every way out (the end, Ctrl-C, SIGTERM, a failing bus): the power stage off,
                # and the last Status on the bus says so (past any fault injection).
                power_off(bus, ecu)
    except KeyboardInterrupt:
        stderr.print("stopped")
        stopped = True
    except BUS_ERRORS as exc:
        error = bus_error_line(exc)
    finally:
        with suppress(*BUS_ERRORS):  # a failed bus may fail to close as well
            bus.shutdown()
    ended = "fault" if ecu.fault.name != "NONE" else "completed"
    summary = {
        "outcome": "interrupted" if stopped else ended,
        "periods": ecu.k,
        "final_state": ecu.state.name,
        "fault": ecu.fault.name,
        "power_stage_on": ecu.power_stage_on,
        "missed_deadlines": ecu.missed_deadlines,
        "late_commands": ecu.late_commands,
        "rejected": ecu.rejected,
        "foreign": ecu.foreign,
        "background_frames": others.sent if others is not None else 0,
        "injected": node_.injected if isinstance(node_, InjectedEcu) else {},
        "injected_by_direction": (
            node_.injected_by_direction if isinstance(node_, InjectedEcu) else {}
        ),
    }
    if json_out:
        print_json(summary)
    else:
        for line in summary_lines(summary):
            stderr.print(line, highlight=False, soft_wrap=True)
    if error is not None:
        fail(error)
    if ecu.mixed_configuration is not None:
        fail(ecu.mixed_configuration)
    if stopped:
        raise typer.Exit(exitcodes.INTERRUPTED)
    if ended == "fault":
        raise typer.Exit(exitcodes.FAULT)


def power_off(bus: can.BusABC, ecu: EcuNode) -> None:
    """Switch the simulated power stage off and put its Status on the bus (best effort: a bus
    that has failed cannot carry it, and the host's own timeouts take over)."""
    for frame in ecu.power_off():
        with suppress(*BUS_ERRORS):
            bus.send(to_message(frame, time.monotonic()))
