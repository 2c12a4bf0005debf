"""The server side of the dashboard: the page, its assets and a WebSocket, on 127.0.0.1.

aiohttp serves ``/``, ``/static/``, ``/ws`` and ``/api/*`` from one event loop in the server
thread, each behind the token and refused for a foreign ``Host`` or ``Origin`` (docs/dashboard.md,
"Access"). Every ``FRAME_PERIOD_S`` the streamer drains the ``FrameRing``, decodes it with
``BusMonitor``, keeps at most ``MAX_RATE_HZ`` samples per second of each signal and sends one
JSON message to every page.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import secrets
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from enum import IntEnum
from importlib import resources
from typing import Any

from aiohttp import WSMsgType, web

from can_protocol.codec import DATABASE
from can_protocol.monitor import MESSAGE_NAMES, BusMonitor, Record, signal_names
from can_protocol.values import Fault, HostState, State
from cli.web.live import (
    KEEPALIVE_PERIOD_S,
    KEEPALIVE_TIMEOUT_S,
    Command,
    CommandRefused,
    FrameRing,
    KeepAlive,
    SupervisedHost,
    parse_command,
)
from drive.control import PRESETS
from drive.runtime import Dropped

FRAME_PERIOD_S = 0.04
"""One message to the pages every 40 ms: 25 updates a second."""

MAX_RATE_HZ = 250.0
"""Samples per second kept of each message's signals (Feedback comes at the control rate)."""

CHUNK = 256
"""Frames decoded between two yields of the GIL to the loop thread."""

COOKIE = "dashboard_token"
HEADER = "X-Dashboard-Token"

SIGNALS: dict[str, list[str]] = {
    m: [s for s in signal_names(m) if s != "crc"] for m in MESSAGE_NAMES
}
"""Every DBC signal the page can plot (the E2E CRC is noise), by message."""

UNITS: dict[str, str] = {
    f"{m}.{sig.name}": sig.unit or ""
    for m in MESSAGE_NAMES
    for sig in DATABASE.get_message_by_name(m).signals
}
"""The DBC's unit of every signal (``Message.signal``), empty where it has none (counts, enums):
the page plots signals of one unit on one axis."""

HISTORY = 50
"""Answers kept for a page that connects later or reloads."""


@dataclass
class Source:
    """What the server shows and steers.

    Attributes
    ----------
    ring : FrameRing
        Every frame of the bus, from the loop.
    mode : str
        ``simulated``, ``bus`` or ``listen-only``.
    node : SupervisedHost or None
        The host with its command queue; None when listening only.
    true_speed : deque or None
        (ECU time, true speed r/min, load N m) of the simulated plant.
    node_id : int
        The axis shown.
    info : dict
        Shown on the page as is (rate, motor, bus).
    dropped : Dropped
        The frames the loop's reader dropped (on a bus: ``drive.runtime.bus.receive``).
    """

    ring: FrameRing
    mode: str
    node: SupervisedHost | None
    keepalive: KeepAlive
    node_id: int = 1
    true_speed: Any = None
    info: dict[str, Any] = field(default_factory=dict)
    dropped: Dropped = field(default_factory=Dropped)


