"""The bench's dynamometer controller: plays a scenario's load profile with LoadCommand frames.

A sans-I/O node like the others. Scenario time starts, as for the host, at the first Feedback
after the ECU reports OPERATION_ENABLED; before that the profile's initial value is commanded
once. A LoadCommand goes out only when the commanded torque changes, so an unchanged profile
costs no bus time. The ECU applies a LoadCommand from the period after the Feedback it answers,
as the in-process simulation applies tau_load(t_k) over [t_k, t_(k+1)).
"""

from __future__ import annotations

from collections.abc import Callable

from can_protocol import (
    LAYOUT_OF,
    E2EResult,
    Feedback,
    Frame,
    LoadCommand,
    Receiver,
    Status,
    encode,
    frame_id,
)
from can_protocol.values import State


class DynoNode:
    """Load-torque commander of the simulated dynamometer.

    Parameters
    ----------
    tau_load : callable
        Load torque over scenario time, N m.
    T_s : float
        Period of the ECU's Feedback while enabled, s (the host's setpoint period in the drive
        placement).
    node_id : int
        Node id of the axis it loads.
    """

    def __init__(self, tau_load: Callable[[float], float], T_s: float, node_id: int = 1) -> None:
        self.tau_load = tau_load
        self.T_s = T_s
        self.node_id = node_id
        self.rx = Receiver(node_id, accept=(Feedback, Status))
        self._feedback_id = frame_id(LAYOUT_OF[Feedback].message_type, node_id)
        self._enabled = False
        self._k = -1
        self._k0 = -1
        self._last: float | None = None

    def start(self) -> list[Frame]:
        """The load before the run starts."""
        return self._command(self.tau_load(0.0))

    def _command(self, torque: float) -> list[Frame]:
        if torque == self._last:
            return []
        self._last = torque
        return [encode(LoadCommand(torque), node=self.node_id)]

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """Follow Status and Feedback; return a LoadCommand when the load changes."""
        del now
        # A Feedback only counts a period: checked (CRC, alive counter), never decoded.
        if arbitration_id != self._feedback_id:
            decoded = self.rx.receive(arbitration_id, data)
            if decoded is not None:
                msg = decoded.message
                assert isinstance(msg, Status)
                self._enabled = msg.state == State.OPERATION_ENABLED
            return []
        rx = self.rx
        if not rx.verify(arbitration_id, data):
            return []
        last = rx.last
        self._k += 1 + (last.lost if isinstance(last, E2EResult) else 0)
        if not self._enabled:
            return []
        if self._k0 < 0:
            self._k0 = self._k
        torque = self.tau_load((self._k - self._k0) * self.T_s)
        if torque == self._last:
            return []  # the load holds: most periods, spared a call
        return self._command(torque)

    def tick(self, now: float) -> list[Frame]:
        """Nothing happens on time alone."""
        del now
        return []
