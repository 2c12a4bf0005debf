"""`drive conformance`: test an ECU on a bus (or the embedded simulated one) against the protocol.

One line per check, PASS or FAIL with what was measured; ``--json`` prints one report object.
Exit code 0 when every check passed, 3 when one failed, 2 for bad input, 130 on Ctrl-C. Without
bus options the embedded simulated ECU is tested, in lockstep on a virtual bus (``--defect
NAME`` builds it with one of the deliberate defects of ``sim_backend.defects``, to see a check
catch it). ``--key FILE``: the keyed session, against a board with the same key.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from cli import exitcodes
from cli.busopts import (
    NO_BUS,
    BusOptions,
    check_budget_or_fail,
    exits_safely,
    key_or_fail,
    open_bus_or_fail,
    with_bus_options,
)
from cli.common import (
    JsonOut,
    SeedOpt,
    fail,
    motor_from_option,
    print_json,
    sample_period,
    stderr,
)
from cli.run import no_ecu_line
from drive.conformance import ConformanceConfig, ConformanceNode
from drive.files import MotorFile
from drive.runtime import BusConfig, Dropped, OnBus, SafeStop, realtime_process, serve
from sim_backend.bench import MotorBench
from sim_backend.defects import DEFECTS
from sim_backend.ecu import EcuConfig
from sim_backend.experiments import run_conformance

ConformanceKey = Annotated[
    Path | None,
    typer.Option(
        "--key",
        metavar="FILE",
        help="The board's SecOC key (one line of 32 hex digits, in a file only its owner may"
        " read): run the keyed session's checks (authenticated setpoints) and only those.",
    ),
]


@with_bus_options(filtered=False)  # its bus is unfiltered: it watches the ECU's answers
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
    key_file: ConformanceKey = None,
    seed: SeedOpt = 0,
    json_out: JsonOut = False,
    bus: BusOptions = NO_BUS,
) -> None:
    """Test an ECU against docs/protocol.md; exit 0 only when every check passes.

    On a real drive: rotor at rest; every command is 0 V (0 A in the drive placement, whose
    configuration carries the --motor file's model) and the power stage is on for a few
    periods at a time.
    """
    if not 1 <= node <= 15:
        fail(f"--node must lie in 1..15, got {node}")
    T_s = sample_period(rate) if rate is not None else None
    mf = motor_from_option(motor)
    remote = bus.given()
    if defect is not None and defect not in DEFECTS:
        fail(f"unknown defect {defect!r}; choose from {', '.join(DEFECTS)}")
    if defect is not None and remote:
        fail("--defect builds the embedded simulated ECU; it cannot act on a bus")
    key = session_key_or_fail(key_file, defect)
    config = bus.config_or_fail()
    if config.options and not remote:
        fail("--bus-kwargs are options of a bus: give it with -i/-c")
    dropped = Dropped()
    if remote:
        counts = mf.encoder.counts_per_rev if motor is not None else None
        expected = ConformanceConfig(
            node_id=node, T_s=T_s, counts_per_rev=counts, motor_file=mf, key=key
        )
        conf = conformance_on_bus(config, expected, rate or 1e3, dropped)
        where = "the bus (real time)"
    else:
        conf, where = conformance_embedded(mf, node, T_s or 1e-4, seed, defect, key)
    report_conformance(conf, where, node, dropped, json_out)
    if not conf.passed:
        raise typer.Exit(exitcodes.FAULT)  # the ECU failed a check: its report says which


def session_key_or_fail(key_file: Path | None, defect: str | None) -> bytes | None:
    """The ``--key`` file's key (None: the session without one), or exit 2 with one line: a
    bad key file, or a ``--defect`` of the other session (a keyed board's needs the key)."""
    key = key_or_fail(key_file)
    if defect is not None and DEFECTS[defect].keyed != (key is not None):
        needs = "a keyed board's: give --key" if key is None else "a board's without a key"
        fail(f"--defect {defect} is {needs} (its check is {DEFECTS[defect].caught_by})")
    return key


def conformance_on_bus(
    bus: BusConfig, expected: ConformanceConfig, rate: float, dropped: Dropped
) -> ConformanceNode:
    """The conformance test of the ECU on ``bus`` in real time (the frames dropped counted in
    ``dropped``); Ctrl-C: DISABLE_VOLTAGE, exit 130; nothing answering: exit 2."""
    check_budget_or_fail(bus, rate, 0.0)
    conf = ConformanceNode(expected)
    opened = open_bus_or_fail(bus)
    node = expected.node_id
    try:
        with exits_safely(lambda: "DISABLE_VOLTAGE sent"):
            stderr.print(f"testing node {node} on the bus (real time); Ctrl-C stops")
            with realtime_process(cpu=min(os.sched_getaffinity(0)), fifo_priority=None):
                stop = SafeStop(request=conf.stop_frames)
                done = lambda: conf.done  # noqa: E731
                serve(opened, [conf], 1e-3, done, stop, rx_timestamps=True, dropped=dropped)
    finally:
        opened.shutdown()
    if conf.feedbacks == 0 and conf.state is None:
        timeout = conf.config.connect_timeout_s
        detail = f"no Feedback or Status of node {node} within {timeout:g} s"
        fail(no_ecu_line(OnBus(bus), detail))
    return conf


def conformance_embedded(
    mf: MotorFile, node: int, T_s: float, seed: int, defect: str | None, key: bytes | None
) -> tuple[ConformanceNode, str]:
    """The conformance test of the embedded simulated ECU (with ``defect``; with ``key``,
    the keyed session, the ECU given the key), in lockstep, and what was tested; Ctrl-C:
    exit 130."""
    bench = MotorBench(mf.motor, inverter=mf.inverter, encoder=mf.encoder, seed=seed)
    ecu_config = EcuConfig.sized_for(
        mf.inverter, mf.limits, node_id=node, T_s=T_s, hold_speed_while_disabled=True
    )
    cfg = ConformanceConfig(
        node_id=node, T_s=T_s, counts_per_rev=mf.encoder.counts_per_rev, motor_file=mf, key=key
    )
    where = (
        "embedded simulated ECU (lockstep)"
        + (", keyed session" if key is not None else "")
        + (f", defect {defect}" if defect else "")
    )
    with exits_safely(lambda: "the simulated ECU stopped, no verdict"):
        stderr.print(f"testing node {node} on {where}; Ctrl-C stops")
        return run_conformance(bench, ecu_config, cfg, defect=defect), where


def report_conformance(
    conf: ConformanceNode, where: str, node: int, dropped: Dropped, json_out: bool
) -> None:
    """One line per check (or ``--json``'s object) and the counts."""
    failed = sum(not r.passed for r in conf.results)
    counts = {"passed": len(conf.results) - failed, "failed": failed, "skipped": len(conf.skipped)}
    if json_out:
        print_json(
            {
                "target": where,
                "node": node,
                "passed": conf.passed,
                "counts": counts,
                "checks": [r.to_dict() for r in conf.results],
                "skipped": [s.to_dict() for s in conf.skipped],
                "dropped": dropped.to_dict(),
            }
        )
        return
    stderr.print(f"conformance of node {node} on {where}")
    _print_verdicts(conf, counts)
    if dropped.unreadable or dropped.error_frames:
        typer.echo(
            f"dropped from the bus: {dropped.unreadable} unreadable frames,"
            f" {dropped.error_frames} error frames"
        )


def _print_verdicts(conf: ConformanceNode, counts: dict[str, int]) -> None:
    """PASS or FAIL for each check run, SKIP for each other, and the counts (skipped if any)."""
    for r in conf.results:
        verdict = "PASS" if r.passed else "FAIL"
        typer.echo(f"{verdict} {r.name}: {r.measured} (expected {r.expected})")
    for s in conf.skipped:
        typer.echo(f"SKIP {s.name}: {s.reason}")
    typer.echo(", ".join(f"{n} {kind}" for kind, n in counts.items() if n or kind != "skipped"))
