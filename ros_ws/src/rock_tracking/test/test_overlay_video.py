"""``rockar overlay-video`` on a tiny bag written here: frames + camera_info + ground-truth and tracked poses
+ a recorded map layer -> an MP4 with one frame per camera frame, the pose source said, the registration
error of the tracked pose reported."""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from rock_msgs_py import rosenv

rosenv.apply()

from rclpy.serialization import serialize_message  # noqa: E402

from rock_geometry.camera import PinholeCamera  # noqa: E402
from rock_msgs_py import contract as C  # noqa: E402
from rock_msgs_py.camera_msgs import camera_to_info  # noqa: E402
from rock_msgs_py.image import array_to_image  # noqa: E402
from rock_msgs_py.pointcloud import map_cloud_to_msg  # noqa: E402
from rock_msgs_py.pose_msgs import matrix_to_pose_cov_stamped, matrix_to_pose_stamped  # noqa: E402

CAM = PinholeCamera(160, 120, [[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
T0 = 1_700_000_000_000_000_000
N = 8


def write_bag(path, tracked: bool) -> None:
    from rock_tracking.bag import BagWriter

    u, v = np.meshgrid(np.linspace(-1.5, 1.5, 120), np.linspace(-1.0, 1.0, 80))
    xyz = np.column_stack([u.ravel(), v.ravel(), np.full(u.size, 5.0)]).astype(np.float32)
    with BagWriter(path) as w:
        w.add_topic(C.TOPIC_IMAGE, "sensor_msgs/msg/Image", C.QOS_SENSOR)
        w.add_topic(C.TOPIC_CAMERA_INFO, "sensor_msgs/msg/CameraInfo", C.QOS_SENSOR)
        w.add_topic(C.TOPIC_GT_POSE, "geometry_msgs/msg/PoseStamped", C.QOS_RELIABLE)
        w.add_topic(C.TOPIC_MAP_PLANAR, "sensor_msgs/msg/PointCloud2", C.QOS_LATCHED)
        if tracked:
            w.add_topic(C.TOPIC_CAMERA_POSE, "geometry_msgs/msg/PoseWithCovarianceStamped", C.QOS_RELIABLE)
        sus = np.linspace(0, 1, len(xyz), dtype=np.float32)
        w.write(C.TOPIC_MAP_PLANAR, serialize_message(map_cloud_to_msg(xyz, None, "slope", T0, susceptibility=sus)), T0)
        for k in range(N):
            s = T0 + k * 33_333_333
            T = np.eye(4)
            T[0, 3] = 0.02 * k
            img = np.full((120, 160, 3), 80 + k, np.uint8)
            w.write(
                C.TOPIC_IMAGE, serialize_message(array_to_image(img, "rgb8", stamp=s, frame_id="camera_optical")), s
            )
            w.write(C.TOPIC_CAMERA_INFO, serialize_message(camera_to_info(CAM, s)), s)
            w.write(C.TOPIC_GT_POSE, serialize_message(matrix_to_pose_stamped(T, s, "slope")), s)
            if tracked and k != 3:  # frame 3: the tracker gave no pose
                Tt = T.copy()
                Tt[0, 3] += 0.01  # 1 cm off: 150 px * 0.01 m / 5 m = 0.3 px
                msg = matrix_to_pose_cov_stamped(Tt, np.eye(6) * 1e-4, s, "slope")
                w.write(C.TOPIC_CAMERA_POSE, serialize_message(msg), s + 20_000_000)


def run_video(bag, out, **kw) -> int:
    from rockar_tools import overlay_video

    p = argparse.ArgumentParser()
    overlay_video.add_arguments(p)
    argv = [str(bag), "--out", str(out), "--layers", "planar"]
    for k, v in kw.items():
        argv += [f"--{k}", str(v)]
    return overlay_video.run(p.parse_args(argv))


def count_frames(path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n


def test_video_with_tracked_pose_reports_registration(tmp_path, capsys) -> None:
    write_bag(tmp_path / "bag", tracked=True)
    assert run_video(tmp_path / "bag", tmp_path / "out.mp4") == 0
    text = capsys.readouterr().out
    assert "tracked pose" in text
    assert f"{N} frames, {N - 1} with the map, 1 plain" in text
    assert "registration error of the tracked pose" in text
    med = float(text.split("registration error")[1].split("median ")[1].split(" px")[0])
    assert abs(med - 0.3) < 0.05
    assert count_frames(tmp_path / "out.mp4") == N
    from rock_tracking.video import moov_before_mdat, video_codec

    # H.264 yuv420p with the index first: plays in browsers (issue 26), unlike OpenCV's mp4v
    assert video_codec(tmp_path / "out.mp4") == ("h264", "yuv420p") and moov_before_mdat(tmp_path / "out.mp4")


def test_video_falls_back_to_ground_truth_and_errors_without_maps(tmp_path, capsys) -> None:
    write_bag(tmp_path / "bag", tracked=False)
    assert run_video(tmp_path / "bag", tmp_path / "gt.mp4", **{"max-frames": 4}) == 0
    text = capsys.readouterr().out
    assert "ground-truth pose" in text and "4 frames, 4 with the map" in text
    assert count_frames(tmp_path / "gt.mp4") == 4
    # no map anywhere: a clear error, exit 2
    from rock_tracking.bag import BagWriter

    with BagWriter(tmp_path / "empty") as w:
        w.add_topic(C.TOPIC_IMAGE, "sensor_msgs/msg/Image", C.QOS_SENSOR)
        img = array_to_image(np.zeros((120, 160, 3), np.uint8), "rgb8", stamp=T0)
        w.write(C.TOPIC_IMAGE, serialize_message(img), T0)
    assert run_video(tmp_path / "empty", tmp_path / "x.mp4") == 2
    assert "--maps DIR" in capsys.readouterr().out
