"""The field view's server and wire protocol without ROS or a browser (fast): control-message validation, the
CompressedImage CDR reader against rclpy's serializer, and the aiohttp server's security and back-pressure."""

from __future__ import annotations

import asyncio
import json
import socket
import time
from typing import Any

import aiohttp
import pytest

from rock_geometry.errors import ConversionError
from rock_tracking.view.protocol import (
    ControlError,
    cdr_stamp_ns,
    cdr_to_compressed,
    pack_frame,
    parse_control,
    unpack_frame,
)
from rock_tracking.view.server import COOKIE, ServerConfig, ViewServer, new_token


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("nope", "not JSON"),
        ("[]", "JSON object"),
        ('{"x": 1}', "no 'type'"),
        ('{"type": "fly"}', "unknown message type 'fly'"),
        ('{"type": "set_layer", "layer": "lava"}', "not one of joint_sets"),
        ('{"type": "set_opacity", "value": 1.5}', r"outside \[0.0, 1.0\]"),
        ('{"type": "set_opacity", "value": NaN}', "must be a number"),
        ('{"type": "set_opacity", "value": true}', "must be a number"),
        ('{"type": "query", "u": 0.5, "v": 0.5, "stamp_ns": 12}', "decimal string"),
        ('{"type": "query", "u": 0.5, "v": 0.5}', "stamp_ns"),
        ('{"type": "record", "on": 1}', "true or false"),
        ('{"type": "ping", "id": -3}', "'id'"),
        ('{"type": "note_add", "u": 0.1, "v": 0.1, "stamp_ns": "5"}', "text or choose a tag"),
        ('{"type": "note_add", "u": 0.1, "v": 0.1, "stamp_ns": "5", "tag": "gold"}', "'tag' = 'gold'"),
        ('{"type": "note_add", "u": 0.1, "v": 0.1, "stamp_ns": "5", "text": "a\\u0000b"}', "control characters"),
    ],
)
def test_malformed_control_messages_are_refused_with_the_reason(text: str, match: str) -> None:
    with pytest.raises(ControlError, match=match):
        parse_control(text)


def test_valid_control_messages() -> None:
    c = parse_control('{"type": "query", "id": 4, "u": 0.25, "v": 1, "stamp_ns": "1780300800012000000"}')
    assert (c.type, c.id, c.fields) == ("query", 4, {"u": 0.25, "v": 1.0, "stamp_ns": 1780300800012000000})
    n = parse_control('{"type": "note_add", "u": 0, "v": 0, "stamp_ns": "1", "text": " open joint ", "tag": ""}')
    assert n.fields["text"] == "open joint" and n.fields["tag"] == ""
    assert parse_control('{"type": "set_layer", "layer": "none"}').fields == {"layer": "none"}
    with pytest.raises(ControlError, match="at most 100"):
        parse_control("{" + " " * 200 + "}", max_chars=100)


def test_compressed_image_cdr_matches_rclpy() -> None:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CompressedImage

    for frame_id, fmt, data in (
        ("camera_optical", "rgb8; jpeg compressed bgr8", bytes(range(256)) * 3),
        ("", "jpeg", b""),
    ):
        for n in range(4):  # alignment of the data length after strings of every length mod 4
            msg = CompressedImage(format=fmt + " " * n, data=data)
            msg.header.frame_id = frame_id + "x" * n
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1780300800, 12_000_000 + n
            view = cdr_to_compressed(serialize_message(msg))
            assert view.stamp_ns == 1780300800_012_000_000 + n
            assert (view.frame_id, view.format, bytes(view.data)) == (msg.header.frame_id, msg.format, data)
    msg = CompressedImage(format="jpeg", data=b"\xff\xd8" * 50)
    raw = serialize_message(msg)
    for cut in (3, 11, 20, len(raw) - 1):
        with pytest.raises(ConversionError, match="topic_x"):
            cdr_to_compressed(raw[:cut], topic="topic_x")


