"""`rockar eval tracker` end to end on a tiny recorded bag (block scene, 320x240, 24 frames)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rock_geometry.camera import PinholeCamera
from rock_msgs_py import rosenv
from rock_msgs_py.camera_msgs import camera_to_info
from rock_sim.tracker_scene import BlockRenderer, block_scene, edge_contrast
from rock_tracking.tracker import TrackerModel
from rockar_tools.eval_tracker import Frame, evaluate_frames, reprojection_errors

CAM = PinholeCamera(320, 240, np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]))


def _template_doc(sc, keep, kind: str) -> dict:
    return {
        "format_version": 1,
        "kind": kind,
        "segments": sc.segments[keep].tolist(),
        "face_normals": np.where(np.isnan(sc.face_normals[keep]), None, sc.face_normals[keep]).tolist(),
        "plane_ids": sc.edge_block[keep].tolist(),
        "T_slope_camera_init": sc.T_slope_camera_init.tolist(),
        "camera": {"width": 320, "height": 240, "K": CAM.K.tolist(), "D": [0.0] * 5, "distortion_model": "plumb_bob"},
        "origin": [0.0, 0.0, 0.0],
        "params": {},
        "patches": {"vertices": sc.vertices.tolist(), "faces": sc.faces.tolist()},
    }


def _path(sc, n: int) -> list[np.ndarray]:
    out = []
    for i in range(n):
        T = sc.T_slope_camera_init.copy()
        T[:3, 3] += [0.008 * i, 0.0, -0.004 * i]
        out.append(T)
    return out


def test_reprojection_error_is_zero_at_ground_truth_and_grows_with_offset() -> None:
    sc = block_scene(0)
    m = TrackerModel.from_template(sc.template(CAM))
    T = sc.T_slope_camera_init
    assert np.max(reprojection_errors(m, CAM, T, T)) < 1e-9
    T2 = T.copy()
    T2[:3, 3] += [0.02, 0.0, 0.0]  # 2 cm sideways at ~6 m and f = 300 px: about 1 px
    e = reprojection_errors(m, CAM, T2, T)
    assert 0.7 < np.median(e) < 1.4


def test_evaluate_frames_in_memory() -> None:
    sc = block_scene(1)
    ren = BlockRenderer(sc)
    rng = np.random.default_rng(0)
    frames = [Frame(i * 33_333_333, ren.render(CAM, T, rng=rng), T) for i, T in enumerate(_path(sc, 8))]
    m = evaluate_frames(sc.template(CAM, edges=edge_contrast(sc) >= 15.0), CAM, frames, fps=30.0)
    assert m["init_success"] and m["frames_to_init"] <= 3
    assert abs(m["time_to_init_s"] - m["frames_to_init"] / 30.0) < 1e-12
    assert m["frames_tracked"] == 8 - m["frames_to_init"]
    assert m["t_err_median_pct"] < 0.5 and m["r_err_median_deg"] < 0.3 and m["reproj_p95_px"] < 2.0
    assert len(m["inlier"]) == m["frames_tracked"] and 0.6 <= m["inlier_mean"] <= 1.0


def test_eval_cli_on_a_bag(tmp_path: Path) -> None:
    rosenv.apply()
    from rclpy.serialization import serialize_message

    from rock_msgs_py import contract as C
    from rock_msgs_py.image import array_to_image
    from rock_msgs_py.pose_msgs import matrix_to_pose_stamped
    from rock_tracking.bag import BagWriter
    from rockar_tools import eval_tracker

    sc = block_scene(2)
    ren = BlockRenderer(sc)
    rng = np.random.default_rng(1)
    bag = tmp_path / "session"
    with BagWriter(bag) as w:
        w.add_topic(C.TOPIC_IMAGE, "sensor_msgs/msg/Image", C.QOS_SENSOR)
        w.add_topic(C.TOPIC_CAMERA_INFO, "sensor_msgs/msg/CameraInfo", C.QOS_SENSOR)
        w.add_topic(C.TOPIC_GT_POSE, "geometry_msgs/msg/PoseStamped", C.QOS_RELIABLE)
        for i, T in enumerate(_path(sc, 10)):
            s = 1_000_000_000 + i * 33_333_333
            rgb = np.repeat(ren.render(CAM, T, rng=rng)[:, :, None], 3, axis=2)  # colour frames (rgb8)
            w.write(C.TOPIC_CAMERA_INFO, serialize_message(camera_to_info(CAM, s, C.FRAME_CAMERA)), s)
            w.write(C.TOPIC_IMAGE, serialize_message(array_to_image(rgb, "rgb8", s, C.FRAME_CAMERA)), s)
            w.write(C.TOPIC_GT_POSE, serialize_message(matrix_to_pose_stamped(T, s, C.FRAME_SLOPE)), s)
    keep = edge_contrast(sc) >= 15.0
    (tmp_path / "prosp.json").write_text(json.dumps(_template_doc(sc, keep, "PRO_SP")))
    (tmp_path / "all.json").write_text(json.dumps(_template_doc(sc, np.ones_like(keep), "ALL")))
    parser = argparse.ArgumentParser()
    eval_tracker.add_arguments(parser)
    out = tmp_path / "eval" / "tracker.json"
    argv = [str(bag), "--template", str(tmp_path / "prosp.json"), "--compare", f"ALL={tmp_path / 'all.json'}"]
    args = parser.parse_args([*argv, "--sweep", f"again={bag}", "--json", str(out)])
    assert eval_tracker.run(args) == 0
    res = json.loads(out.read_text())
    assert res["_template_kind"] == "PRO_SP" and res["frames"] == 10 and res["init_success"]
    assert res["t_err_median_pct"] < 0.5 and res["reproj_p95_px"] < 2.0
    assert 0.0 < res["inlier_all_mean"] <= 1.0 and 0.6 <= res["inlier_pro_sp_mean"] <= 1.0
    assert (out.parent / "tracker_inlier_templates.png").stat().st_size > 1000
    assert (out.parent / "tracker_inlier_sweep.png").stat().st_size > 1000
    pc = res["inlier_pro_sp_percentiles"]
    assert pc["p5"] <= pc["p50"] <= pc["p95"] <= 1.0
    assert res["sweep_again_inlier_mean"] == res["inlier_pro_sp_mean"]  # same frames, deterministic
