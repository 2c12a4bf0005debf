"""The runtime: the only code that opens python-can buses and reads clocks to schedule nodes.

Everything else is sans-I/O: nodes take ``on_frame(arbitration_id, data, now)`` and
``tick(now)`` and return frames. ``bus`` opens buses, ``runner`` moves frames (``Lockstep``,
``run_realtime``, ``Segment``), ``realtime`` sets a process up for a real-time loop, ``app``
builds a host and serves nodes, stopping them safely; ``drive.api`` runs hosts on them. It never
imports ``sim_backend``: the simulator hands its devices in as nodes.
"""

from drive.runtime.app import (
    STOP_GRACE_S,
    OnBus,
    SafeStop,
    build_host,
    serve,
    serve_in_lockstep,
)
from drive.runtime.bus import (
    BUS_ERRORS,
    UDP_MULTICAST_GROUP,
    BusConfig,
    BusOpenError,
    Dropped,
    open_bus,
    open_virtual_buses,
    receive,
    resolve_config,
    unique_virtual_channel,
    virtual_buses,
)
from drive.runtime.latency import LoopTiming, LoopTimingReport
from drive.runtime.realtime import (
    ECU_SPIN_SHARE,
    HOST_FIFO_PRIORITY,
    HOST_SPIN_SHARE,
    realtime_process,
    spin_for,
)
from drive.runtime.runner import (
    Frame,
    Lockstep,
    Node,
    Segment,
    SharedFrameMessage,
    bus_reader,
    frame_id_of,
    run_realtime,
    to_message,
)

__all__ = [
    "BUS_ERRORS",
    "ECU_SPIN_SHARE",
    "HOST_FIFO_PRIORITY",
    "HOST_SPIN_SHARE",
    "STOP_GRACE_S",
    "UDP_MULTICAST_GROUP",
    "BusConfig",
    "BusOpenError",
    "Dropped",
    "Frame",
    "Lockstep",
    "LoopTiming",
    "LoopTimingReport",
    "Node",
    "OnBus",
    "SafeStop",
    "Segment",
    "SharedFrameMessage",
    "build_host",
    "bus_reader",
    "frame_id_of",
    "open_bus",
    "open_virtual_buses",
    "realtime_process",
    "receive",
    "resolve_config",
    "run_realtime",
    "serve",
    "serve_in_lockstep",
    "spin_for",
    "to_message",
    "unique_virtual_channel",
    "virtual_buses",
]
