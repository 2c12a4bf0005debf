"""The runtime: the only code that opens python-can buses and reads clocks to schedule nodes.

Everything else in the project is sans-I/O (the protocol's codec, the host, the simulated ECU,
the plant): nodes take ``on_frame(arbitration_id, data, now)`` and ``tick(now)`` and return
frames. This package moves those frames:

- ``bus``: opening a bus from python-can's options and configuration, with one-line errors;
  the in-process virtual buses of lockstep runs;
- ``runner``: ``Lockstep`` (one thread, bit-exact repeatable), ``run_realtime`` (the wall
  clock), ``Segment`` (several devices behind one connection), Ctrl-C between rounds;
- ``realtime``: the process settings of a real-time loop (affinity, the garbage collector,
  SCHED_FIFO);
- ``app``: a drive run, the hosts and a bus, either against simulated devices handed in as
  nodes (lockstep) or on a bus (real time).

It imports ``can_protocol`` and the host, never ``sim_backend``: the simulator hands its
devices in as nodes.
"""
