"""Bag writer / reader / repair (issue 3 §3) without a ROS graph.

Oracles: rosbags (``AnyReader`` on the directory, ``rosbag2.Reader``) and
``mcap_ros2`` (which decodes with its own parser of our schema text) must read
back exactly the bytes written; rosbags' typestore gives an independent
message definition text.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from rock_msgs_py import rosenv

rosenv.apply()

from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image, Imu  # noqa: E402

from rock_geometry.errors import RockARError  # noqa: E402
from rock_msgs_py.contract import QOS_IMU, QOS_LATCHED, QOS_SENSOR, QosSpec  # noqa: E402
from rock_msgs_py.image import array_to_compressed, array_to_image  # noqa: E402
from rock_tracking.bag import (  # noqa: E402
    BagError,
    BagWriter,
    decode,
    message_definition,
    open_bag,
    qos_from_yaml,
    qos_to_yaml,
    read_camera_frames,
    repair_bag,
    scan_file,
)

T0 = 1_700_000_000_000_000_000  # log time origin [ns]


def Imu_from(data: bytes) -> Imu:
    return deserialize_message(data, Imu)


def Image_from(data: bytes) -> Image:
    return deserialize_message(data, Image)


def _imu(i: int, rng: np.random.Generator) -> bytes:
    m = Imu()
    m.header.frame_id = "imu"
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(T0 + i * 5_000_000, 1_000_000_000)
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = rng.normal(size=3).tolist()
    m.linear_acceleration.z = 9.81 + float(rng.normal())
    return serialize_message(m)


def _image(i: int, rng: np.random.Generator, w: int = 32, h: int = 24):
    arr = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    msg = array_to_image(arr, "rgb8")
    msg.header.frame_id = "camera_optical"
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(T0 + i * 33_333_333, 1_000_000_000)
    return arr, msg


def _write_session(path: Path, n_imu: int = 60, n_img: int = 10, seed: int = 0, **kw) -> dict[str, list]:
    """Write IMU + images + a latched pose; return {topic: [(log_time, bytes)]} in write order."""
    rng = np.random.default_rng(seed)
    written: dict[str, list] = {"/imu/data_raw": [], "/camera/image_raw": [], "/rock/ground_truth/camera_pose": []}
    events = [(T0 + i * 5_000_000, "imu", i) for i in range(n_imu)]
    events += [(T0 + i * 33_333_333 + 1000, "img", i) for i in range(n_img)]
    events.sort()
    with BagWriter(path, **kw) as w:
        w.add_topic("imu/data_raw", "sensor_msgs/msg/Imu", QOS_IMU)
        w.add_topic("camera/image_raw", "sensor_msgs/msg/Image", QOS_SENSOR)
        w.add_topic("rock/ground_truth/camera_pose", "geometry_msgs/msg/PoseStamped", QOS_LATCHED)
        for t, kind, i in events:
            if kind == "imu":
                data = _imu(i, rng)
                w.write("imu/data_raw", data, t)
                written["/imu/data_raw"].append((t, data))
            else:
                _, msg = _image(i, rng)
                data = serialize_message(msg)
                w.write("camera/image_raw", data, t)
                written["/camera/image_raw"].append((t, data))
                p = PoseStamped()
                p.header = msg.header
                p.header.frame_id = "slope"
                p.pose.position.x = float(i)
                p.pose.orientation.w = 1.0
                pdata = serialize_message(p)
                w.write("rock/ground_truth/camera_pose", pdata, t + 1)
                written["/rock/ground_truth/camera_pose"].append((t + 1, pdata))
    return written


def test_roundtrip_own_reader_order_and_bytes(tmp_path: Path) -> None:
    bag_dir = tmp_path / "session"
    written = _write_session(bag_dir)
    bag = open_bag(bag_dir)
    assert bag.topics == {
        "/imu/data_raw": ("sensor_msgs/msg/Imu", 60),
        "/camera/image_raw": ("sensor_msgs/msg/Image", 10),
        "/rock/ground_truth/camera_pose": ("geometry_msgs/msg/PoseStamped", 10),
    }
    msgs = list(bag.messages())
    times = [m.log_time_ns for m in msgs]
    assert times == sorted(times)
    assert bag.start_ns == T0 and bag.duration_ns == max(times) - T0
    for topic, items in written.items():
        got = [(m.log_time_ns, m.data) for m in msgs if m.topic == topic]
        assert got == items
    # relative names select too
    assert len(list(bag.messages(["camera/image_raw"]))) == 10
    assert decode(msgs[0]).header.frame_id in ("imu", "camera_optical")
    # recorded QoS comes back
    assert bag.topic_info["/imu/data_raw"].qos == QOS_IMU
    assert bag.topic_info["/rock/ground_truth/camera_pose"].qos == QOS_LATCHED


@pytest.mark.parametrize("compression", [None, "zstd"])
def test_rosbags_and_mcap_ros2_read_identical_bytes(tmp_path: Path, compression: str | None) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Reader

    bag_dir = tmp_path / "rb"
    written = _write_session(bag_dir, compression=compression, chunk_size=4096)
    expected = sorted((t, topic, d) for topic, items in written.items() for t, d in items)

    with AnyReader([bag_dir]) as reader:
        got = sorted((t, c.topic, bytes(d)) for c, t, d in reader.messages())
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        # rosbags deserializes with the schema text we stored: values must match what rclpy serialized
        conn = next(c for c in reader.connections if c.topic == "/imu/data_raw")
        first = next(reader.messages([conn]))
        imu = reader.deserialize(first[2], conn.msgtype)
        assert imu.header.frame_id == "imu"
    assert got == expected
    assert qos["/imu/data_raw"].depth == 50
    assert qos["/camera/image_raw"].reliability.name == "BEST_EFFORT"
    assert qos["/rock/ground_truth/camera_pose"].durability.name == "TRANSIENT_LOCAL"

    with Reader(bag_dir) as reader:
        got2 = sorted((t, c.topic, bytes(d)) for c, t, d in reader.messages())
        assert reader.message_count == len(expected)
    assert got2 == expected

    decoded = []
    for f in sorted(bag_dir.glob("*.mcap")):
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            decoded += [
                SimpleNamespace(schema=s, channel=c, ros_msg=m) for s, c, _, m in reader.iter_decoded_messages()
            ]
    assert len(decoded) == len(expected)
    # mcap_ros2 decodes with its own parser of our ros2msg text: the values must be what rclpy serialized
    imu_in = [Imu_from(d) for _, d in written["/imu/data_raw"]]
    imu_out = [m.ros_msg for m in decoded if m.channel.topic == "/imu/data_raw"]
    assert next(m.schema.name for m in decoded if m.channel.topic == "/imu/data_raw") == "sensor_msgs/msg/Imu"
    for a, b in zip(imu_in, imu_out):
        assert b.header.frame_id == a.header.frame_id == "imu"
        assert (b.header.stamp.sec, b.header.stamp.nanosec) == (a.header.stamp.sec, a.header.stamp.nanosec)
        assert b.angular_velocity.x == a.angular_velocity.x and b.linear_acceleration.z == a.linear_acceleration.z
    img_out = [m.ros_msg for m in decoded if m.channel.topic == "/camera/image_raw"]
    assert all(bytes(m.data) == bytes(Image_from(d).data) for m, (_, d) in zip(img_out, written["/camera/image_raw"]))
    # the raw bytes mcap sees are ours

    raw = []
    for f in sorted(bag_dir.glob("*.mcap")):
        with open(f, "rb") as fh:
            raw += [(msg.log_time, ch.topic, msg.data) for _, ch, msg in make_reader(fh).iter_messages()]
    assert sorted(raw) == expected


def _normalized_blocks(text: str) -> set[str]:
    """Message definition text -> set of blocks without comments / blank lines / spacing differences."""
    blocks = text.split("=" * 80 + "\n")
    out = set()
    for b in blocks:
        lines = []
        for line in b.splitlines():
            line = re.sub(r"\s*=\s*", "=", line.split("#", 1)[0].strip())
            if line:
                tokens = line.split()
                if len(tokens) > 2 and "=" not in line and not line.startswith("MSG:"):
                    tokens = tokens[:2]  # rosbags drops field default values; rosbag2 keeps the .msg text
                if not line.startswith("MSG:"):
                    tokens[0] = tokens[0].split("/")[-1]  # same-package types may be written unqualified
                lines.append(" ".join(tokens))
        out.add("\n".join(lines))
    return out


@pytest.mark.parametrize(
    "msgtype",
    ["sensor_msgs/msg/Imu", "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/PointCloud2"],
)
def test_message_definition_matches_rosbags_typestore(msgtype: str) -> None:
    from rosbags.typesys import Stores, get_typestore

    ref, _ = get_typestore(Stores.ROS2_JAZZY).generate_msgdef(msgtype, ros_version=2)
    mine = message_definition(msgtype)
    assert "MSG: std_msgs/Header" in mine
    assert _normalized_blocks(mine) == _normalized_blocks(ref)


def test_unknown_message_type_is_bag_error(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "b") as w:
        with pytest.raises(BagError, match="unknown message type"):
            w.add_topic("x", "no_such_pkg/msg/Nothing")
        with pytest.raises(BagError, match="not added"):
            w.write("y", b"\x00\x01\x00\x00", T0)


def test_qos_yaml_roundtrip() -> None:
    for q in (QOS_SENSOR, QOS_IMU, QOS_LATCHED, QosSpec("reliable", "volatile", 7)):
        assert qos_from_yaml(qos_to_yaml(q)) == q
    # the older integer form rosbag2 Humble wrote
    old = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 1\n"
    assert qos_from_yaml(old) == QosSpec("reliable", "transient_local", 10)
    assert qos_from_yaml("") is None


def test_split_by_size_and_duration(tmp_path: Path) -> None:
    # ~2.3 kB images at 30 Hz, split every 20 kB
    written = _write_session(tmp_path / "s", n_imu=200, n_img=30, split_size_mb=0.02, chunk_size=2048)
    bag = open_bag(tmp_path / "s")
    assert len(bag.files) >= 3
    meta = yaml.safe_load((tmp_path / "s" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == [f.name for f in bag.files]
    assert sum(f["message_count"] for f in meta["files"]) == meta["message_count"] == 260
    got = [(m.log_time_ns, m.data) for m in bag.messages(["/imu/data_raw"])]
    assert got == written["/imu/data_raw"]
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "s"]) as reader:  # rosbags follows the split files through metadata.yaml
        assert [(t, bytes(d)) for c, t, d in reader.messages() if c.topic == "/imu/data_raw"] == got

    _write_session(tmp_path / "d", n_imu=200, n_img=30, split_duration_s=0.25)
    bag = open_bag(tmp_path / "d")
    # 1 s of log time in 0.25 s files
    assert len(bag.files) == 4
    for f in bag.files:
        sub = open_bag(f)
        assert sub.duration_ns < 250_000_000
    assert bag.message_count == 260


def test_bad_bags_name_the_file(tmp_path: Path) -> None:
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_bytes(b"hello, this is not a bag at all" * 10)
    with pytest.raises(BagError, match=r"notes\.mcap.*not an MCAP"):
        open_bag(not_mcap)
    assert issubclass(BagError, RockARError)

    with pytest.raises(BagError, match="no such bag"):
        open_bag(tmp_path / "missing")

    # wrong profile: a plain MCAP written by the mcap library without 'ros2'
    from mcap.writer import Writer

    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema("foo", "jsonschema", b"{}")
        cid = w.register_channel("/foo", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    with pytest.raises(BagError, match=r"other\.mcap.*profile"):
        open_bag(other)

    # unknown schema encoding under the ros2 profile
    weird = tmp_path / "weird.mcap"
    with open(weird, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("foo/msg/Bar", "protobuf", b"\x00")
        cid = w.register_channel("/foo", "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00", 1)
        w.finish()
    with pytest.raises(BagError, match=r"weird\.mcap.*unknown schema"):
        open_bag(weird)

    # truncated file
    bag_dir = tmp_path / "t"
    _write_session(bag_dir, chunk_size=4096)
    f = next(bag_dir.glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match=r"t_0\.mcap.*truncated.*repair"):
        open_bag(bag_dir)

    # metadata.yaml missing
    (bag_dir / "metadata.yaml").unlink()
    with pytest.raises(BagError, match=r"metadata.yaml.*repair"):
        open_bag(bag_dir)

    # a directory with a metadata.yaml of another storage
    sq = tmp_path / "sqlite_bag"
    sq.mkdir()
    (sq / "metadata.yaml").write_text(
        yaml.safe_dump({"rosbag2_bagfile_information": {"version": 5, "storage_identifier": "sqlite3"}})
    )
    with pytest.raises(BagError, match=r"storage_identifier.*sqlite3"):
        open_bag(sq)


def test_repair_after_crash_recovers_completed_chunks(tmp_path: Path) -> None:
    """A copy of the files taken while the writer is still open is what a SIGKILL leaves."""
    rng = np.random.default_rng(3)
    bag_dir = tmp_path / "live"
    crash = tmp_path / "crash"
    w = BagWriter(bag_dir, chunk_size=8192, chunk_interval_s=1e9)
    w.add_topic("imu/data_raw", "sensor_msgs/msg/Imu", QOS_IMU)
    payloads = [_imu(i, rng) for i in range(400)]
    for i, d in enumerate(payloads):
        w.write("imu/data_raw", d, T0 + i * 5_000_000)
    w._stream.flush()
    shutil.copytree(bag_dir, crash)  # the writer never closed: no summary, no footer
    (crash / "metadata.yaml").unlink()  # the last metadata.yaml may be stale too
    w.close()

    with pytest.raises(BagError):
        open_bag(crash)
    scan = scan_file(next(crash.glob("*.mcap")))
    assert not scan.complete and scan.chunks >= 1
    # everything up to the last completed chunk: each chunk holds ≥ 8192 B ≈ 25 IMU messages
    assert 400 - 40 <= scan.message_count < 400
    report = repair_bag(crash)
    assert report.files[0].status == "repaired" and report.metadata_written
    bag = open_bag(crash)
    got = [m.data for m in bag.messages()]
    assert got == payloads[: len(got)] and len(got) == scan.message_count
    # rosbags reads the repaired bag too
    from rosbags.highlevel import AnyReader

    with AnyReader([crash]) as reader:
        assert sum(1 for _ in reader.messages()) == len(got)
    # a second repair changes nothing
    again = repair_bag(crash)
    assert [f.status for f in again.files] == ["ok"] and not again.metadata_written


def test_repair_truncated_mid_chunk_and_garbage_tail(tmp_path: Path) -> None:
    bag_dir = tmp_path / "g"
    written = _write_session(bag_dir, chunk_size=2048, split_duration_s=0.2)
    files = sorted(bag_dir.glob("*.mcap"))
    assert len(files) == 2
    last = files[-1]
    data = last.read_bytes()
    cut = len(data) * 2 // 3
    last.write_bytes(data[:cut] + bytes(np.random.default_rng(1).integers(0, 256, 300, dtype=np.uint8)))
    report = repair_bag(bag_dir, backup=True)
    statuses = {f.path: f.status for f in report.files}
    assert statuses[files[0].name] == "ok" and statuses[last.name] == "repaired"
    assert report.lost_bytes > 0
    assert (bag_dir / (last.name + ".broken")).is_file()
    bag = open_bag(bag_dir)
    n_written = sum(len(v) for v in written.values())
    assert 0 < bag.message_count < n_written
    # every recovered message is one that was written, at its log time
    truth = {(t, d) for items in written.values() for t, d in items}
    assert all((m.log_time_ns, m.data) in truth for m in bag.messages())


def test_read_camera_frames_raw_and_compressed(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    raw_dir, comp_dir = tmp_path / "raw", tmp_path / "comp"
    frames = []
    with BagWriter(raw_dir) as wr, BagWriter(comp_dir) as wc:
        wr.add_topic("camera/image_raw", "sensor_msgs/msg/Image", QOS_SENSOR)
        wr.add_topic("camera/camera_info", "sensor_msgs/msg/CameraInfo", QOS_SENSOR)
        wc.add_topic("camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", QOS_SENSOR)
        wc.add_topic("camera/camera_info", "sensor_msgs/msg/CameraInfo", QOS_SENSOR)
        for i in range(5):
            arr, msg = _image(i, rng, 40, 30)
            t = T0 + i * 33_333_333
            info = CameraInfo(header=msg.header, width=40, height=30)
            info.k[0] = 100.0 + i
            if i == 1:  # info recorded just before its image
                wr.write("camera/camera_info", serialize_message(info), t - 10)
            wr.write("camera/image_raw", serialize_message(msg), t)
            if i not in (1, 3):  # frame 3 has no camera_info: it gets the latest earlier one (frame 2's)
                wr.write("camera/camera_info", serialize_message(info), t + 10)
            cmsg = array_to_compressed(arr, fmt="png", encoding="rgb8")
            cmsg.header = msg.header
            wc.write("camera/image_raw/compressed", serialize_message(cmsg), t)
            wc.write("camera/camera_info", serialize_message(info), t + 10)
            frames.append((t, arr))
    for d in (raw_dir, comp_dir):
        got = list(read_camera_frames(d))
        assert len(got) == 5
        for i, ((stamp, img, info), (t, arr)) in enumerate(zip(got, frames)):
            assert stamp == t
            np.testing.assert_array_equal(img, arr)  # PNG is lossless
            expected_k = 100.0 + (2 if (d == raw_dir and i == 3) else i)
            assert info is not None and info.k[0] == expected_k
    _write_session(tmp_path / "imu_only", n_img=0)
    with pytest.raises(BagError, match="no camera frames"):
        list(read_camera_frames(tmp_path / "imu_only"))


def test_relative_names_find_namespaced_topics(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    with BagWriter(tmp_path / "ns") as w:
        w.add_topic("/robot1/camera/image_raw", "sensor_msgs/msg/Image", QOS_SENSOR)
        w.add_topic("/robot1/camera/camera_info", "sensor_msgs/msg/CameraInfo", QOS_SENSOR)
        arr, msg = _image(0, rng)
        w.write("/robot1/camera/image_raw", serialize_message(msg), T0)
        w.write("/robot1/camera/camera_info", serialize_message(CameraInfo(header=msg.header, width=32)), T0 + 1)
    bag = open_bag(tmp_path / "ns")
    assert bag.find_topics("camera/image_raw") == ["/robot1/camera/image_raw"]
    assert bag.find_topics("/camera/image_raw") == ["/camera/image_raw"]  # absolute names are taken as they are
    assert len(list(bag.messages(["camera/image_raw"]))) == 1
    (stamp, img, info), *rest = list(read_camera_frames(bag))
    assert not rest and stamp == T0 and info is not None and info.width == 32
    np.testing.assert_array_equal(img, arr)


def test_writer_refuses_existing_bag_and_bad_options(tmp_path: Path) -> None:
    _write_session(tmp_path / "a", n_imu=2, n_img=0)
    with pytest.raises(BagError, match="not an empty directory"):
        BagWriter(tmp_path / "a")
    with pytest.raises(BagError, match="compression"):
        BagWriter(tmp_path / "c", compression="lz5")
    with pytest.raises(BagError, match="split_size_mb"):
        BagWriter(tmp_path / "e", split_size_mb=0)


def test_writer_is_deterministic(tmp_path: Path) -> None:
    """The same messages give byte-identical files (rclpy's CDR padding bytes are not deterministic,
    so the payloads are serialized once)."""
    written = _write_session(tmp_path / "x", seed=9)
    events = sorted((t, topic, d) for topic, items in written.items() for t, d in items)
    types = {t: m for t, (m, _) in open_bag(tmp_path / "x").topics.items()}
    qos = {t: i.qos for t, i in open_bag(tmp_path / "x").topic_info.items()}
    for name in ("y", "z"):
        with BagWriter(tmp_path / name / "s", chunk_interval_s=1e9) as w:
            for topic in written:
                w.add_topic(topic, types[topic], qos[topic])
            for t, topic, d in events:
                w.write(topic, d, t)
    assert (tmp_path / "y" / "s" / "s_0.mcap").read_bytes() == (tmp_path / "z" / "s" / "s_0.mcap").read_bytes()
    a = [(m.topic, m.log_time_ns, m.data) for m in open_bag(tmp_path / "x").messages()]
    b = [(m.topic, m.log_time_ns, m.data) for m in open_bag(tmp_path / "y" / "s").messages()]
    assert a == b
