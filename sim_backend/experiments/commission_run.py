"""A commissioning run against the simulated ECU in lockstep, with the plant's truth recorded.

``drive commission``'s embedded simulator, and the harness of the commissioning tests and of
``benchmarks/commission_table.py``: the
``CommissionNode`` talks to an ``EcuNode`` around a ``MotorBench`` over a python-can virtual
bus, while ``TruthRecorder`` looks at the plant after every frame and tick, so that the limits
can be checked on the true current, speed and applied voltage, not on the host's estimates.
The shaft is free (no dynamometer): with the power stage off the rotor coasts under its own
friction, which the coast-down measures.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from drive.commission import CommissionNode
from drive.control import InverterParams
from drive.files import MotorFile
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
from sim_backend.ecu import EcuConfig, EcuNode


class TruthRecorder:
    """Wraps the ECU node and keeps the plant's true extremes (current, speed, voltage)."""

    def __init__(self, ecu: EcuNode) -> None:
        self.ecu = ecu
        self.i_max = 0.0
        self.w_max = 0.0
        self.u_max = 0.0

    def _look(self) -> None:
        st = self.ecu.bench.plant.state
        self.i_max = max(self.i_max, math.hypot(st.i_alpha, st.i_beta))
        self.w_max = max(self.w_max, abs(st.w_m))
        u = self.ecu.u_ab_applied
        if u is not None:
            self.u_max = max(self.u_max, math.hypot(*u))

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        out = self.ecu.on_frame(arbitration_id, data, now)
        self._look()
        return out

    def tick(self, now: float) -> list[Frame]:
        out = self.ecu.tick(now)
        self._look()
        return out


@dataclass
class SimCommission:
    """A finished run: the host node, the ECU and the truth seen."""

    node: CommissionNode
    ecu: EcuNode
    truth: TruthRecorder


def commission_simulated(
    node: CommissionNode,
    true: MotorFile,
    *,
    inverter: InverterParams | None = None,
    theta_m0: float = 0.35,
    w_m0: float = 0.0,
    seed: int = 1,
    on_period: Callable[[EcuNode, CommissionNode, Callable[[list[Frame]], None]], None]
    | None = None,
    done: Callable[[], bool] | None = None,
    stop_grace_s: float = 3.0,
) -> SimCommission:
    """Commission the simulated motor ``true`` with ``node`` in lockstep until it is done.

    Parameters
    ----------
    node : CommissionNode
        The host (its config's ``T_s`` is also the ECU's).
    true : MotorFile
        The simulated motor, its encoder, inverter and ratings (the ECU's supervision is sized
        for them, as in ``drive commission``'s embedded simulator); with ``[thermal]`` it
        heats, starting at its ambient.
    inverter : InverterParams, optional
        Overrides the motor file's inverter (e.g. a dead time).
    theta_m0, w_m0 : float
        Initial rotor angle (rad) and speed (rad/s) of the plant.
    seed : int
        Sensor-noise seed.
    on_period : callable, optional
        Called before every scheduler round with the ECU, the node and a function that sends
        the host's frames at once (as Ctrl-C does).
    done : callable, optional
        Called before every round instead of ``node.done`` (e.g. to show progress); the run
        ends when it returns True.
    stop_grace_s : float
        On ``KeyboardInterrupt``: the node's DISABLE_VOLTAGE goes out at once, then the run
        goes on until the ECU reports its power stage off or this much wall clock has passed
        (an interrupt can land anywhere, and the way out must never hang); the interrupt is
        then raised again.
    """
    inv = inverter if inverter is not None else true.inverter
    bench = MotorBench(
        true.motor, inverter=inv, encoder=true.encoder, seed=seed, thermal=true.thermal
    )
    bench.plant.state.theta_m = theta_m0
    bench.plant.state.w_m = w_m0
    ecu = EcuNode(
        bench,
        EcuConfig.sized_for(
            inv,
            true.limits,
            node_id=node.config.node_id,
            T_s=node.config.T_s,
        ),
    )
    truth = TruthRecorder(ecu)
    channel = unique_virtual_channel("commission-sim")
    with virtual_buses(channel, 2) as buses:

        def send(frames: list[Frame]) -> None:
            for frame in frames:
                buses[1].send(to_message(frame, ecu.t))

        def finished() -> bool:
            if on_period is not None:
                on_period(ecu, node, send)
            return done() if done is not None else node.done

        sched = Lockstep(buses, [truth, node], timestamp=lambda: ecu.t)
        sched.start([ecu.start(sched.clock()), []])
        stop = SafeStop(request=node.abort, off=lambda: node.done, grace_s=stop_grace_s)
        serve_in_lockstep(sched, finished, stop, send)
    return SimCommission(node, ecu, truth)
