"""`drive dashboard`: a live view of a drive and hands on it, as a local web page.

Two threads with nothing shared but two bounded structures:

- the loop thread (``live``) runs the drive: the host against a bus in real time, or the
  embedded simulated drive (host, simulated ECU and dynamometer on a python-can virtual bus)
  paced to the wall clock. It appends every frame to a ``FrameRing`` (a bounded deque: an
  append is one atomic operation, the loop never waits for a reader) and drains a command
  queue once per tick, where it calls the host's command API (``drive.host.node.HostNode``);
- the server thread (``server``) serves the page and its assets (``static/``, shipped as
  package data) on 127.0.0.1 behind a random token, drains the ring, decodes every frame with
  the DBC (``can_protocol.monitor.BusMonitor``: the same checks as the drive's receivers) and
  streams decimated samples and the bus's statistics to the page over a WebSocket.

See ``docs/dashboard.md``.
"""
