"""The Foxglove WebSocket server of the ``foxglove_bridge`` node (pure: no rclpy).

:class:`FoxgloveBridge` owns one ``foxglove-sdk`` WebSocket server with its own SDK ``Context``, the
channels (created on first use, one per topic) and the latest message of each *latched* channel (maps,
template edges, static transforms).  The subprotocol is ``foxglove.sdk.v1``: the SDK 0.30 speaks it in
place of ``foxglove.websocket.v1`` (same framing) and refuses the old name.  The SDK has no latching, so a
client that subscribes to a latched channel gets its latest message re-sent at the next
:meth:`FoxgloveBridge.poll`.  :meth:`FoxgloveBridge.subscribed` tells the node whether anyone listens, so
nothing is encoded for nobody.

Channel kinds (Foxglove schemas): ``image`` (``foxglove.CompressedImage``), ``pose`` (``PoseInFrame``),
``tf`` (``FrameTransforms``), ``cloud`` (``PointCloud``), ``scene`` (``SceneUpdate``); and raw ROS 2
messages (schema encoding ``ros2msg``, message encoding ``cdr``) passed through unchanged with
:meth:`FoxgloveBridge.log_cdr` — the Foxglove app decodes those itself (the diagnostics).
"""

from __future__ import annotations

import threading
from typing import Any

import foxglove
from foxglove import Context, Schema
from foxglove.channels import (
    CompressedImageChannel,
    FrameTransformsChannel,
    PointCloudChannel,
    PoseInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.websocket import ChannelView, Client, ServerListener

from rock_geometry.errors import ConfigError

SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk 0.30 speaks this (the successor of foxglove.websocket.v1)
# Any: each SDK channel class has its own message type; a topic's kind picks the class at run time.
CHANNEL_KINDS: dict[str, Any] = {
    "image": CompressedImageChannel,
    "pose": PoseInFrameChannel,
    "tf": FrameTransformsChannel,
    "cloud": PointCloudChannel,
    "scene": SceneUpdateChannel,
}


class FoxgloveBridge(ServerListener):
    """A Foxglove WebSocket server with per-topic channels and latched re-sends.

    Args:
        host: address the server binds (loopback unless the remote switch is on: :mod:`.access`).
        port: TCP port; 0 picks a free one (:attr:`port` tells which).
        name: server name shown by the Foxglove app.
        message_backlog_size: outgoing messages buffered per client before the oldest data is dropped.
    """

    def __init__(
        self, host: str = "127.0.0.1", port: int = 8765, name: str = "rockar", message_backlog_size: int = 256
    ) -> None:
        self.context = Context()
        self._lock = threading.Lock()
        self._channels: dict[str, Any] = {}
        self._kinds: dict[str, str] = {}
        self._subscribers: dict[int, set[int]] = {}  # channel id -> client ids
        self._topic_of: dict[int, str] = {}
        self._latched: dict[str, tuple[Any, int]] = {}  # topic -> (message, log time [ns])
        self._resend: set[str] = set()
        try:
            self.server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                context=self.context,
                server_listener=self,
                message_backlog_size=message_backlog_size,
            )
        except RuntimeError as exc:  # the SDK's FoxgloveError, e.g. the port is taken
            raise ConfigError(
                f"foxglove_bridge: cannot listen on {host}:{port}: {exc}; stop what uses the port or set the "
                "port parameter"
            ) from exc
        self.host = host

    @property
    def port(self) -> int:
        """The TCP port the server listens on."""
        return int(self.server.port)

    # --- SDK listener callbacks (SDK threads) --------------------------------------------
    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self._subscribers.setdefault(int(channel.id), set()).add(int(client.id))
            topic = self._topic_of.get(int(channel.id))
            if topic in self._latched:
                self._resend.add(topic)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self._subscribers.get(int(channel.id), set()).discard(int(client.id))

    # --- channels ------------------------------------------------------------------------------
    def _channel(self, topic: str, kind: str, schema: Schema | None = None) -> Any:
        ch = self._channels.get(topic)
        if ch is not None:
            if self._kinds[topic] != kind:
                raise ValueError(f"foxglove topic {topic!r} is a {self._kinds[topic]} channel, not {kind}")
            return ch
        if kind == "cdr":
            ch = foxglove.Channel(topic, schema=schema, message_encoding="cdr", context=self.context)
        elif kind in CHANNEL_KINDS:
            ch = CHANNEL_KINDS[kind](topic, context=self.context)
        else:
            raise ValueError(f"unknown foxglove channel kind {kind!r}; use one of {sorted(CHANNEL_KINDS)} or cdr")
        with self._lock:
            self._channels[topic] = ch
            self._kinds[topic] = kind
            self._topic_of[int(ch.id())] = topic
        return ch

    def advertise(self, topic: str, kind: str) -> None:
        """Create (advertise) the channel of ``topic`` now, before its first message."""
        self._channel(topic, kind)

    def subscribed(self, topic: str) -> bool:
        """True while at least one client subscribes to ``topic``."""
        ch = self._channels.get(topic)
        if ch is None:
            return False
        with self._lock:
            return bool(self._subscribers.get(int(ch.id())))

    def log(self, topic: str, kind: str, message: Any, stamp_ns: int, latched: bool = False) -> None:
        """Send ``message`` (a Foxglove message of ``kind``) on ``topic``, stamped ``stamp_ns`` [ns].

        ``latched``: keep it and re-send it to each client that subscribes later.
        """
        ch = self._channel(topic, kind)
        if latched:
            with self._lock:
                self._latched[topic] = (message, int(stamp_ns))
        ch.log(message, log_time=int(stamp_ns))

    def log_cdr(self, topic: str, msgtype: str, definition: str, data: bytes, stamp_ns: int) -> None:
        """Pass a serialised ROS 2 message through: schema ``msgtype`` (``pkg/msg/Type``) in ``ros2msg``."""
        schema = Schema(name=msgtype, encoding="ros2msg", data=definition.encode())
        self._channel(topic, "cdr", schema).log(bytes(data), log_time=int(stamp_ns))

    def poll(self) -> int:
        """Re-send latched messages to channels that got a new subscriber; returns how many were sent."""
        with self._lock:
            todo = [(t, *self._latched[t]) for t in self._resend if t in self._latched]
            self._resend.clear()
        for topic, message, stamp in todo:
            self._channels[topic].log(message, log_time=stamp)
        return len(todo)

    def stop(self) -> None:
        """Stop the server (clients are disconnected)."""
        self.server.stop()