def test_header_stamp_of_any_stamped_message() -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CameraInfo

    for msg in (CameraInfo(width=640, height=480), DiagnosticArray()):
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1780300800, 999_999_999
        raw = serialize_message(msg)
        assert cdr_stamp_ns(raw) == 1780300800_999_999_999
        with pytest.raises(ConversionError, match="camera/camera_info"):
            cdr_stamp_ns(raw[:11], topic="camera/camera_info")


def test_frame_packing_round_trip() -> None:
    meta = {"stamp_ns": "1780300800012000000", "cam_pub_ms": 1.5e12}
    got_meta, jpeg = unpack_frame(pack_frame(meta, memoryview(b"\xff\xd8jpeg\xff\xd9")))
    assert got_meta == meta and jpeg == b"\xff\xd8jpeg\xff\xd9"


# --- the server ---------------------------------------------------------------------------------------------


def _serve(token: str | None = None, on_control: Any = None, **kw: Any) -> ViewServer:
    srv = ViewServer(ServerConfig(port=0, token=token, **kw), on_control or (lambda c: {"echo": c.fields}))
    srv.start()
    return srv


async def _get(url: str, **kw: Any) -> tuple[int, str, dict[str, str]]:
    async with aiohttp.ClientSession() as s, s.get(url, allow_redirects=False, **kw) as r:
        return r.status, await r.text(), dict(r.headers)


def test_local_mode_serves_only_localhost_names() -> None:
    srv = _serve()
    try:
        base = f"http://127.0.0.1:{srv.port}"
        status, body, headers = asyncio.run(_get(base + "/"))
        assert status == 200 and "RockAR field view" in body
        assert "default-src 'none'" in headers["Content-Security-Policy"]
        assert asyncio.run(_get(base + "/static/app.js"))[0] == 200
        assert asyncio.run(_get(base + "/static/../server.py"))[0] == 404
        # a page on another name that resolves to 127.0.0.1 (DNS rebinding) is refused
        assert asyncio.run(_get(base + "/", headers={"Host": "evil.example:80"}))[0] == 403
    finally:
        srv.stop()


def test_token_mode_needs_the_token_everywhere() -> None:
    token = new_token()
    srv = _serve(token=token)
    try:
        base = f"http://127.0.0.1:{srv.port}"
        wrong = token[:-1] + ("B" if token.endswith("A") else "A")  # one character off (never the token itself)
        for path in ("/", "/static/app.js", "/ws", "/?token=" + wrong):
            status, body, _ = asyncio.run(_get(base + path))
            assert status == 403 and "token" in body, path
        status, _, headers = asyncio.run(_get(base + "/?token=" + token))
        assert status == 302 and headers["Location"] == "/" and "HttpOnly" in headers["Set-Cookie"]
        assert asyncio.run(_get(base + "/", headers={"Authorization": f"Bearer {token}"}))[0] == 200
        assert asyncio.run(_get(base + "/", cookies={COOKIE: token}))[0] == 200
        assert srv.stats.forbidden == 4
    finally:
        srv.stop()


async def _ws_session(url: str, sends: list[Any], want: int, origin: str | None = None) -> list[dict[str, Any]]:
    headers = {"Origin": origin} if origin else {}
    out: list[dict[str, Any]] = []
    async with aiohttp.ClientSession() as s, s.ws_connect(url, headers=headers) as ws:
        for m in sends:
            await (ws.send_bytes(m) if isinstance(m, bytes) else ws.send_str(m))
        while len(out) < want:
            msg = await asyncio.wait_for(ws.receive(), 10)
            if msg.type == aiohttp.WSMsgType.TEXT:
                d = json.loads(msg.data)
                if d["type"] in ("reply", "error"):
                    out.append(d)
    return out


