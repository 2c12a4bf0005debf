"""`drive conformance`: test an ECU on a bus (or the embedded simulated one) against the protocol.

One line per check, PASS or FAIL with what was measured; ``--json`` prints one report object.
Exit code 0 when every check passed, 3 when one failed, 2 for bad input, 130 on Ctrl-C. Without
bus options the embedded simulated ECU is tested, in lockstep on a virtual bus (``--defect
NAME`` builds it with one of the deliberate defects of ``sim_backend.defects``, to see a check
catch it).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import can
import typer

from cli.busopts import (
    Bitrate,
    BusKwargs,
    Channel,
    DataBitrate,
    Fd,
    Interface,
    bus_given,
    bus_kwargs_or_fail,
    check_budget_or_fail,
    open_bus_or_fail,
)
from cli.common import (
    JsonOut,
    SeedOpt,
    fail,
    interrupted,
    motor_from_option,
    print_json,
    sample_period,
    stderr,
)
from cli.run import BUS_ERRORS, bus_error_line, no_ecu_line, sigterm_as_interrupt
from drive.conformance import ConformanceConfig, ConformanceNode
from drive.runtime.app import OnBus
from drive.runtime.bus import Dropped
from drive.runtime.realtime import realtime_process
from drive.runtime.runner import run_realtime, to_message
from sim_backend.bench import MotorBench
from sim_backend.defects import DEFECTS
from sim_backend.ecu import EcuConfig
from sim_backend.experiments import run_conformance


def _on_bus(conf: ConformanceNode, bus: can.BusABC, dropped: Dropped) -> None:
    try:
        with realtime_process(cpu=min(os.sched_getaffinity(0)), fifo_priority=None):
            run_realtime(bus, [conf], 1e-3, lambda: conf.done, rx_timestamps=True, dropped=dropped)
    except KeyboardInterrupt:
        for frame in conf.stop_frames():
            bus.send(to_message(frame, 0.0))
        raise


def conformance(
    node: Annotated[int, typer.Option("--node", help="Node id of the ECU (1..15).")] = 1,
    rate: Annotated[
        float | None,
        typer.Option("--rate", help="Expected control rate, Hz (default: as announced)."),
    ] = None,
    motor: Annotated[
        Path | None,
        typer.Option("--motor", help="Motor file: its counts_per_rev is expected (TOML)."),
    ] = None,
    defect: Annotated[
        str | None,
        typer.Option(
            "--defect", help=f"Embedded ECU only: build it with a defect ({', '.join(DEFECTS)})."
        ),
    ] = None,
    seed: SeedOpt = 0,
    json_out: JsonOut = False,
    interface: Interface = None,
    channel: Channel = None,
    bitrate: Bitrate = None,
    fd: Fd = False,
    data_bitrate: DataBitrate = None,
    bus_kwargs: BusKwargs = None,
) -> None:
    """Test an ECU against docs/protocol.md; exit 0 only when every check passes.

    On a real drive: rotor at rest; every command is 0 V and the power stage is on for a few
    periods at a time.
    """
    if not 1 <= node <= 15:
        fail(f"--node must lie in 1..15, got {node}")
    T_s = sample_period(rate) if rate is not None else None
    mf = motor_from_option(motor)
    remote = bus_given(interface, channel)
    dropped = Dropped()
    if defect is not None and defect not in DEFECTS:
        fail(f"unknown defect {defect!r}; choose from {', '.join(DEFECTS)}")
    if defect is not None and remote:
        fail("--defect builds the embedded simulated ECU; it cannot act on a bus")
    options = bus_kwargs_or_fail(bus_kwargs)
    if options and not remote:
        fail("--bus-kwargs are options of a bus: give it with -i/-c")
    if remote:
        check_budget_or_fail(
            interface, channel, bitrate, fd, data_bitrate, rate or 1e3, 0.0, options
        )
        cfg = ConformanceConfig(
            node_id=node,
            T_s=T_s,
            counts_per_rev=mf.encoder.counts_per_rev if motor is not None else None,
        )
        conf = ConformanceNode(cfg)
        bus = open_bus_or_fail(interface, channel, bitrate, fd, data_bitrate, options)
        where = "the bus (real time)"
        try:
            with sigterm_as_interrupt():
                stderr.print(f"testing node {node} on {where}; Ctrl-C stops")
                _on_bus(conf, bus, dropped)
        except KeyboardInterrupt:
            interrupted("DISABLE_VOLTAGE sent")
        except BUS_ERRORS as exc:
            fail(bus_error_line(exc))
        finally:
            bus.shutdown()
        if conf.feedbacks == 0 and conf.state is None:
            on = OnBus(interface, channel, bitrate, fd, data_bitrate, options)
            timeout = conf.config.connect_timeout_s
            fail(no_ecu_line(on, f"no Feedback or Status of node {node} within {timeout:g} s"))
    else:
        T_s = T_s or 1e-4
        bench = MotorBench(mf.motor, inverter=mf.inverter, encoder=mf.encoder, seed=seed)
        ecu_config = EcuConfig.sized_for(
            mf.inverter, mf.limits, node_id=node, T_s=T_s, hold_speed_while_disabled=True
        )
        cfg = ConformanceConfig(node_id=node, T_s=T_s, counts_per_rev=mf.encoder.counts_per_rev)
        where = "embedded simulated ECU (lockstep)" + (f", defect {defect}" if defect else "")
        try:
            with sigterm_as_interrupt():
                stderr.print(f"testing node {node} on {where}; Ctrl-C stops")
                conf = run_conformance(bench, ecu_config, cfg, defect=defect)
        except KeyboardInterrupt:
            interrupted("the simulated ECU stopped, no verdict")
    failed = [r for r in conf.results if not r.passed]
    if json_out:
        print_json(
            {
                "target": where,
                "node": node,
                "passed": conf.passed,
                "counts": {"passed": len(conf.results) - len(failed), "failed": len(failed)},
                "checks": [r.to_dict() for r in conf.results],
                "dropped": dropped.to_dict(),
            }
        )
    else:
        stderr.print(f"conformance of node {node} on {where}")
        for r in conf.results:
            verdict = "PASS" if r.passed else "FAIL"
            typer.echo(f"{verdict} {r.name}: {r.measured} (expected {r.expected})")
        typer.echo(f"{len(conf.results) - len(failed)} passed, {len(failed)} failed")
        if dropped.unreadable or dropped.error_frames:
            typer.echo(
                f"dropped from the bus: {dropped.unreadable} unreadable frames,"
                f" {dropped.error_frames} error frames"
            )
    if not conf.passed:
        raise typer.Exit(code=3)
