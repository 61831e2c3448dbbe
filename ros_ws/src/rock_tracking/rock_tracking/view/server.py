"""The field view's web server: aiohttp HTTP + WebSocket on its own thread and asyncio loop (no rclpy).

:class:`ViewServer` serves the offline page (``view/static/``: HTML, CSS, JS, nothing fetched from the
network) and one WebSocket per page at ``/ws``:

- channels: ``/ws`` carries everything; ``/ws?channel=frames`` only the frames (the page's frame worker
  receives, decodes and draws them off the page's main thread) and ``/ws?channel=control`` everything but
  the frames (so a reply never waits behind a frame on one socket);
- frames: :meth:`ViewServer.publish_frame` (any thread) hands over the newest JPEG; every client has a
  one-frame slot and at most ``max_inflight`` frames unacknowledged (the page acks each frame when it
  arrives and decodes only the newest), so a slow or stalled client gets the newest frame and the older
  ones are dropped (counted), never queued in socket buffers — memory stays one frame per client whatever
  the client does;
- state: :meth:`ViewServer.publish` sends a JSON object to every client, newest per ``type`` (a client
  that lags gets the latest status, not a backlog), and only when it changed;
- control: the page's text messages are validated (:func:`rock_tracking.view.protocol.parse_control`);
  a malformed one is answered with ``{"type": "error", "reason": ...}`` and the connection stays up;
  valid ones go to the ``on_control`` callback, run on a small thread pool (it may wait for ROS service
  calls; neither this loop nor the rclpy executor blocks), and its result is the ``reply``.

Security (:class:`ServerConfig`): the node binds 127.0.0.1 unless the graph's remote switch is on.
With a ``token`` every request and WebSocket must carry it (``?token=``, ``Authorization: Bearer``, or
the HttpOnly cookie the page gets once the token was given), else 403 and nothing else; the token is
compared in constant time and never logged (no access log: URLs may hold it).  Local mode checks the
``Host`` header (DNS rebinding); the WebSocket's ``Origin`` must be the page's own; request bodies,
WebSocket messages and the number of clients are bounded.
"""

from __future__ import annotations

import asyncio
import collections
import functools
import json
import secrets
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from rock_geometry.threads import set_native_name
from rock_tracking.view.protocol import Control, ControlError, pack_frame, parse_control

STATIC_DIR = Path(__file__).resolve().parent / "static"
#: the files the page consists of (nothing else is served)
STATIC_FILES = {
    "index.html": "text/html",
    "app.js": "text/javascript",
    "frames.js": "text/javascript",
    "style.css": "text/css",
}
COOKIE = "rockar_view"
#: the WebSocket's ``?channel=``: what it carries (frames, control = state + replies + the page's controls)
CHANNELS = {"all": (True, True), "frames": (True, False), "control": (False, True)}
_ACK = '{"type":"ack"}'  # what the page sends per frame (any other spelling takes the validated path)
_LOCAL_HOSTS = ("127.0.0.1", "localhost", "[::1]")
_SECURITY_HEADERS = {
    # offline by construction: the page may load nothing but its own files and talk only to this server
    "Content-Security-Policy": (
        "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
        "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
    ),
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}


@dataclass
class ServerConfig:
    """Where and how the view is served.

    host: interface to bind (127.0.0.1 unless remote); port: TCP port (0 = any free port);
    token: access token every request must carry (None = none needed: local mode only);
    max_request_bytes: largest request body [B]; max_ws_message_bytes: largest page message [B];
    max_clients: pages connected at once; control_threads: control messages handled at once;
    max_inflight: frames sent to a page before it acknowledges one (``{"type": "ack"}`` per frame that reached
    its script): the socket buffers never fill with old frames, and a stalled page gets none."""

    host: str = "127.0.0.1"
    port: int = 8470
    token: str | None = None
    static_dir: Path = STATIC_DIR
    max_request_bytes: int = 16 * 1024
    max_ws_message_bytes: int = 4096
    max_clients: int = 8
    control_threads: int = 4
    max_pending_controls: int = 16
    send_timeout_s: float = 10.0
    max_inflight: int = 2


@dataclass
class ServerStats:
    """Counters of the server (read by the node's diagnostics)."""

    clients: int = 0
    frames_in: int = 0
    frames_sent: int = 0
    frames_dropped: int = 0  # replaced in a client's slot before it was sent (a slow client)
    controls: int = 0
    bad_controls: int = 0
    forbidden: int = 0
    rejected_clients: int = 0


#: a frame waiting to be sent: its header fields and the JPEG bytes (never copied before the send)
_Frame = tuple[dict[str, Any], bytes | memoryview]