def test_websocket_origin_and_control_errors() -> None:
    def handler(c: Any) -> dict[str, Any]:
        if c.type == "reinit":
            raise RuntimeError("tracker exploded")
        return {"got": c.type}

    srv = _serve(on_control=handler)
    try:
        url = f"http://127.0.0.1:{srv.port}/ws"
        with pytest.raises(aiohttp.WSServerHandshakeError):
            asyncio.run(_ws_session(url, [], 0, origin="http://evil.example"))
        sends = [
            "x",
            '{"type": "set_opacity", "value": 3}',
            b"\x00\x01",
            '{"type": "reinit", "id": 2}',
            '{"type": "snapshot", "id": 3}',
        ]
        got = asyncio.run(_ws_session(url, sends, 5, origin=f"http://127.0.0.1:{srv.port}"))
        errors = [m for m in got if m["type"] == "error"]
        assert len(errors) == 4
        assert any("tracker exploded" in m["reason"] and m["id"] == 2 for m in errors)  # a handler failure, worded
        assert any(m["type"] == "reply" and m["id"] == 3 and m["got"] == "snapshot" for m in got)
    finally:
        srv.stop()


def test_acked_frames_carry_their_send_time_and_an_unchanged_state_is_sent_once() -> None:
    srv = _serve()

    async def session() -> tuple[list[tuple[dict[str, Any], bytes]], list[dict[str, Any]]]:
        frames: list[tuple[dict[str, Any], bytes]] = []
        states: list[dict[str, Any]] = []
        async with aiohttp.ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{srv.port}/ws") as ws:
            while srv.n_clients < 1:
                await asyncio.sleep(0.01)
            for i in range(4):
                srv.publish({"type": "status", "n": 1})  # the same status every time: sent once
                srv.publish_frame({"stamp_ns": str(i)}, memoryview(b"\xff\xd8" + bytes([i])))
                while len(frames) <= i:
                    msg = await asyncio.wait_for(ws.receive(), 10)
                    if msg.type == aiohttp.WSMsgType.BINARY:
                        frames.append(unpack_frame(msg.data))
                        # the page's exact ack (fast path) and another spelling (validated path) both count
                        await ws.send_str('{"type":"ack"}' if i % 2 else '{"type": "ack"}')
                    else:
                        states.append(json.loads(msg.data))
            srv.publish({"type": "status", "n": 2})
            while not any(m.get("n") == 2 for m in states):
                states.append(json.loads((await asyncio.wait_for(ws.receive(), 10)).data))
        return frames, states

    try:
        t0 = time.time() * 1e3
        frames, states = asyncio.run(session())
        assert [(m["stamp_ns"], jpeg) for m, jpeg in frames] == [(str(i), b"\xff\xd8" + bytes([i])) for i in range(4)]
        assert all(t0 <= m["tx_ms"] <= time.time() * 1e3 for m, _ in frames)  # handed to the socket [wall ms]
        assert [m["n"] for m in states if m["type"] == "status"] == [1, 2]
        assert srv.stats.frames_sent == 4 and srv.stats.frames_dropped == 0, srv.stats
    finally:
        srv.stop()


