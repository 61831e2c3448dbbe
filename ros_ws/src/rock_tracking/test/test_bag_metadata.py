"""metadata.yaml as rosbag2 Jazzy writes version 9 (issue 26 part 3).

Two oracles: a golden file written by hand from rosbag2's schema (``test/data/rosbag2/metadata_v9_golden.yaml``,
its header names the sources) and what rosbags' own v9 writer produces for the same topics.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from rock_msgs_py.contract import QOS_LATCHED, QOS_RELIABLE
from rock_tracking.bag.msgdef import qos_to_yaml, type_hash
from rock_tracking.bag.writer import BagWriter, build_metadata

GOLDEN = Path(__file__).parent / "data" / "rosbag2" / "metadata_v9_golden.yaml"
T0 = 1_700_000_000_000_000_000
POSE = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF = "tf2_msgs/msg/TFMessage"
#: the key order of rosbag2's YAML::convert<BagMetadata>::encode
KEYS = [
    "version",
    "storage_identifier",
    "duration",
    "starting_time",
    "message_count",
    "topics_with_message_count",
    "compression_format",
    "compression_mode",
    "relative_file_paths",
    "files",
    "custom_data",
    "ros_distro",
]


def _info(path: Path) -> dict[str, Any]:
    return yaml.safe_load(path.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]


def test_build_metadata_equals_the_golden_v9_file() -> None:
    golden = _info(GOLDEN)
    ours = build_metadata(
        [("golden_0.mcap", T0, T0 + 2_000_000_000, 3)],
        [
            ("/rock/camera_pose", POSE, qos_to_yaml(QOS_RELIABLE), type_hash(POSE), 2),
            ("/tf_static", TF, qos_to_yaml(QOS_LATCHED), type_hash(TF), 1),
        ],
    )
    assert list(ours) == KEYS == list(golden)
    assert ours == golden
    # what rosbag2's v9 decoder insists on: a sequence of mappings with string policies
    for topic in ours["topics_with_message_count"]:
        profiles = topic["topic_metadata"]["offered_qos_profiles"]
        assert isinstance(profiles, list) and all(isinstance(p["reliability"], str) for p in profiles)
    # and the YAML we write parses back to the same thing
    assert yaml.safe_load(yaml.safe_dump(ours, sort_keys=False)) == golden


def test_writer_metadata_matches_rosbags_v9_writer(tmp_path: Path) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    Pose = store.types[POSE]
    TFMessage = store.types[TF]
    H, Time, Tr, V3, Q = (
        store.types[p]
        for p in (
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
            "geometry_msgs/msg/Transform",
            "geometry_msgs/msg/Vector3",
            "geometry_msgs/msg/Quaternion",
        )
    )
    TS = store.types["geometry_msgs/msg/TransformStamped"]
    PWC = store.types["geometry_msgs/msg/PoseWithCovariance"]
    P, Pt = store.types["geometry_msgs/msg/Pose"], store.types["geometry_msgs/msg/Point"]

    def header(t: int, frame: str) -> Any:
        return H(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=frame)

    pose = Pose(
        header=header(T0, "slope"),
        pose=PWC(
            pose=P(position=Pt(x=1.0, y=2.0, z=3.0), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)), covariance=np.zeros(36)
        ),
    )
    static = TFMessage(
        transforms=[
            TS(
                header=header(T0, "survey"),
                child_frame_id="slope",
                transform=Tr(translation=V3(x=5.0, y=6.0, z=7.0), rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0)),
            )
        ]
    )
    msgs = [
        ("/rock/camera_pose", POSE, store.serialize_cdr(pose, POSE), T0),
        ("/tf_static", TF, store.serialize_cdr(static, TF), T0 + 1_000_000_000),
        ("/rock/camera_pose", POSE, store.serialize_cdr(pose, POSE), T0 + 2_000_000_000),
    ]
    qos = {"/rock/camera_pose": QOS_RELIABLE, "/tf_static": QOS_LATCHED}

    ref_dir = tmp_path / "ref"
    with Writer(ref_dir, version=9, storage_plugin=StoragePlugin.MCAP) as ref:
        conns = {}
        for name, msgtype in (("/rock/camera_pose", POSE), ("/tf_static", TF)):
            # rosbags' own parser turns the profile into its Qos objects; its writer dumps them again
            profiles = parse_qos(qos_to_yaml(qos[name]))
            conns[name] = ref.add_connection(name, msgtype, typestore=store, offered_qos_profiles=profiles)
        for name, _, data, t in msgs:
            ref.write(conns[name], t, data)

    our_dir = tmp_path / "ours"
    with BagWriter(our_dir) as w:
        for name, msgtype in (("/rock/camera_pose", POSE), ("/tf_static", TF)):
            w.add_topic(name, msgtype, qos[name])
        for name, _, data, t in msgs:
            w.write(name, bytes(data), t)

    ref_info, our_info = _info(ref_dir / "metadata.yaml"), _info(our_dir / "metadata.yaml")
    assert list(our_info) == KEYS and sorted(ref_info) == sorted(KEYS)  # rosbags sorts the keys
    for key in (
        "version",
        "storage_identifier",
        "duration",
        "starting_time",
        "message_count",
        "compression_format",
        "compression_mode",
        "custom_data",
    ):
        assert our_info[key] == ref_info[key], key
    ref_topics = {t["topic_metadata"]["name"]: t for t in ref_info["topics_with_message_count"]}
    our_topics = {t["topic_metadata"]["name"]: t for t in our_info["topics_with_message_count"]}
    assert our_topics == ref_topics
    assert [f["message_count"] for f in our_info["files"]] == [f["message_count"] for f in ref_info["files"]]
    assert our_info["ros_distro"] == "jazzy"  # rosbags writes "rosbags" here
