"""Field-camera effects on truth-rendered frames (issue 23 §3): each effect's defining property."""

from __future__ import annotations

from datetime import UTC, datetime

import cv2
import numpy as np
import open3d as o3d
import pytest

from rock_sim.camera_effects import (
    LIGHT_LEVELS,
    AutoExposure,
    CameraEffectsError,
    FieldCameraConfig,
    distort,
    jpeg,
    render_field_frame,
    sensor_noise,
    sun_direction,
    vignette,
)
from rock_susceptibility.template.render import SiteRenderer

F_PX = 300.0
W, H = 320, 240
K = np.array([[F_PX, 0, (W - 1) / 2], [0, F_PX, (H - 1) / 2], [0, 0, 1.0]])


def _grid_wall(n: int = 120, size: float = 12.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A vertical wall at y = 0 (x east, z up) of n x n random-coloured cells: texture for correlation."""
    rng = np.random.default_rng(seed)
    xs = np.linspace(-size / 2, size / 2, n + 1)
    zs = np.linspace(-size / 2, size / 2, n + 1)
    X, Z = np.meshgrid(xs, zs)
    V = np.column_stack([X.ravel(), np.zeros(X.size), Z.ravel() + 3.0])
    idx = np.arange(X.size).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    col = rng.integers(40, 220, (len(V), 3)).astype(np.uint8)
    return V, F, col


def _look_north(yaw_rad: float = 0.0) -> np.ndarray:
    """Camera 6 m south of the wall, looking north, level, turned by ``yaw_rad`` about the vertical."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    z = np.array([s, c, 0.0])  # optical axis
    x = np.array([c, -s, 0.0])  # image right
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
    T[:3, 3] = [0.0, -6.0, 3.0]
    return T


@pytest.fixture(scope="module")
def wall() -> SiteRenderer:
    V, F, col = _grid_wall()
    return SiteRenderer(V, F, vertex_colors=col, ground_z=-10.0)


def test_sun_direction_equinox_noon_and_morning() -> None:
    # equinox, local solar noon at 45° N, 0° E (12:07 UTC with the equation of time): elevation 45°, south
    s = sun_direction(45.0, 0.0, datetime(2026, 3, 20, 12, 7, tzinfo=UTC))
    el, az = np.degrees(np.arcsin(s[2])), np.degrees(np.arctan2(s[0], s[1])) % 360
    assert abs(el - 45.0) < 1.5 and abs(az - 180.0) < 3.0
    assert sun_direction(45.0, 0.0, datetime(2026, 6, 21, 6, 0, tzinfo=UTC))[0] > 0.5  # east
    assert sun_direction(45.0, 0.0, datetime(2026, 6, 21, 0, 0, tzinfo=UTC))[2] < 0  # night
    with pytest.raises(CameraEffectsError, match="time zone"):
        sun_direction(45.0, 0.0, datetime(2026, 6, 21, 6, 0))


def test_cast_shadow_pixels_are_darker_than_lit_ones() -> None:
    """A pole in front of the wall, sun from the south-west: pixels whose shadow ray (cast here, independently
    of the renderer) hits the pole are darker than lit pixels of the same wall."""
    V, F, _ = _grid_wall(40)
    box = o3d.geometry.TriangleMesh.create_box(0.6, 0.6, 3.0)
    box.translate((-0.3, -1.5, 1.0))
    Vb, Fb = np.asarray(box.vertices), np.asarray(box.triangles) + len(V)
    VV, FF = np.vstack([V, Vb]), np.vstack([F, Fb])
    r = SiteRenderer(VV, FF, vertex_colors=np.full((len(VV), 3), 150, np.uint8), ground_z=-10.0)
    sun = np.array([-0.5, -0.6, 0.62])
    sun /= np.linalg.norm(sun)
    cfg = FieldCameraConfig()
    fr = render_field_frame(r, K, W, H, lambda t: _look_north(), 0.0, cfg, sun_dir=sun)
    on_wall = (fr.face_id >= 0) & (fr.face_id < len(F))
    T = _look_north()
    v, u = np.nonzero(on_wall)
    d = np.column_stack([(u - K[0, 2]) / F_PX, (v - K[1, 2]) / F_PX, np.ones(len(u))]) * fr.depth[v, u][:, None]
    P = d @ T[:3, :3].T + T[:3, 3]
    rays = np.column_stack([P + 1e-3 * np.array([0, -1.0, 0]), np.tile(sun, (len(P), 1))]).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(Vb.astype(np.float32)), o3d.core.Tensor(np.asarray(box.triangles, np.uint32)))
    occ = scene.test_occlusions(o3d.core.Tensor(rays)).numpy()
    assert 0.02 < occ.mean() < 0.5
    lum = fr.rgb[v, u].mean(axis=1)
    assert lum[occ].mean() < 0.7 * lum[~occ].mean()
    assert np.quantile(lum[occ], 0.9) < np.quantile(lum[~occ], 0.1)


