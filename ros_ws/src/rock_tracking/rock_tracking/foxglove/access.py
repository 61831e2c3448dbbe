"""Who may connect to the Foxglove bridge: loopback by default, a token when remote (DESIGN.md §5).

``foxglove-sdk``'s WebSocket server has no authentication of its own (it offers TLS, not tokens).  So:

- by default the SDK server binds ``127.0.0.1`` and nothing else listens;
- only the graph's one remote switch (:func:`rock_msgs_py.rosenv.remote_requested`: ``ROCKAR_REMOTE=1``,
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` or ``ROS_STATIC_PEERS``) opens it, and then the SDK server still
  binds loopback on a free port, while :class:`TokenRelay` listens on the remote address: it accepts a
  WebSocket upgrade only with the token (``ws://HOST:PORT/?token=TOKEN``, or an ``Authorization: Bearer``
  header), compared in constant time, answers anything else ``401`` before any Foxglove byte is sent, and
  then relays frames both ways unchanged.

The token comes from ``ROCKAR_FOXGLOVE_TOKEN`` or the ``token_file`` parameter; when neither is set a
random one is made and written (mode 0600) to the token file, so the operator can read it.
"""

from __future__ import annotations

import asyncio
import hmac
import os
import secrets
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from http import HTTPStatus
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

from rock_geometry.errors import ConfigError
from rock_msgs_py.rosenv import remote_requested
from rock_tracking.foxglove.bridge import SUBPROTOCOL

LOOPBACK = "127.0.0.1"
TOKEN_ENV = "ROCKAR_FOXGLOVE_TOKEN"
MIN_TOKEN_CHARS = 16


@dataclass(frozen=True)
class Binding:
    """Where the SDK server listens, and the token relay in front of it when remote.

    ``sdk_host`` / ``sdk_port``: the SDK server (always loopback; port 0 = any free one when relayed);
    ``relay_host`` / ``relay_port``: the token relay, or ``None`` when the bridge is loopback-only;
    ``token``: the token the relay asks for ("" when none).
    """

    sdk_host: str
    sdk_port: int
    relay_host: str | None
    relay_port: int | None
    token: str

    @property
    def remote(self) -> bool:
        return self.relay_host is not None


def load_token(env: Mapping[str, str], token_file: str) -> str:
    """The remote token: ``$ROCKAR_FOXGLOVE_TOKEN``, else ``token_file`` (made with a random token if absent)."""
    token = env.get(TOKEN_ENV, "").strip()
    if not token and token_file:
        path = Path(token_file).expanduser()
        if path.exists():
            token = path.read_text().strip()
        else:
            token = secrets.token_urlsafe(24)
            path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write(token + "\n")
    if len(token) < MIN_TOKEN_CHARS:
        where = f"${TOKEN_ENV}" if env.get(TOKEN_ENV) else f"token_file {token_file!r}" if token_file else "nothing"
        raise ConfigError(
            f"foxglove_bridge: remote viewing needs a token of at least {MIN_TOKEN_CHARS} characters, got "
            f"{len(token)} from {where}; set {TOKEN_ENV} or the token_file parameter (a missing file is created "
            "with a random token)"
        )
    return token


def plan_binding(env: Mapping[str, str], port: int, remote_bind: str, token_file: str) -> Binding:
    """Decide the listening sockets from the remote switch (see the module docstring).

    ``port``: the port clients connect to; ``remote_bind``: the relay's address when remote (``0.0.0.0``).
    """
    if not remote_requested(dict(env)):
        return Binding(LOOPBACK, port, None, None, "")
    return Binding(LOOPBACK, 0, remote_bind, port, load_token(env, token_file))


def _offered_token(request: Request) -> str:
    query = parse_qs(urlsplit(request.path).query)
    if query.get("token"):
        return query["token"][0]
    auth = request.headers.get("Authorization", "")
    return auth[7:].strip() if auth.lower().startswith("bearer ") else ""


class TokenRelay:
    """A token-checking WebSocket relay in front of a loopback Foxglove server, run in its own thread.

    Args:
        host, port: where remote clients connect (port 0 = a free one: :attr:`port`).
        upstream_port: the SDK server's port on 127.0.0.1.
        token: the token a client must present.
    """

    def __init__(self, host: str, port: int, upstream_port: int, token: str) -> None:
        self._token = token.encode()
        self._upstream = f"ws://{LOOPBACK}:{upstream_port}/"
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self.rejected = 0
        self.port = port
        self._thread = threading.Thread(target=self._run, args=(host, port), name="foxglove-token-relay", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise ConfigError(f"foxglove_bridge: cannot listen on {host}:{port}: {self._error}") from self._error

    def _check(self, connection: ServerConnection, request: Request) -> Response | None:
        if hmac.compare_digest(_offered_token(request).encode(), self._token):
            return None
        self.rejected += 1
        return connection.respond(HTTPStatus.UNAUTHORIZED, "foxglove_bridge: a valid ?token= is required\n")

    async def _pipe(self, client: ServerConnection) -> None:
        try:
            async with connect(
                self._upstream, subprotocols=[Subprotocol(SUBPROTOCOL)], max_size=None, compression=None
            ) as up:

                async def down() -> None:
                    async for m in up:
                        await client.send(m)

                async def upward() -> None:
                    async for m in client:
                        await up.send(m)

                tasks = [asyncio.ensure_future(down()), asyncio.ensure_future(upward())]
                _, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
                for t in pending:
                    t.cancel()
        except (ConnectionClosed, OSError):
            pass

    async def _main(self, host: str, port: int) -> None:
        self._stop = asyncio.Event()
        try:
            server = await serve(
                self._pipe,
                host,
                port,
                subprotocols=[Subprotocol(SUBPROTOCOL)],
                process_request=self._check,
                max_size=None,
                compression=None,
            )
        except OSError as exc:
            self._error = exc
            self._ready.set()
            return
        self.port = int(server.sockets[0].getsockname()[1])
        self._ready.set()
        async with server:
            await self._stop.wait()

    def _run(self, host: str, port: int) -> None:
        self._loop.run_until_complete(self._main(host, port))

    def stop(self) -> None:
        """Close the relay and every relayed connection."""
        stop = self._stop
        if stop is not None and self._loop.is_running():
            self._loop.call_soon_threadsafe(stop.set)
        self._thread.join(5.0)
