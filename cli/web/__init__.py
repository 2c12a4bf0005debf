"""`drive dashboard`: a live view of a drive and hands on it, as a local web page.

Two threads with nothing shared but two bounded structures: the loop thread (``live``) runs the
drive and appends every frame to a ``FrameRing``, draining a command queue once per tick; the
server thread (``server``) serves the page and its assets (``static/``) on 127.0.0.1 behind a
random token, decodes the frames with ``can_protocol.monitor.BusMonitor`` and streams samples
over a WebSocket. The design is in docs/dashboard.md.
"""
