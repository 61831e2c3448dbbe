"""``rockar overlay-video BAG --out FILE.mp4``: a recorded session's AR overlay as a video.

Uses the same core as the ``overlay_renderer`` node (:class:`rock_tracking.overlay.OverlayRenderer`):
every camera frame of the bag is drawn with the pose whose header stamp equals the frame's stamp
(exact match; frames without one are drawn plain with the "pose not trusted" banner).

Poses: ``rock/camera_pose`` (the tracked pose, with ``rock/camera_pose/status`` when recorded);
when the bag has none, ``rock/ground_truth/camera_pose`` of a synthetic session (the status
line then shows source ``GT``).  The command says which it used.  When the bag has both, the
end-to-end registration error of the tracked pose is reported: the image distance between
where map points are drawn with the tracked pose and where the ground truth puts them.

Map layers, first found: ``--maps DIR`` (a directory from ``rockar prepare susceptibility``), the
map topics recorded in the bag (``rock/map/*``, ``rock/template/edges``), ``--site DIR`` (a
synthetic site from ``rockar sim site``: its cloud as joint sets and ground-truth stand-in
susceptibility, its facet edges as template edges).  ``--template`` adds a template file.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray
from tqdm import tqdm

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError, RockARError
from rock_geometry.pose import invert
from rock_msgs_py import contract as C
from rock_msgs_py.pointcloud import msg_to_map_cloud
from rock_msgs_py.pose_msgs import pose_cov_stamped_to_matrix, pose_stamped_to_matrix, stamp_to_ns
from rock_susceptibility.kin_outputs import load_layers
from rock_tracking.bag import BagReader, decode, open_bag, read_camera_frames, topic_key
from rock_tracking.overlay import OverlayConfig, OverlayRenderer, PoseStatus, position_std
from rock_tracking.video import VideoWriter

LAYER_FIELD = {
    "joint_sets": "set_id",
    "planar": "susceptibility",
    "wedge": "susceptibility",
    "toppling": "susceptibility",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 directory or .mcap file with camera frames and poses")
    parser.add_argument("--out", required=True, metavar="FILE.mp4", help="video to write")
    parser.add_argument(
        "--layers",
        nargs="+",
        default=["planar", "template_edges"],
        help="layers to draw, in order (default planar template_edges)",
    )
    parser.add_argument(
        "--maps", metavar="DIR", help="prepared susceptibility directory (rockar prepare susceptibility)"
    )
    parser.add_argument("--site", metavar="DIR", help="synthetic site directory (rockar sim site) as the map source")
    parser.add_argument("--template", metavar="PATH", help="template.json whose edges are drawn as template_edges")
    parser.add_argument(
        "--config", metavar="YAML", help="overlay_renderer.yaml-style parameters (alpha, colormap, ...)"
    )
    parser.add_argument("--fps", type=float, default=0.0, help="video frame rate [Hz] (default: from the frame stamps)")
    parser.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0 = all)")
    parser.add_argument("--pose", choices=("auto", "tracked", "gt"), default="auto", help="which pose to draw with")


def _messages(bag: BagReader, topic: str) -> list[Any]:
    key = topic_key(topic)
    if bag.topics.get(key, ("", 0))[1] == 0:
        return []
    return [decode(m) for m in bag.messages([key])]


def load_config(path: str | None) -> OverlayConfig:
    """OverlayConfig from a node parameter YAML (``overlay_renderer: ros__parameters: {...}``) or defaults."""
    if not path:
        return OverlayConfig()
    try:
        doc = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read overlay parameters: {exc}") from exc
    params = doc.get("overlay_renderer", doc).get("ros__parameters", doc.get("overlay_renderer", doc))

    names = {f.name for f in fields(OverlayConfig)}
    return OverlayConfig.from_dict({k: v for k, v in params.items() if k in names}, source=str(path))


def map_layers(args: argparse.Namespace, bag: BagReader) -> tuple[dict[str, tuple[np.ndarray, np.ndarray | None]], str]:
    """``{layer: (xyz or segments, values)}`` and a description of where they came from."""
    layers: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
    source = ""
    if args.maps:
        data, _ = load_layers(args.maps, [n for n in args.layers if n in LAYER_FIELD] or None)
        for name, arr in data.items():
            layers[name] = (arr["xyz"], arr[LAYER_FIELD[name]])
        source = f"maps {args.maps}"
    else:
        for name, topic in C.MAP_LAYERS.items():
            msgs = _messages(bag, topic)
            if msgs:
                cloud = msg_to_map_cloud(msgs[-1], topic=topic)
                if LAYER_FIELD[name] in cloud:
                    layers[name] = (cloud["xyz"], cloud[LAYER_FIELD[name]])
        edges = _messages(bag, C.TOPIC_TEMPLATE_EDGES)
        if edges:
            pts = np.array([[p.x, p.y, p.z] for p in edges[-1].points], np.float64).reshape(-1, 2, 3)
            layers["template_edges"] = (pts, None)
        source = "map topics recorded in the bag" if layers else ""
        if not layers and args.site:
            from rock_sim.overlay_scene import site_layers
            from rock_sim.site_io import load_site

            site = load_site(args.site)
            for name, arr in site_layers(site).items():
                layers[name] = (arr["xyz"], arr["values"])
            layers["template_edges"] = (site.edge_segments()[0], None)
            source = f"synthetic site {args.site} (stand-in susceptibility)"
    if args.template:
        from rock_geometry.template import load_template, template_line_list

        layers["template_edges"] = (
            np.asarray(template_line_list(load_template(args.template))).reshape(-1, 2, 3),
            None,
        )
        source += f"; template {args.template}"
    if not layers:
        raise ConfigError(
            f"{args.bag}: no map layers: the bag has no rock/map/* topics; pass --maps DIR (rockar prepare "
            "susceptibility), --site DIR (rockar sim site) or --template PATH"
        )
    return layers, source


def read_poses(bag: BagReader, which: str) -> tuple[dict[int, tuple[np.ndarray, float]], dict[int, np.ndarray], str]:
    """Tracked or ground-truth poses by stamp [ns] -> (T_slope_camera, position std [m]); GT by stamp; label."""
    from rock_msgs_py.pose_msgs import stamp_to_ns

    gt = {stamp_to_ns(m.header.stamp): pose_stamped_to_matrix(m) for m in _messages(bag, C.TOPIC_GT_POSE)}
    tracked: dict[int, tuple[np.ndarray, float]] = {}
    for m in _messages(bag, C.TOPIC_CAMERA_POSE):
        try:
            T, cov = pose_cov_stamped_to_matrix(m)
        except (RockARError, ValueError):
            T, cov = np.full((4, 4), np.nan), None
        tracked[stamp_to_ns(m.header.stamp)] = (T, position_std(cov))
    if which == "tracked" or (which == "auto" and tracked):
        if not tracked:
            raise ConfigError(f"{bag.path}: --pose tracked but the bag has no {C.TOPIC_CAMERA_POSE} messages")
        return tracked, gt, f"tracked pose ({C.TOPIC_CAMERA_POSE})"
    if not gt:
        raise ConfigError(
            f"{bag.path}: no poses: neither {C.TOPIC_CAMERA_POSE} nor {C.TOPIC_GT_POSE} has messages; "
            "record the pose arbiter's output (or a synthetic session)"
        )
    return {s: (T, math.nan) for s, T in gt.items()}, gt, f"ground-truth pose ({C.TOPIC_GT_POSE})"


def read_statuses(bag: BagReader) -> dict[int, PoseStatus]:
    out = {}
    for m in _messages(bag, C.TOPIC_CAMERA_POSE_STATUS):
        if m.status:
            out[stamp_to_ns(m.header.stamp)] = PoseStatus.from_key_values(
                {kv.key: kv.value for kv in m.status[0].values}
            )
    return out


def registration_error_px(
    camera: PinholeCamera, xyz: NDArray[np.float64], T_a: NDArray[np.float64], T_b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Image distance [px] of the points ``xyz`` [m, slope] between poses ``T_a`` and ``T_b`` (in-image points)."""
    ua = camera.project_world(xyz, invert(T_a))
    ub = camera.project_world(xyz, invert(T_b))
    ok = camera.in_image(ua) & camera.in_image(ub)
    dist: NDArray[np.float64] = np.linalg.norm(ua[ok] - ub[ok], axis=1)
    return dist