class Streamer:
    """Decodes the ring's frames and keeps the latest decimated samples for the pages."""

    def __init__(self, source: Source) -> None:
        self.source = source
        self.monitor = BusMonitor(node=source.node_id)
        self._last_kept: dict[str, float] = {}
        self._origin: float | None = None
        self._prev_frames: dict[str, int] = {}
        self._prev_t: float | None = None
        self.rates: dict[str, float] = {}

    def _t(self, timestamp: float) -> float:
        if self._origin is None:
            self._origin = timestamp
        return round(timestamp - self._origin, 6)

    def collect(self) -> dict[str, Any]:
        """Drain the ring and build one message for the pages."""
        series: dict[str, list[list[float]]] = {}
        t_last = self._decode(self.source.ring.drain(), series)
        self._plant(series)
        if t_last is not None:
            self._rates(t_last)
        return {"type": "data", "series": series, **self.status()}

    def _decode(
        self, frames: list[tuple[float, int, bytes]], series: dict[str, list[list[float]]]
    ) -> float | None:
        """Feed ``frames`` to the monitor, their decimated samples into ``series``; the last
        frame's timestamp (None without any)."""
        feed = self.monitor.feed
        min_dt = 1.0 / MAX_RATE_HZ
        t_last = None
        for i, (ts, fid, data) in enumerate(frames):
            if i and i % CHUNK == 0:
                time.sleep(0)  # let the loop thread take the GIL if it waits for it
            rec = feed(ts, fid, data)
            t_last = ts
            if not isinstance(rec, Record):
                continue
            kept = self._last_kept.get(rec.message)
            if kept is not None and ts - kept < min_dt:
                continue
            self._last_kept[rec.message] = ts
            t = self._t(ts)
            for name, value in rec.values.items():
                series.setdefault(f"{rec.message}.{name}", []).append([t, _number(value)])
            if rec.counter >= 0:
                series.setdefault(f"{rec.message}.counter", []).append([t, rec.counter])
        return t_last

    def _plant(self, series: dict[str, list[list[float]]]) -> None:
        """The simulated plant's true speed and load since the last message, into ``series``
        (once a frame has set the time origin)."""
        true_speed = self.source.true_speed
        if true_speed is None:
            return
        pts = []
        while true_speed:
            pts.append(true_speed.popleft())
        if pts and self._origin is not None:
            series["Plant.speed_rpm"] = [[self._t(t), v] for t, v, _ in pts]
            series["Plant.tau_load"] = [[self._t(t), tau] for t, _, tau in pts]

    def _rates(self, t_last: float) -> None:
        frames: dict[str, int] = {}
        for (message, _), stats in self.monitor.stats.items():
            frames[message] = frames.get(message, 0) + stats.frames
        if self._prev_t is not None and t_last > self._prev_t:
            dt = t_last - self._prev_t
            self.rates = {m: (n - self._prev_frames.get(m, 0)) / dt for m, n in frames.items()}
        self._prev_frames = frames
        self._prev_t = t_last

    def status(self) -> dict[str, Any]:
        """State and faults at a glance, and the bus's statistics."""
        mon = self.monitor
        latest = {m: s.latest for (m, _), s in mon.stats.items()}
        st = latest.get("Status", {})
        hb = latest.get("HostHeartbeat", {})
        src = self.source
        out: dict[str, Any] = {
            "ecu_state": _name(State, st.get("state")),
            "fault": _name(Fault, st.get("fault")),
            "heartbeat_state": _name(HostState, hb.get("state")),
            "u_dc": st.get("u_dc"),
            "bus": {
                "received": mon.received,
                "accepted": mon.accepted,
                "rejected": dict(mon.rejected),
                "gaps": mon.gaps,
                "lost": mon.lost,
                "missed_deadlines": st.get("missed_deadlines"),
                "rates_hz": {m: round(r, 1) for m, r in self.rates.items()},
                "ring_dropped": src.ring.dropped,
                "dropped": src.dropped.to_dict(),
            },
        }
        if src.node is not None:
            out["host"] = src.node.snapshot()
        return out


def _number(value: Any) -> float:
    return int(value) if isinstance(value, IntEnum) else value


def _name(enum: type[IntEnum], value: Any) -> str | None:
    if value is None:
        return None
    try:
        return enum(int(value)).name
    except ValueError:
        return str(value)


