"""Field sessions (issue 23 §3, §4): rendered from the true rock via the field camera; ground truth in a model frame.

The model-frame pose must project every true point where the model's copy of it projects (so a tracker
registered to a misregistered survey is scored against the pose it can reach); the field mode must
carry its lens into ``camera_info``, be deterministic, and show its auto-exposure and rolling shutter.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rock_msgs_py import rosenv

rosenv.apply()

from rock_geometry.errors import ConfigError  # noqa: E402
from rock_msgs_py import contract as C  # noqa: E402
from rock_msgs_py.pose_msgs import pose_stamped_to_matrix  # noqa: E402
from rock_sim.camera_effects import tablet_field_camera  # noqa: E402
from rock_sim.session import SessionConfig, SyntheticSession, model_frame_pose, write_session_bag  # noqa: E402
from rock_tracking.bag import decode, open_bag  # noqa: E402

REPO = Path(__file__).resolve().parents[4]
SITE = REPO / "bags" / "site"
needs_site = pytest.mark.skipif(not (SITE / "ground_truth.json").is_file(), reason="bags/site is not committed")


def similarity(seed: int, t_m: float = 0.04, rot_deg: float = 0.3, scale: float = 1.002) -> np.ndarray:
    rng = np.random.default_rng(seed)
    S = np.eye(4)
    S[:3, :3] = scale * Rotation.from_rotvec(np.radians(rot_deg) * rng.normal(size=3) / 1.7).as_matrix()
    S[:3, 3] = t_m * rng.normal(size=3)
    return S


def project(T_world_camera: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = (p - T_world_camera[:3, 3]) @ T_world_camera[:3, :3]
    return q[:, :2] / q[:, 2:3]


def test_model_frame_pose_projects_every_point_like_the_truth() -> None:
    rng = np.random.default_rng(3)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [95, 3, -8], degrees=True).as_matrix()
    T[:3, 3] = (0.5, -6.0, 1.7)
    pts = T[:3, 3] + (rng.uniform(-2, 2, (50, 3)) + [0, 0, 6]) @ T[:3, :3].T  # 4-8 m in front of the camera
    for seed in range(3):
        S = similarity(seed)
        Tm = model_frame_pose(S, T)
        assert np.allclose(Tm[:3, :3] @ Tm[:3, :3].T, np.eye(3), atol=1e-12)  # a rigid pose, not scaled
        pm = pts @ S[:3, :3].T + S[:3, 3]
        assert np.abs(project(Tm, pm) - project(T, pts)).max() < 1e-12
        # and it moved: a perfect tracker on the model reports a different pose than the truth
        assert np.linalg.norm(Tm[:3, 3] - T[:3, 3]) > 0.01
    assert np.allclose(model_frame_pose(np.eye(4), T), T)


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.diag([1.0, 1.0, -1.0, 1.0]), "proper similarity"),
        (np.diag([1.0, 2.0, 1.0, 1.0]), "scaled rotation"),
        (np.ones((3, 3)), "4x4"),
    ],
)
def test_model_frame_must_be_a_similarity(bad: np.ndarray, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        SessionConfig(T_model_true=bad)


def test_sun_time_needs_a_zone() -> None:
    with pytest.raises(ConfigError, match="time zone"):
        SessionConfig(sun_utc="2026-06-01T08:00:00")
    with pytest.raises(ConfigError, match="ISO"):
        SessionConfig(sun_utc="at dawn")


@pytest.fixture(scope="module")
def field_session() -> SyntheticSession:
    cfg = SessionConfig("front", 3.0, 4, camera_rate_hz=10.0, field=tablet_field_camera(), T_model_true=similarity(1))
    return SyntheticSession.from_site_dir(SITE, cfg, size=(160, 120))


@needs_site
def test_field_session_is_deterministic_and_carries_its_lens(field_session: SyntheticSession, tmp_path) -> None:
    ses = field_session
    assert np.allclose(ses.camera.D, tablet_field_camera().dist)  # camera_info tells the tracker the lens
    frames = [ses.render(i).image for i in range(4)]
    again = [ses.render(i).image for i in range(4)]  # rendering from frame 0 again restarts the auto-exposure
    for a, b in zip(frames, again, strict=True):
        assert np.array_equal(a, b)
    # auto-exposure: the gain drifts from frame to frame (the first frames are exposed at the start gain)
    means = [float(f.mean()) for f in frames]
    assert abs(means[3] - means[0]) > 0.5, means
    # the same frame through the plain renderer differs (field effects are applied, not ignored)
    plain = SyntheticSession.from_site_dir(SITE, replace(ses.config, field=None), size=(160, 120))
    assert np.abs(plain.render(0).image.astype(int) - frames[0].astype(int)).mean() > 2.0

    summary = write_session_bag(ses, tmp_path / "bag", compressed=True, jpeg_quality=80, progress=False)
    meta = json.loads((tmp_path / "bag" / "session.json").read_text())
    assert meta["ground_truth_frame"] == "model" and meta["field_camera"]["readout_s"] == pytest.approx(0.02)
    assert np.allclose(meta["T_model_true"], ses.config.T_model_true)
    assert summary["counts"][C.TOPIC_GT_POSE] == ses.n_frames
    bag = open_bag(tmp_path / "bag")
    gts = [pose_stamped_to_matrix(decode(m)) for m in bag.messages([C.TOPIC_GT_POSE])]
    infos = [decode(m) for m in bag.messages([C.TOPIC_CAMERA_INFO])]
    assert np.allclose(gts[2], ses.model_pose(2), atol=1e-9)
    assert not np.allclose(gts[2][:3, 3], ses.pose(2)[:3, 3], atol=0.01)  # recorded in the model frame
    assert np.allclose(infos[0].d, tablet_field_camera().dist)


@needs_site
def test_rolling_shutter_renders_each_band_at_its_own_pose() -> None:
    base = SessionConfig("look_away", 13.0, 2, field=replace(tablet_field_camera(), read_noise=0.0, shot_gain=0.0))
    ses = SyntheticSession.from_site_dir(SITE, base, size=(160, 120))
    i = int(3.4 * 30)  # turning away fast: rows exposed 20 ms apart see different views
    rs = ses.render(i).image.astype(int)
    gs_ses = SyntheticSession.from_site_dir(SITE, replace(base, field=replace(base.field, readout_s=0.0)), (160, 120))
    gs = gs_ses.render(i).image.astype(int)
    top, bottom = np.abs(rs[:20] - gs[:20]).mean(), np.abs(rs[-20:] - gs[-20:]).mean()
    mid = np.abs(rs[55:65] - gs[55:65]).mean()
    # the middle row is exposed at the frame time in both; the first and last rows 10 ms before / after
    # (the bottom of this view is gravel, whose shift shows less than the rock's at the top)
    assert (top + bottom) / 2 > 1.5 * mid and top > 2 * mid, (top, mid, bottom)
