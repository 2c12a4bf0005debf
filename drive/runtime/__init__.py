"""The runtime: the only code that opens python-can buses and reads clocks to schedule nodes.

Everything else is sans-I/O: nodes take ``on_frame(arbitration_id, data, now)`` and
``tick(now)`` and return frames. ``bus`` opens buses, ``runner`` moves frames (``Lockstep``,
``run_realtime``, ``Segment``), ``realtime`` sets a process up for a real-time loop, ``app`` is a
drive run. It never imports ``sim_backend``: the simulator hands its devices in as nodes.
"""
