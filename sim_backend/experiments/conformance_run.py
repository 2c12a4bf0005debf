"""The conformance test against the simulated ECU: both nodes on a virtual bus, in lockstep.

What ``drive conformance`` runs without bus options, and what the test suite runs against the
correct ECU and against every defect of ``sim_backend.defects``. The conformance node gets the
ECU's time as its clock, so every verdict and every number is the same from run to run.
"""

from __future__ import annotations

from dataclasses import replace

from can_protocol.secoc import SecOC
from drive.conformance import ConformanceConfig, ConformanceNode
from drive.runtime import (
    Frame,
    Lockstep,
    SafeStop,
    serve_in_lockstep,
    to_message,
    unique_virtual_channel,
    virtual_buses,
)
from sim_backend.bench import MotorBench
from sim_backend.defects import DefectiveEcu, defective_ecu
from sim_backend.ecu import EcuConfig, EcuNode


def run_conformance(
    bench: MotorBench,
    ecu_config: EcuConfig,
    config: ConformanceConfig | None = None,
    defect: str | None = None,
    channel: str | None = None,
) -> ConformanceNode:
    """Judge the simulated ECU (with ``defect``, a key of ``DEFECTS``, if given).

    Parameters
    ----------
    bench : MotorBench
        The motor, inverter and sensors of the ECU.
    ecu_config : EcuConfig
        Its configuration; the lockstep mode and node id are set here.
    config : ConformanceConfig or None
        Expectations; by default the node id of ``ecu_config`` and nothing else.
    defect : str or None
        Build the ECU with this defect.
        (The ECU holds ``config.key`` if given: the keyed session.)
    channel : str or None
        Virtual channel; a unique one by default.

    Returns
    -------
    ConformanceNode
        Finished; its ``results`` hold the verdicts.
    """
    conf = ConformanceNode(config or ConformanceConfig(node_id=ecu_config.node_id))
    ec = replace(ecu_config, node_id=conf.node, lockstep=True)
    key = conf.config.key
    secoc = None if key is None else SecOC(key)
    node: EcuNode | DefectiveEcu = (
        EcuNode(bench, ec, secoc) if defect is None else defective_ecu(defect, bench, ec, secoc)
    )
    ecu = node if isinstance(node, EcuNode) else node.ecu
    channel = channel or unique_virtual_channel("conformance")
    with virtual_buses(channel, 2) as buses:
        sched = Lockstep(
            buses,
            [node, conf],
            timestamp=lambda: ecu.t,
            node_clock=lambda: ecu.t,
            pacer=node,
        )
        sched.start([node.start(0.0), []])

        def send(frames: list[Frame]) -> None:
            for frame in frames:
                buses[1].send(to_message(frame, ecu.t))

        serve_in_lockstep(sched, lambda: conf.done, SafeStop(request=conf.stop_frames), send)
    return conf