def run(args: argparse.Namespace) -> int:
    from rock_geometry.camera import PinholeCamera

    try:
        bag = open_bag(args.bag)
        cfg = load_config(args.config).replace(layers=list(args.layers))
        layers, map_source = map_layers(args, bag)
        poses, gt, pose_label = read_poses(bag, args.pose)
        statuses = read_statuses(bag) if "tracked" in pose_label else {}
    except (RockARError, FileNotFoundError) as exc:
        print(f"rockar overlay-video: {exc}")
        return 2
    print(f"poses: {pose_label}; maps: {map_source}; layers drawn: {', '.join(cfg.layers)}")
    renderer: OverlayRenderer | None = None
    writer: VideoWriter | None = None
    stamps: list[int] = []
    n_drawn = n_plain = 0
    reg: list[np.ndarray] = []
    probe = next((v[0] for k, v in layers.items() if k != "template_edges" and len(v[0])), None)
    if probe is not None and len(probe) > 4000:
        probe = probe[np.random.default_rng(0).choice(len(probe), 4000, replace=False)]
    total = (
        bag.topics.get("/" + C.TOPIC_IMAGE, ("", 0))[1] or bag.topics.get("/" + C.TOPIC_IMAGE_COMPRESSED, ("", 0))[1]
    )
    fps = args.fps or _rate(bag)
    frames = read_camera_frames(bag)
    for k, (stamp, img, info) in enumerate(tqdm(frames, total=total or None, unit="frame", desc="overlay")):
        if args.max_frames and k >= args.max_frames:
            break
        if info is None:
            print(f"rockar overlay-video: {args.bag}: frame {stamp} ns has no {C.TOPIC_CAMERA_INFO}; record it")
            return 2
        rgb = np.ascontiguousarray(img if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2))[..., :3]
        if rgb.dtype != np.uint8:
            rgb = (rgb >> 8).astype(np.uint8) if rgb.dtype == np.uint16 else np.clip(rgb, 0, 255).astype(np.uint8)
        if renderer is None:
            cam = PinholeCamera.from_camera_info(info)
            renderer = OverlayRenderer(cam, cfg)
            for name, (xyz, values) in layers.items():
                renderer.set_layer(name, xyz, values=values)
        T, std = poses.get(stamp, (None, math.nan))
        default = PoseStatus("GT" if "ground" in pose_label else "EDGE")
        st = statuses.get(stamp, default)
        st = PoseStatus(st.source, st.inlier_ratio, st.since_lock_s, std)
        out = renderer.render(rgb, T, st)
        n_drawn += renderer.info.drawn
        n_plain += not renderer.info.drawn
        if probe is not None and T is not None and stamp in gt and "tracked" in pose_label and np.all(np.isfinite(T)):
            reg.append(registration_error_px(renderer.camera, probe, T, gt[stamp]))
        if writer is None:
            writer = VideoWriter(Path(args.out), fps, (out.shape[1], out.shape[0]))
        writer.write(out)
        stamps.append(stamp)
    if writer is None:
        print(f"rockar overlay-video: {args.bag}: no camera frames")
        return 2
    writer.close()
    print(f"wrote {args.out}: {len(stamps)} frames, {n_drawn} with the map, {n_plain} plain (no trusted pose)")
    if reg:
        e = np.concatenate(reg)
        print(
            f"registration error of the tracked pose vs ground truth over {len(reg)} frames: "
            f"median {np.median(e):.2f} px, p95 {np.percentile(e, 95):.2f} px, max {e.max():.2f} px"
        )
    return 0


def _rate(bag: BagReader) -> float:
    """Camera rate [Hz] from the frame stamps (30 if unknown)."""
    s = []
    for stamp, _, _ in read_camera_frames(bag):
        s.append(stamp)
        if len(s) >= 30:
            break
    if len(s) < 2:
        return 30.0
    dt = np.median(np.diff(s)) * 1e-9
    return float(np.clip(1.0 / dt, 1.0, 120.0)) if dt > 0 else 30.0
