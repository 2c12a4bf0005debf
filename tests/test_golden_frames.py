"""The frames of seeded lockstep runs, pinned as digests: a refactor of the stack (supervisor,
runtime, codec speed-ups) must put exactly these bytes on the bus, in this order.

A digest here changes only when behaviour is meant to change; the commit that changes one says
why. Each run is short (a few thousand periods) but goes through the states that matter: the
CiA 402 walk, the speed profile, a load step, lost frames, SecOC, other traffic, two axes and a
commissioning run.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace
from typing import Any

import can
import pytest

from drive.commission import CommissionConfig, CommissionNode
from drive.control import PRESETS, MotorParams
from drive.files import load_motor_file
from drive.host import HostConfig
from sim_backend.background import BackgroundConfig, BackgroundNode
from sim_backend.experiments import (
    PAPER_SCENARIOS,
    BenchConfig,
    commission_simulated,
    make_nodes,
    run_axes,
    run_lockstep,
)
from sim_backend.inject import parse_injection
from tests.test_commission import EXAMPLES

MOTOR = MotorParams()
LOAD = replace(PAPER_SCENARIOS["load_step"], duration=0.12)
SPEED = replace(PAPER_SCENARIOS["speed_step"], duration=0.12)
KEY = bytes(range(16))


class Digest(can.Listener):
    """SHA-256 over every frame on the bus: identifier, then payload, in bus order."""

    def __init__(self) -> None:
        self.hash = hashlib.sha256()
        self.count = 0

    def on_message_received(self, msg: can.Message) -> None:
        self.add(msg.arbitration_id, bytes(msg.data))

    def add(self, arbitration_id: int, data: bytes) -> None:
        self.hash.update(arbitration_id.to_bytes(4, "little") + len(data).to_bytes(1) + data)
        self.count += 1

    @property
    def hex(self) -> str:
        return self.hash.hexdigest()[:16]


def _single(controller: str, **kw: Any) -> Digest:
    d = Digest()
    run_lockstep(kw.pop("scenario", LOAD), PRESETS[controller], MOTOR, log=d, **kw)
    return d


RUNS = {
    "improved_load_step": lambda: _single("improved"),
    "baseline_speed_step": lambda: _single("baseline", scenario=SPEED),
    "improved_paper_1khz": lambda: _single(
        "improved_paper", bench=BenchConfig(T_s=1e-3, seed=4), host_config=HostConfig(T_s=1e-3)
    ),
    "lossy_corrupt": lambda: _single(
        "improved", inject=parse_injection(["loss=0.02", "corrupt=0.01", "seed=7"])
    ),
    "secoc": lambda: _single("baseline", key=KEY),
    # Unfiltered, as pinned before acceptance filters; filtered, the ECU's Diagnostics count
    # none of the background as foreign (tests/test_filters.py: the only difference).
    "background": lambda: _single(
        "improved", others=[BackgroundNode(BackgroundConfig(20.0, seed=3))], filtered=False
    ),
    "background_filtered": lambda: _single(
        "improved", others=[BackgroundNode(BackgroundConfig(20.0, seed=3))]
    ),
}


def _two_axes() -> Digest:
    d = Digest()
    axes = [
        make_nodes(LOAD, PRESETS["improved"], MOTOR, BenchConfig(seed=1), HostConfig(node_id=1)),
        make_nodes(SPEED, PRESETS["baseline"], MOTOR, BenchConfig(seed=2), HostConfig(node_id=5)),
    ]
    run_axes(axes, log=d)
    return d


class Recording:
    """A commissioning node that adds every frame it hears and sends to a digest."""

    def __init__(self, node: CommissionNode, digest: Digest) -> None:
        self._node, self._digest = node, digest

    def __getattr__(self, name: str) -> Any:
        return getattr(self._node, name)

    def _out(self, frames: list[tuple[int, bytes]]) -> list[tuple[int, bytes]]:
        for fid, data in frames:
            self._digest.add(fid, data)
        return frames

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[tuple[int, bytes]]:
        self._digest.add(arbitration_id, data)
        return self._out(self._node.on_frame(arbitration_id, data, now))

    def tick(self, now: float) -> list[tuple[int, bytes]]:
        return self._out(self._node.tick(now))


def _commission() -> Digest:
    d = Digest()
    true = load_motor_file(EXAMPLES / "servo_48v_7pp.toml")
    cfg = CommissionConfig(
        pole_pairs=true.motor.p, counts_per_rev=true.encoder.counts_per_rev, T_s=1.0 / 4000
    )
    node = CommissionNode(cfg)
    sim = commission_simulated(Recording(node, d), true, seed=2)  # type: ignore[arg-type]
    assert sim.node.result is not None, sim.node.error
    return d


RUNS["two_axes"] = _two_axes
RUNS["commission_servo_4khz"] = _commission

# Protocol version 3 changed every digest through Identity alone (version 3, capability bits
# for both placements and both schemes): with the Identity frames left out, each run but
# "background" has the digest of version 2. The background node's standard identifiers are
# those outside the DBC, three fewer with CurrentSetpoint, ConfigRequest and ConfigValue.
# Board identification changed them again the same way: Identity's placements bit 3 (and the
# layout that makes room for it), two fewer background identifiers (IdentifyRequest and
# IdentifyValue); with the Identity frames left out the other runs' digests are unchanged.
# GroupSetpoint changed them again through Encoder alone (byte 1 bit 4, group_setpoint): with
# it cleared each run has the digest before; the background one fewer identifier (type 12).
# With the Identity and Encoder frames left out, every run but the background ones has the
# digest it had before board identification and GroupSetpoint both. SecuredSetpoint (type 13)
# and TelemetryThermal (type 14) took two more background identifiers: the two background
# runs' digests moved, every other run's frames are the same ("secoc" included: a
# host-placement run sends no setpoint; TelemetryThermal goes out only while tracking).
GOLDEN = {
    "improved_load_step": ("6366660acffcbc6d", 3330),
    "baseline_speed_step": ("a3da52a6c56f9f28", 3329),
    "improved_paper_1khz": ("1b540af96220863e", 378),
    "lossy_corrupt": ("7cc23bb94d266a77", 3246),
    "secoc": ("471a50190eda6073", 3344),
    "background": ("c38655c6d88a2755", 3559),
    "background_filtered": ("8ea2a07036a59b57", 3559),
    "two_axes": ("2826e11181c334e7", 6659),
    "commission_servo_4khz": ("e5268ae4dd33e10f", 47034),
}


@pytest.mark.parametrize("name", sorted(RUNS))
def test_seeded_run_puts_the_pinned_frames_on_the_bus(name: str) -> None:
    d = RUNS[name]()
    assert d.count > 300
    assert (d.hex, d.count) == GOLDEN[name]