def test_rolling_shutter_shifts_rows_by_readout_times_rate(wall: SiteRenderer) -> None:
    omega, readout = 0.5, 0.03  # yaw rate [rad/s], readout [s]
    pose = lambda t: _look_north(omega * t)  # noqa: E731
    g = render_field_frame(wall, K, W, H, pose, 0.0, FieldCameraConfig()).rgb
    rs = render_field_frame(wall, K, W, H, pose, 0.0, FieldCameraConfig(readout_s=readout, rs_bands=16)).rgb
    band = H // 16
    for row0 in (0, H - band):
        a = cv2.cvtColor(g[row0 : row0 + band], cv2.COLOR_RGB2GRAY).astype(np.float32)
        b = cv2.cvtColor(rs[row0 : row0 + band], cv2.COLOR_RGB2GRAY).astype(np.float32)
        (dx, dy), _ = cv2.phaseCorrelate(a, b)
        t_row = readout * (row0 + 0.5 * band) / H
        expected = -F_PX * np.tan(omega * t_row)  # turning right moves the scene left in the image
        assert abs(dx - expected) < max(0.6, 0.12 * abs(expected)), (row0, dx, expected)
        assert abs(dy) < 0.6


def test_motion_blur_smears_along_the_motion(wall: SiteRenderer) -> None:
    pose = lambda t: _look_north(1.0 * t)  # noqa: E731
    still = render_field_frame(wall, K, W, H, pose, 0.0, FieldCameraConfig()).rgb
    blur = render_field_frame(wall, K, W, H, pose, 0.0, FieldCameraConfig(exposure_s=0.02, blur_samples=5)).rgb

    def energy(img: np.ndarray) -> tuple[float, float]:
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
        return float(np.abs(np.diff(gray, axis=1)).mean()), float(np.abs(np.diff(gray, axis=0)).mean())

    (gx0, gy0), (gx1, gy1) = energy(still), energy(blur)
    assert gx1 / gx0 < 0.75 * (gy1 / gy0)


def test_plumb_bob_distortion_moves_points_where_opencv_projects_them() -> None:
    img = np.zeros((H, W), np.float32)
    xn, yn = 0.3, 0.2  # normalised ideal coordinates
    cv2.circle(img, (int(round(K[0, 2] + F_PX * xn)), int(round(K[1, 2] + F_PX * yn))), 2, 1.0, -1)
    D = (-0.25, 0.05, 0.001, -0.001, 0.0)
    out = distort(img, K, D)
    v, u = np.nonzero(out > 0.5)
    exp, _ = cv2.projectPoints(np.array([[xn, yn, 1.0]]), np.zeros(3), np.zeros(3), K, np.array(D))
    ideal_x = K[0, 2] + F_PX * xn
    assert abs(u.mean() - exp[0, 0, 0]) < 0.6 and abs(v.mean() - exp[0, 0, 1]) < 0.6
    assert abs(u.mean() - ideal_x) > 2.0  # the effect is not nothing


def test_vignetting_noise_and_jpeg() -> None:
    flat = np.full((H, W, 3), 0.5, np.float32)
    vg = vignette(flat, 0.3)
    assert abs(vg[0, 0, 0] / vg[H // 2, W // 2, 0] - 0.7) < 0.01
    rng = np.random.default_rng(4)
    n = sensor_noise(np.full((H, W, 3), 100.0, np.float32), 2.0, 0.5, rng)
    assert abs(n.std() - np.sqrt(4.0 + 50.0)) < 0.2
    rng_img = np.random.default_rng(5).integers(0, 255, (H, W, 3)).astype(np.uint8)
    smooth = cv2.GaussianBlur(rng_img, (0, 0), 3)
    e95 = np.abs(jpeg(smooth, 95).astype(int) - smooth).mean()
    e30 = np.abs(jpeg(smooth, 30).astype(int) - smooth).mean()
    assert 0 < e95 < e30


def test_auto_exposure_recovers_after_a_light_change() -> None:
    ae = AutoExposure(target=0.45, tau_s=0.3)
    bright = np.full((8, 8, 3), 0.2, np.float32)
    means = []
    for k in range(40):  # 4 s at 10 Hz; the light drops by 10x at 2 s
        lin = bright if k < 20 else bright * 0.1
        out = ae.apply(lin, 0.1 * k)
        means.append(float(np.mean(np.clip(out, 0, 1) ** (1 / 2.2))))
    assert abs(means[19] - 0.45) < 0.05  # adapted to the first light
    assert means[20] < 0.6 * means[19]  # the change shows ...
    assert abs(means[-1] - 0.45) < 0.05  # ... and fades


def test_light_levels_are_the_papers() -> None:
    assert sorted(LIGHT_LEVELS.values()) == [141.0, 790.0, 6650.0]