def test_channels_split_the_frames_from_the_state_and_replies() -> None:
    """``?channel=frames`` (the page's frame worker) gets only frames, ``?channel=control`` everything else."""
    srv = _serve(on_control=lambda c: {"got": c.type})

    async def session() -> tuple[list[Any], list[Any]]:
        base = f"http://127.0.0.1:{srv.port}/ws"
        got_f: list[Any] = []
        got_c: list[Any] = []
        async with (
            aiohttp.ClientSession() as s,
            s.ws_connect(base + "?channel=frames") as wf,
            s.ws_connect(base + "?channel=control") as wc,
        ):
            while srv.n_clients < 2:
                await asyncio.sleep(0.01)
            srv.publish({"type": "status", "n": 1})
            srv.publish_frame({"stamp_ns": "1"}, b"\xff\xd8")
            await wc.send_str('{"type": "snapshot", "id": 5}')
            await wf.send_str('{"type": "reinit", "id": 6}')  # a control on the frames socket: refused
            while not (
                any(isinstance(m, bytes) for m in got_f)
                and any(isinstance(m, dict) and m.get("type") == "error" for m in got_f)
            ):
                msg = await asyncio.wait_for(wf.receive(), 10)
                got_f.append(msg.data if msg.type == aiohttp.WSMsgType.BINARY else json.loads(msg.data))
            while not any(m.get("id") == 5 for m in got_c):
                msg = await asyncio.wait_for(wc.receive(), 10)
                got_c.append(msg.data if msg.type == aiohttp.WSMsgType.BINARY else json.loads(msg.data))
        return got_f, got_c

    async def bad_channel() -> None:
        async with aiohttp.ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{srv.port}/ws?channel=nope"):
            pass

    try:
        got_f, got_c = asyncio.run(session())
        assert [unpack_frame(m)[0]["stamp_ns"] for m in got_f if isinstance(m, bytes)] == ["1"]
        assert not any(isinstance(m, dict) and m.get("type") == "status" for m in got_f)  # no state on it
        err = next(m for m in got_f if isinstance(m, dict) and m.get("type") == "error")
        assert err["id"] == 6 and "frames only" in err["reason"]
        assert not any(isinstance(m, bytes) for m in got_c)  # no frames on the control socket
        assert any(m.get("type") == "status" for m in got_c)
        assert any(m.get("id") == 5 and m.get("got") == "snapshot" for m in got_c)
        with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
            asyncio.run(bad_channel())
        assert exc.value.status == 400
    finally:
        srv.stop()


def test_a_stalled_client_keeps_one_frame_and_never_blocks_the_publisher() -> None:
    srv = _serve()
    try:
        s = socket.create_connection(("127.0.0.1", srv.port))
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.sendall(
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        assert b" 101 " in s.recv(1024)
        deadline = time.monotonic() + 5
        while srv.n_clients < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        frame = b"\xff" * 200_000
        t0 = time.perf_counter()
        for i in range(300):  # 60 MB offered to a client that reads nothing
            srv.publish_frame({"stamp_ns": str(i)}, frame)
        assert time.perf_counter() - t0 < 2.0  # publishing never waits for the client
        time.sleep(0.5)
        # no ack from it: after max_inflight frames every new one replaced the last in its one-frame slot
        assert srv.stats.frames_dropped >= 250, srv.stats
        assert srv.stats.frames_sent <= srv.config.max_inflight, srv.stats  # it acknowledged none
        s.close()
    finally:
        srv.stop()


def test_rockar_view_prints_the_url_and_in_remote_mode_the_token(tmp_path: Any, capsys: Any) -> None:
    import argparse
    import os

    from rockar_tools import cli_view

    args = argparse.Namespace(state_dir=str(tmp_path), print_only=True, kiosk=False)
    assert cli_view.run(args) == 2  # nothing running
    assert "not running" in capsys.readouterr().err
    (tmp_path / "view.json").write_text(json.dumps({"url": "http://127.0.0.1:8470/", "remote": False, "pid": 1 << 22}))
    assert cli_view.run(args) == 2  # its process has ended
    assert "has ended" in capsys.readouterr().err
    info = {"url": "http://10.0.0.5:8470/", "remote": True, "pid": os.getpid(), "token_file": str(tmp_path / "tok")}
    (tmp_path / "view.json").write_text(json.dumps(info))
    (tmp_path / "tok").write_text("s3cret-token\n")
    assert cli_view.run(args) == 0
    out = capsys.readouterr().out
    assert "http://10.0.0.5:8470/" in out and "s3cret-token" in out
    opener = tmp_path / "open_view.html"  # the browser gets the token from a private file, not its command line
    assert opener.stat().st_mode & 0o777 == 0o600 and "token=s3cret-token" in opener.read_text()