class Dashboard:
    """The aiohttp application around a ``Source``.

    Parameters
    ----------
    source : Source
        What to show and steer.
    token : str or None
        The access token; a fresh ``secrets.token_urlsafe(24)`` by default.
    """

    def __init__(self, source: Source, token: str | None = None) -> None:
        self.source = source
        self.token = token or secrets.token_urlsafe(24)
        self.streamer = Streamer(source)
        self.pages: set[web.WebSocketResponse] = set()
        self.history: deque[dict[str, Any]] = deque(maxlen=HISTORY)
        """The latest answers, oldest first: a page shows them again after a reload."""
        self.port = 0
        self.app = web.Application(middlewares=[self._guard])
        self.app.add_routes(
            [
                web.get("/", self._index),
                web.get("/static/{name}", self._static),
                web.get("/favicon.ico", self._no_icon),
                web.get("/ws", self._ws),
                web.get("/api/state", self._state),
                web.post("/api/command", self._command),
                web.post("/api/keepalive", self._keepalive),
            ]
        )
        self._runner: web.AppRunner | None = None
        self._task: asyncio.Task[None] | None = None

    @property
    def url(self) -> str:
        """The page's address with the token: what ``drive dashboard`` prints."""
        return f"http://127.0.0.1:{self.port}/?token={self.token}"

    # -- access ----------------------------------------------------------------------------

    def _allowed_origins(self) -> set[str]:
        return {f"127.0.0.1:{self.port}", f"localhost:{self.port}"}

    @web.middleware
    async def _guard(
        self, request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
    ) -> web.StreamResponse:
        if request.host not in self._allowed_origins():
            raise web.HTTPForbidden(text="this dashboard answers on its loopback address only\n")
        origin = request.headers.get("Origin")
        if origin is not None and origin.removeprefix("http://") not in self._allowed_origins():
            raise web.HTTPForbidden(text="cross-origin request refused\n")
        given = (
            request.query.get("token")
            or request.cookies.get(COOKIE)
            or request.headers.get(HEADER)
            or ""
        )
        if not secrets.compare_digest(given.encode(), self.token.encode()):
            raise web.HTTPUnauthorized(text="a token is needed: use the URL drive printed\n")
        response = await handler(request)
        if request.query.get("token") and request.cookies.get(COOKIE) != self.token:
            response.set_cookie(COOKIE, self.token, httponly=True, samesite="Strict")
        return response

    # -- pages and assets ------------------------------------------------------------------

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return _asset("index.html")

    async def _no_icon(self, request: web.Request) -> web.StreamResponse:
        return web.Response(status=204)

    async def _static(self, request: web.Request) -> web.StreamResponse:
        name = request.match_info["name"]
        if name not in ("app.js", "style.css"):
            raise web.HTTPNotFound()
        return _asset(name)

    def hello(self) -> dict[str, Any]:
        """The first message to a page: what it may show and ask for."""
        src = self.source
        return {
            "type": "hello",
            "mode": src.mode,
            "signals": SIGNALS,
            "presets": list(PRESETS),
            "controls": src.node is not None,
            "simulated": src.mode == "simulated",
            "keepalive_period_s": KEEPALIVE_PERIOD_S,
            "keepalive_timeout_s": KEEPALIVE_TIMEOUT_S,
            "info": src.info,
            "units": UNITS,
            "answers": list(self.history),
        }

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        ws = web.WebSocketResponse(heartbeat=None, max_msg_size=1 << 16)
        await ws.prepare(request)
        self.pages.add(ws)
        self.source.keepalive.beat()
        try:
            await ws.send_json(self.hello())
            async for msg in ws:
                if msg.type is not WSMsgType.TEXT:
                    continue
                try:
                    obj = json.loads(msg.data)
                except ValueError:
                    continue
                self.source.keepalive.beat()  # any message from a page shows it is there
                if isinstance(obj, dict) and obj.get("type") == "command":
                    answer = self.submit(obj)
                    if answer is not None:
                        await ws.send_json(answer)
        finally:
            self.pages.discard(ws)
        return ws

    def submit(self, obj: Any) -> dict[str, Any] | None:
        """Queue a command for the loop; an immediate answer if it is refused already."""
        node = self.source.node
        ident = obj.get("id", 0) if isinstance(obj, dict) else 0
        name = str(obj.get("cmd")) if isinstance(obj, dict) else "?"
        if node is None:
            return self._keep(_answer(ident, name, False, "listen-only: no command is sent"))
        try:
            command: Command = parse_command(obj)
        except CommandRefused as exc:
            return self._keep(_answer(ident, name, False, str(exc)))
        node.submit(command)
        return None

    def _keep(self, answer: dict[str, Any]) -> dict[str, Any]:
        self.history.append(answer)
        return answer

    async def _state(self, request: web.Request) -> web.StreamResponse:
        return web.json_response(self.streamer.status())

    async def _command(self, request: web.Request) -> web.StreamResponse:
        try:
            obj = await request.json()
        except ValueError:
            raise web.HTTPBadRequest(text="a JSON object is needed\n") from None
        self.source.keepalive.beat()
        answer = self.submit(obj)
        if answer is not None:
            return web.json_response(answer, status=400)
        return web.json_response({"queued": True}, status=202)

    async def _keepalive(self, request: web.Request) -> web.StreamResponse:
        self.source.keepalive.beat()
        return web.json_response({"ok": True})

    # -- streaming -------------------------------------------------------------------------

    async def _stream(self) -> None:
        loop = asyncio.get_running_loop()
        next_at = loop.time()
        while True:
            next_at += FRAME_PERIOD_S
            await asyncio.sleep(max(0.0, next_at - loop.time()))
            if next_at < loop.time() - 1.0:
                next_at = loop.time()  # the machine stalled: no burst to catch up
            message = self.streamer.collect()
            answers = self._answers()
            if not self.pages:
                continue
            text = json.dumps(message, separators=(",", ":"), allow_nan=False, default=str)
            for ws in list(self.pages):
                with contextlib.suppress(ConnectionError, RuntimeError):
                    await ws.send_str(text)
                    for a in answers:
                        await ws.send_json(a)

    def _answers(self) -> list[dict[str, Any]]:
        node = self.source.node
        out = []
        while node is not None and node.answers:
            a = node.answers.popleft()
            out.append(self._keep(_answer(a.ident, a.name, a.ok, a.message)))
        return out

    async def start(self, port: int = 0) -> str:
        """Listen on 127.0.0.1 (``port`` 0: a free one) and start streaming; returns the URL."""
        # Stopping waits at most 1 s for requests in flight (aiohttp's default: 60 s).
        self._runner = web.AppRunner(
            self.app, access_log=None, handle_signals=False, shutdown_timeout=1.0
        )
        await self._runner.setup()
        site = web.TCPSite(self._runner, "127.0.0.1", port, reuse_address=True)
        await site.start()
        self.port = self._runner.addresses[0][1]
        self._task = asyncio.create_task(self._stream())
        return self.url

    async def stop(self) -> None:
        """Close every page and stop listening."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        for ws in list(self.pages):
            await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()


def _answer(ident: Any, name: str, ok: bool, message: str) -> dict[str, Any]:
    return {"type": "answer", "id": ident, "cmd": name, "ok": ok, "message": message}


def _asset(name: str) -> web.Response:
    data = resources.files("cli.web").joinpath("static", name).read_bytes()
    kind = {"html": "text/html", "js": "text/javascript", "css": "text/css"}[name.split(".")[-1]]
    return web.Response(
        body=data,
        content_type=kind,
        charset="utf-8",
        headers={"Cache-Control": "no-store", "Content-Security-Policy": CSP},
    )


CSP = "default-src 'self'; connect-src 'self'; img-src 'self' data:; frame-ancestors 'none'"
"""Nothing but this server: no CDN, no inline script, no framing by another page."""


class ServerThread:
    """The dashboard's server in a thread of its own (tests, benchmarks).

    ``drive dashboard`` runs the server in the main thread instead, and the loop in a thread.
    """

    def __init__(self, dashboard: Dashboard, port: int = 0) -> None:
        self.dashboard = dashboard
        self._port = port
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dashboard-server", daemon=True)
        self.url = ""

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self.url = self._loop.run_until_complete(self.dashboard.start(self._port))
        self._ready.set()
        self._loop.run_forever()
        self._loop.run_until_complete(self.dashboard.stop())
        self._loop.close()

    def __enter__(self) -> ServerThread:
        self._thread.start()
        if not self._ready.wait(10.0):
            raise RuntimeError("the dashboard's server did not start")
        return self

    def __exit__(self, *exc: object) -> None:
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10.0)
