"""An embedded simulated drive for ``drive.api``: host, simulated ECU and dynamometer in this
process, in lockstep on a virtual bus, paced to the wall clock (``drive.api.PacedLockstep``).

It lives here, not in ``drive``, because ``drive`` never imports the simulator. docs/api.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import can

from drive.api import CommandedHost, Drive, PacedLockstep, PaceStats, idle_host
from drive.control import EncoderParams, MotorParams
from drive.control import preset as named_preset
from drive.files import MotorFile, Profile
from drive.host import HostConfig
from sim_backend.dyno import DynoNode
from sim_backend.ecu import EcuNode
from sim_backend.experiments.bus_run import make_nodes
from sim_backend.experiments.closed_loop import BenchConfig, ProbedBench
from sim_backend.experiments.scenarios import DURATION, MetricKind, Scenario


def idle_scenario(duration: float = DURATION.hi) -> Scenario:
    """A scenario of commands: speed 0 and no load until told otherwise (the longest a
    scenario may last; the host runs on until stopped, ``idle_host``)."""
    return Scenario(
        name="embedded",
        description="setpoints from commands",
        duration=duration,
        speed_ref_rpm=Profile.constant(0.0),
        tau_load=Profile.constant(0.0),
        kind=MetricKind.RIPPLE,
        events=(duration / 2,),  # a ripple window's start; no metrics are reported
    )


RECORD_S = 1.0
"""How far back an embedded drive's bench keeps the plant's true signals, s."""


class EmbeddedDrive(Drive):
    """A ``Drive`` whose ECU is simulated in this process (``embedded_drive``).

    Attributes
    ----------
    ecu : EcuNode
        The simulated ECU (``ecu.bench.plant.state``: the plant's true state).
    bench : ProbedBench
        The bench behind it, which records the true speed, angle and current of the last
        ``RECORD_S`` (the drive may run for hours).
    """

    ecu: EcuNode
    bench: ProbedBench
    dyno: DynoNode

    def set_load(self, tau_load: float) -> None:
        """The dynamometer's load torque from now on, N m."""
        self.call(lambda h: self._load(tau_load))

    def _load(self, tau_load: float) -> None:
        self.dyno.tau_load = Profile.constant(tau_load).value


def embedded_drive(
    motor_file: MotorFile | None = None,
    *,
    preset: str = "improved",
    rate_hz: float = 10_000.0,
    seed: int = 0,
    speed_limit_rpm: float = math.inf,
    telemetry_decimation: int = 10,
    channel: str | None = None,
    monitor: Callable[[can.Message], None] | None = None,
    on_slice: Callable[[], None] = lambda: None,
    stats: PaceStats | None = None,
    slice_s: float = 0.002,
) -> EmbeddedDrive:
    """A drive simulated in this process: the motor file's motor (Table 1's by default) as
    the plant and the controller's model, a controller preset, at ``rate_hz`` (Hz).

    ``monitor`` receives every frame, ``on_slice`` runs after each paced slice, ``stats``
    is filled with how the loop keeps up (``PaceStats``); ``slice_s``: the pacing's slice, s.
    """
    mf = motor_file or MotorFile(MotorParams(), EncoderParams())
    T_s = 1.0 / rate_hz
    bench = BenchConfig(
        T_s=T_s, inverter=mf.inverter, encoder=mf.encoder, seed=seed, thermal=mf.thermal
    )
    hc = HostConfig(T_s=T_s, pre_roll_s=bench.pre_roll_s, telemetry_decimation=telemetry_decimation)
    config = named_preset(preset)  # an unknown name: one line, not a KeyError
    nodes = make_nodes(idle_scenario(), config, mf.motor, bench, host_config=hc)
    node = CommandedHost(idle_host(nodes.host, speed_limit_rpm))
    loop = PacedLockstep(nodes.ecu, node, (nodes.dyno,), stats, on_slice, channel, monitor, slice_s)
    drive = EmbeddedDrive(node, loop)
    drive.ecu = nodes.ecu
    drive.bench = nodes.ecu.bench  # type: ignore[assignment]
    drive.bench.keep = round(RECORD_S / T_s)
    drive.dyno = nodes.dyno
    return drive
