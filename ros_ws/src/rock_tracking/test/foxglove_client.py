"""A minimal Foxglove WebSocket client for the tests (subprotocol ``foxglove.sdk.v1``).

foxglove-sdk 0.30's server accepts only that name. Like the Foxglove app, it reads ``serverInfo`` and
``advertise``, subscribes, and decodes binary ``messageData`` frames with the advertised protobuf schema.
"""

from __future__ import annotations

import base64
import json
import struct
import time
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk 0.30 speaks this (the successor of foxglove.websocket.v1)


class FoxgloveClient:
    """Connects, tracks advertised channels, subscribes and collects messages per topic."""

    def __init__(self, url: str, **kwargs: Any) -> None:
        conn = connect(url, subprotocols=[SUBPROTOCOL], max_size=None, compression=None, **kwargs)  # type: ignore[list-item]
        self.ws: ClientConnection = conn.__enter__()
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self._sub_topic: dict[int, str] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = {}
        self._next_sub = 1

    def pump(self, timeout: float = 0.05) -> None:
        """Read whatever arrives within ``timeout`` seconds."""
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "serverInfo":
                    self.server_info = msg
                elif msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["topic"]] = ch
            elif frame[0] == 0x01:
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                topic = self._sub_topic[sub_id]
                self.messages.setdefault(topic, []).append((log_time, bytes(frame[13:])))

    def wait_channels(self, topics: list[str], timeout: float = 10.0) -> None:
        end = time.monotonic() + timeout
        while not all(t in self.channels for t in topics):
            if time.monotonic() > end:
                raise AssertionError(f"channels {topics} not advertised; got {sorted(self.channels)}")
            self.pump(0.05)

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for topic in topics:
            sid = self._next_sub
            self._next_sub += 1
            self._sub_topic[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def decode(self, topic: str, payload: bytes) -> Any:
        """A protobuf payload of ``topic`` as a message object (from the advertised schema)."""
        ch = self.channels[topic]
        assert ch["encoding"] == "protobuf", ch
        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))
        return cls.FromString(payload)

    def close(self) -> None:
        self.ws.close()
