"""Several axes driven by one host: what a fault on one of them does to the others, and which
share one GroupSetpoint (``group_hosts``).

A rig (a dynamometer, a dual-motor bench, a robot's joints) wants every axis stopped when one
faults: ``OnFault.STOP_ALL``. A fleet test, whose axes are independent samples, wants the others
to run on: ``OnFault.STOP_AXIS``. The faulted axis's own ``HostNode`` has already stopped it
safely (DISABLE_VOLTAGE on a fault, or on a silent ECU); the policy only decides about the
others. Sans-I/O: the runner calls ``poll`` once per round or loop iteration.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import StrEnum

from can_protocol import Placement, group_slot
from can_protocol.values import HostState, State
from drive.host.group import SetpointGroup
from drive.host.node import HostConfig, HostNode, HostReport


class OnFault(StrEnum):
    """What a fault on one axis does to the others (``drive run --on-fault``)."""

    STOP_ALL = "stop-all"
    STOP_AXIS = "stop-axis"


def faulted(report: HostReport) -> bool:
    """The drive or the host faulted (a fault reported, the ECU fell silent, a second master)."""
    return bool(
        report.faults
        or report.host_fault is not None
        or report.final_state in (State.FAULT, State.FAULT_REACTION_ACTIVE)
    )


class AxesSupervisor:
    """The hosts of several axes on one bus, and the fault policy between them.

    Parameters
    ----------
    hosts : sequence of HostNode
        One per axis, each supervising its own ECU.
    on_fault : OnFault
        Whether a fault on one axis stops the others.
    """

    def __init__(self, hosts: Sequence[HostNode], on_fault: OnFault = OnFault.STOP_ALL) -> None:
        self.hosts = tuple(hosts)
        self.on_fault = on_fault
        self.stopped_by: list[int | None] = [None] * len(self.hosts)
        """Per axis: the node id of the faulted axis that stopped it, or None."""
        self._tripped = False

    def poll(self) -> bool:
        """Apply the policy to what the hosts saw so far; True once every axis is done.

        What stops the others is a fault that stopped its axis (the host in
        ``HostState.FAULT``: a drive fault while running, a silent ECU, a second master, a
        refusal), not one latched before the start and reset, after which the axis runs on.
        """
        if self.on_fault is OnFault.STOP_ALL and not self._tripped:
            culprit = next((h for h in self.hosts if h.state is HostState.FAULT), None)
            if culprit is not None:
                self._tripped = True
                for i, host in enumerate(self.hosts):
                    if host.state is not HostState.FAULT and not host.done:
                        self.stopped_by[i] = culprit.config.node_id
                        host.abort()
        return all(h.done for h in self.hosts)

    def abort(self) -> None:
        """Stop every axis (Ctrl-C, an error)."""
        for host in self.hosts:
            host.abort()


def _group_key(cfg: HostConfig) -> tuple[int, float, float] | None:
    """What the axes of one ``GroupSetpoint`` share: the group, the setpoint period and the
    board's period; None for an axis in the host placement."""
    if cfg.placement is not Placement.DRIVE:
        return None
    return group_slot(cfg.node_id)[0], round(cfg.period_s, 9), round(cfg.T_s, 9)


def group_sizes(configs: Sequence[HostConfig], authenticated: bool = False) -> list[int]:
    """Per axis, how many axes share its ``GroupSetpoint`` (``group_hosts``), 1 for one that
    sends its own setpoints: the bus budget's ``BusTraffic.grouped``. With SecOC on
    (``authenticated``) no axis is grouped: the frame carries no MAC."""
    keys = [None if authenticated else _group_key(c) for c in configs]
    return [1 if k is None else keys.count(k) for k in keys]


def group_hosts(hosts: Sequence[HostNode]) -> list[SetpointGroup]:
    """Join the drive-placement hosts that share a group and a setpoint period into one
    ``SetpointGroup`` each (two axes at least; none with SecOC on, see ``group_sizes``);
    returns the groups formed."""
    authenticated = any(h.secoc is not None for h in hosts)
    by_key: dict[tuple[int, float, float], list[HostNode]] = {}
    for h in hosts:
        key = None if authenticated else _group_key(h.config)
        if key is not None:
            by_key.setdefault(key, []).append(h)
    groups = []
    for members in by_key.values():
        if len(members) > 1:
            group = SetpointGroup([m.config.node_id for m in members])
            for m in members:
                m.group = group
            groups.append(group)
    return groups