@dataclass(eq=False)  # identity hash: clients live in a set
class _Client:
    ws: web.WebSocketResponse
    wake: asyncio.Event = field(default_factory=asyncio.Event)
    frame: _Frame | None = None
    state: dict[str, str] = field(default_factory=dict)  # newest JSON text per message type
    replies: collections.deque[str] = field(default_factory=lambda: collections.deque(maxlen=64))
    pending: int = 0
    inflight: int = 0  # frames sent and not yet acknowledged by the page
    frames: bool = True  # this socket gets the frames (channel all / frames)
    control: bool = True  # this socket gets the state and replies and may send controls (channel all / control)


class ViewServer:
    """aiohttp app on its own thread; see the module docstring.

    ``on_control(control) -> dict`` handles a validated page message (raise :class:`ControlError` or
    any exception for a failure: its text is the reply's reason); ``log(msg)`` reports problems (never
    with the token)."""

    def __init__(
        self,
        config: ServerConfig,
        on_control: Callable[[Control], dict[str, Any]],
        log: Callable[[str], None] = lambda s: None,
        on_connect: Callable[[], list[dict[str, Any]]] | None = None,
    ) -> None:
        self.config = config
        self.on_control = on_control
        self.on_connect = on_connect
        self.log = log
        self.stats = ServerStats()
        self._clients: set[_Client] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._pool = ThreadPoolExecutor(max_workers=config.control_threads, thread_name_prefix="view_ctl")
        self.port = config.port
        self._latest_state: dict[str, str] = {}
        # what the node thread hands to the loop: one frame slot and the newest state per type, so a starved loop
        # never queues callbacks holding frames (memory stays bounded whatever the load)
        self._handoff = threading.Lock()
        self._next_frame: _Frame | None = None
        self._next_state: dict[str, str] = {}
        self._scheduled = False
        self._static = {name: (config.static_dir / name).read_bytes() for name in STATIC_FILES}

    # --- lifecycle -------------------------------------------------------------------
    def start(self, timeout: float = 10.0) -> int:
        """Start the server thread; returns the bound port.  OSError when the address is taken."""
        self._thread = threading.Thread(target=self._run, name="field_view_http", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError(f"field view server did not start within {timeout} s")
        if self._error is not None:
            raise self._error
        return self.port

    def stop(self, timeout: float = 5.0) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and loop.is_running():
            loop.call_soon_threadsafe(stop.set)
        if self._thread is not None:
            self._thread.join(timeout)
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _run(self) -> None:
        set_native_name()  # `top -H` and per-thread CPU tell the server's loop from the executor
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:  # start-up failure: hand it to start()
            self._error = exc
            self._ready.set()
        finally:
            loop.close()

    async def _serve(self) -> None:
        self._stop = asyncio.Event()
        app = web.Application(middlewares=[self._guard], client_max_size=self.config.max_request_bytes)
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._static_file)
        app.router.add_get("/ws", self._websocket)
        runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await runner.setup()
        site = web.TCPSite(runner, self.config.host, self.config.port, reuse_address=True)
        await site.start()
        server = site._server  # the asyncio server: the port really bound (port 0 = any free one)
        socks = getattr(server, "sockets", None) or []
        if socks:
            self.port = int(socks[0].getsockname()[1])
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            for c in list(self._clients):
                await c.ws.close()
            await runner.cleanup()

    # --- thread-safe publishing ---------------------------------------------------------
    def publish_frame(self, meta: dict[str, Any], jpeg: bytes | memoryview) -> None:
        """Hand the newest frame to every client (called from any thread; never blocks; ``jpeg`` is sent as it is
        then, so its bytes must not change)."""
        loop = self._loop
        self.stats.frames_in += 1
        if loop is None or not self._clients:
            return
        data = (meta, jpeg)  # packed per client when sent (with the send time); nothing copied on this thread
        with self._handoff:
            if self._next_frame is not None:
                self.stats.frames_dropped += 1  # the loop had not taken the previous one yet
            self._next_frame = data
            if self._scheduled:
                return
            self._scheduled = True
        loop.call_soon_threadsafe(self._take)

    def publish(self, message: dict[str, Any]) -> None:
        """Send a JSON state message to every client; the newest per ``type`` wins for a lagging client."""
        text = json.dumps(message, separators=(",", ":"), allow_nan=False, default=str)
        kind = str(message.get("type", ""))
        if self._latest_state.get(kind) == text:
            return  # every client has it already (a new one gets _latest_state): no send, no loop wake-up
        self._latest_state[kind] = text  # plain dict assignment: atomic under the GIL
        loop = self._loop
        if loop is None or not self._clients:
            return
        with self._handoff:
            self._next_state[kind] = text
            if self._scheduled:
                return
            self._scheduled = True
        loop.call_soon_threadsafe(self._take)

    @property
    def n_clients(self) -> int:
        return len(self._clients)

    def _take(self) -> None:
        with self._handoff:
            frame, self._next_frame = self._next_frame, None
            state, self._next_state = self._next_state, {}
            self._scheduled = False
        for kind, text in state.items():
            self._set_state(kind, text)
        if frame is not None:
            self._set_frame(frame)

    def _set_frame(self, data: _Frame) -> None:
        for c in self._clients:
            if not c.frames:
                continue
            if c.frame is not None:
                self.stats.frames_dropped += 1
            c.frame = data
            c.wake.set()

    def _set_state(self, kind: str, text: str) -> None:
        for c in self._clients:
            if not c.control:
                continue
            c.state[kind] = text
            c.wake.set()

    # --- HTTP ----------------------------------------------------------------------------
    def _authorised(self, request: web.Request) -> bool:
        token = self.config.token
        if token is None:
            return True
        given = [
            request.query.get("token", ""),
            request.cookies.get(COOKIE, ""),
            request.headers.get("Authorization", "").removeprefix("Bearer ").strip(),
        ]
        return any(g and secrets.compare_digest(g.encode(), token.encode()) for g in given)

    @web.middleware
    async def _guard(self, request: web.Request, handler: Callable[[web.Request], Any]) -> web.StreamResponse:
        if self.config.token is None:
            host = request.host.rsplit(":", 1)[0] if not request.host.endswith("]") else request.host
            if host not in _LOCAL_HOSTS:  # a page on another name reaching 127.0.0.1: DNS rebinding
                self.stats.forbidden += 1
                return web.Response(status=403, text="forbidden: the field view answers only on localhost")
        if not self._authorised(request):
            self.stats.forbidden += 1
            return web.Response(
                status=403, text="forbidden: this field view needs its access token (run `rockar view` on the tablet)"
            )
        if request.method not in ("GET", "HEAD"):
            return web.Response(status=405, text="only GET")
        resp: web.StreamResponse = await handler(request)
        if not resp.prepared:
            resp.headers.update(_SECURITY_HEADERS)
        return resp

    async def _index(self, request: web.Request) -> web.StreamResponse:
        if self.config.token is not None and request.query.get("token"):
            # keep the token out of the address bar and the history: a cookie for this page, then "/"
            resp = web.HTTPFound("/")
            resp.set_cookie(COOKIE, self.config.token, httponly=True, samesite="Strict", path="/")
            resp.headers.update(_SECURITY_HEADERS)
            raise resp
        return web.Response(body=self._static["index.html"], content_type="text/html", charset="utf-8")

    async def _static_file(self, request: web.Request) -> web.StreamResponse:
        name = request.match_info["name"]
        if name not in STATIC_FILES:
            return web.Response(status=404, text=f"not found: {name}")
        return web.Response(body=self._static[name], content_type=STATIC_FILES[name], charset="utf-8")

    # --- WebSocket -------------------------------------------------------------------------
    def _origin_ok(self, request: web.Request) -> bool:
        origin = request.headers.get("Origin")
        if origin is None:
            return True  # not a browser (no cross-site request possible); the token still applies
        return origin in (f"http://{request.host}", f"https://{request.host}")

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        if not self._origin_ok(request):
            self.stats.forbidden += 1
            return web.Response(status=403, text="forbidden: WebSocket from another origin")
        channel = request.query.get("channel", "all")
        if channel not in CHANNELS:
            return web.Response(status=400, text=f"unknown channel {channel!r}; use one of {sorted(CHANNELS)}")
        frames, control = CHANNELS[channel]
        # at most max_clients sockets of each kind (a page with a frame worker has one of each)
        n_frames, n_control = sum(c.frames for c in self._clients), sum(c.control for c in self._clients)
        if (frames and n_frames >= self.config.max_clients) or (control and n_control >= self.config.max_clients):
            self.stats.rejected_clients += 1
            return web.Response(status=503, text=f"too many viewers (at most {self.config.max_clients})")
        # compress=False: frames are JPEG already; permessage-deflate (which browsers offer) only burns CPU
        ws = web.WebSocketResponse(max_msg_size=self.config.max_ws_message_bytes, heartbeat=10.0, compress=False)
        await ws.prepare(request)
        client = _Client(ws, frames=frames, control=control)
        if control:
            client.state.update(self._latest_state)
            if self.on_connect is not None:
                for m in self.on_connect():
                    client.replies.append(json.dumps(m, separators=(",", ":"), default=str))
        client.wake.set()
        self._clients.add(client)
        self.stats.clients = len(self._clients)
        sender = asyncio.ensure_future(self._sender(client))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    self._on_text(client, msg.data)
                elif msg.type == WSMsgType.BINARY:
                    self._error_to(client, None, "binary messages are not accepted; send JSON text")
                elif msg.type == WSMsgType.ERROR:
                    self.log(f"field view: a WebSocket closed with an error ({ws.exception()})")
        finally:
            self._clients.discard(client)
            self.stats.clients = len(self._clients)
            sender.cancel()
        return ws

    def _error_to(self, client: _Client, mid: int | None, reason: str) -> None:
        self.stats.bad_controls += 1
        client.replies.append(json.dumps({"type": "error", "id": mid, "reason": reason}))
        client.wake.set()

    def _on_text(self, client: _Client, text: str) -> None:
        if text == _ACK:  # one per frame: skip the JSON parse and validation for the page's own exact ack
            self.stats.controls += 1
            self._acked(client)
            return
        try:
            ctl = parse_control(text, self.config.max_ws_message_bytes)
        except ControlError as exc:
            self._error_to(client, None, str(exc))
            return
        if not client.control and ctl.type != "ack":
            self._error_to(client, ctl.id, f"{ctl.type}: this socket carries frames only; send controls on /ws")
            return
        if client.pending >= self.config.max_pending_controls:
            self._error_to(client, ctl.id, "too many requests at once; wait for the answers")
            return
        self.stats.controls += 1
        if ctl.type == "ack":  # a frame reached the page: it may have the next one
            self._acked(client)
            return
        if ctl.type == "ping":
            client.replies.append(json.dumps({"type": "reply", "id": ctl.id, "ok": True, "what": "ping"}))
            client.wake.set()
            return
        client.pending += 1
        loop = asyncio.get_running_loop()
        fut = loop.run_in_executor(self._pool, self._handle, ctl, time.perf_counter(), time.time_ns() / 1e6)
        fut.add_done_callback(functools.partial(self._answered, client))

    def _acked(self, client: _Client) -> None:
        client.inflight = max(0, client.inflight - 1)
        client.wake.set()

    def _handle(self, ctl: Control, t_in: float | None = None, rx_ms: float | None = None) -> str:
        """Run ``on_control`` (a pool thread); the reply's ``ms`` is the handler's time, ``wait_ms`` the wait for a
        pool thread since the message was read (``t_in``, ``time.perf_counter`` [s]); ``rx_ms`` / ``done_ms``: when
        the message was read / answered [wall ms] (the bench splits a query's round trip at them)."""
        t0 = time.perf_counter()
        try:
            result = self.on_control(ctl)
            out = {"type": "reply", "id": ctl.id, "what": ctl.type, "ok": True, **result}
        except ControlError as exc:
            out = {"type": "error", "id": ctl.id, "what": ctl.type, "reason": str(exc)}
        except Exception as exc:  # a handler bug must not take the view down: report it in plain words
            self.log(f"field view: {ctl.type} failed: {exc!r}")
            out = {"type": "error", "id": ctl.id, "what": ctl.type, "reason": f"{ctl.type} failed: {exc}"}
        out["ms"] = round((time.perf_counter() - t0) * 1e3, 2)
        if t_in is not None:
            out["wait_ms"] = round((t0 - t_in) * 1e3, 2)
        if rx_ms is not None:
            out["rx_ms"], out["done_ms"] = rx_ms, time.time_ns() / 1e6
        return json.dumps(out, separators=(",", ":"), default=str)

    def _answered(self, client: _Client, fut: asyncio.Future[str]) -> None:
        client.pending -= 1
        text = fut.result()  # _handle never raises: its failures are error replies
        if json.loads(text).get("type") == "error":
            self.stats.bad_controls += 1
        client.replies.append(text)
        client.wake.set()

    async def _sender(self, client: _Client) -> None:
        ws = client.ws
        timeout = self.config.send_timeout_s
        try:
            while not ws.closed:
                await client.wake.wait()
                client.wake.clear()
                while client.replies:
                    await asyncio.wait_for(ws.send_str(client.replies.popleft()), timeout)
                if client.state:
                    state, client.state = client.state, {}
                    for text in state.values():
                        await asyncio.wait_for(ws.send_str(text), timeout)
                if client.frame is not None and client.inflight < self.config.max_inflight:
                    (meta, jpeg), client.frame = client.frame, None
                    client.inflight += 1
                    # tx_ms: handed to the socket [wall ms] (the bench splits the view's latency at it)
                    data = pack_frame({**meta, "tx_ms": time.time_ns() / 1e6}, jpeg)
                    await asyncio.wait_for(ws.send_bytes(data), timeout)
                    self.stats.frames_sent += 1
        except (TimeoutError, ConnectionError, RuntimeError):
            await ws.close()  # a client that takes more than send_timeout_s for one message is let go
        except asyncio.CancelledError:
            pass


def new_token() -> str:
    """A random access token (URL-safe, 256 bits)."""
    return secrets.token_urlsafe(32)
