"""Overlay work saved per frame (issue 28 §2): the last splat re-used while the map moved less than ``reuse_px``, and
the blend confined to the splat's bounding box.  Each saving is checked against the full computation's raster."""

from __future__ import annotations

import numpy as np
import pytest

from rock_msgs_py import rosenv

rosenv.apply()

from rock_geometry.pose import so3_exp  # noqa: E402
from rock_sim.overlay_scene import oblique_pose, site_camera, site_layers, small_site  # noqa: E402
from rock_tracking.overlay import OverlayConfig, OverlayRenderer, PoseStatus  # noqa: E402
from rock_tracking.overlay.splat import blend, blend_tables, blend_weights  # noqa: E402

STATUS = PoseStatus("EDGE", 0.8, 2.0)


@pytest.fixture(scope="module")
def site():
    return small_site(seed=3)


def _renderer(cam, site, **cfg):
    r = OverlayRenderer(cam, OverlayConfig(layers=["planar"], **cfg))
    for name, layer in site_layers(site).items():  # several layers: the merged occluder pass runs too
        r.set_layer(name, layer["xyz"], values=layer["values"])
    return r


def _turned(T: np.ndarray, deg: float) -> np.ndarray:
    """``T`` turned by ``deg`` about the camera's vertical axis (the map moves ~fx * rad pixels sideways)."""
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ so3_exp(np.array([0.0, np.radians(deg), 0.0]))
    return out


def test_a_sub_pixel_move_reuses_the_splat_and_draws_what_a_fresh_splat_draws(site) -> None:
    cam = site_camera(site, 0.5)
    T = oblique_pose(site, 25.0, 1.5)
    img = np.full((cam.height, cam.width, 3), 90, np.uint8)
    r = _renderer(cam, site)
    r.render(img, T, STATUS)
    assert not r.info.reused
    small = _turned(T, np.degrees(0.1 / cam.fx))  # ~0.1 px
    out = r.render(img, small, STATUS)
    assert r.info.reused and 0.0 < r.info.moved_px <= r.config.reuse_px
    fresh = _renderer(cam, site, reuse_px=0.0)
    ref = fresh.render(img, small, STATUS)
    assert not fresh.info.reused
    drawn_a, drawn_b = (np.abs(x.astype(np.int16) - 90).sum(axis=2) > 0 for x in (out, ref))
    assert np.count_nonzero(drawn_a & drawn_b) / np.count_nonzero(drawn_a | drawn_b) > 0.99
    assert np.mean(np.abs(out.astype(np.int16) - ref).max(axis=2) > 40) < 0.01  # only a few border pixels
    # a move of several pixels splats again: bit for bit the fresh renderer's overlay
    big = _turned(T, np.degrees(3.0 / cam.fx))
    out = r.render(img, big, STATUS)
    assert not r.info.reused and r.info.moved_px > 2.0
    assert np.array_equal(out, fresh.render(img, big, STATUS))


def test_reuse_follows_the_layers_the_configuration_and_other_callers(site) -> None:
    cam = site_camera(site, 0.5)
    T = oblique_pose(site, 25.0, 1.5)
    img = np.full((cam.height, cam.width, 3), 90, np.uint8)
    r = _renderer(cam, site)
    r.render(img, T, STATUS)
    r.render(img, T, STATUS)
    assert r.info.reused and r.info.moved_px == 0.0
    # colours are not part of the splat: a new threshold re-uses it and blends the new colours
    r.set_config(r.config.replace(threshold=0.5))
    out = r.render(img, T, STATUS)
    assert r.info.reused
    assert np.array_equal(out, _renderer(cam, site, threshold=0.5, reuse_px=0.0).render(img, T, STATUS))
    # what the splat depends on: the splat size, the layer, the raster, the occluder buffer
    for change in (
        lambda: r.set_config(r.config.replace(auto_size_factor=2.0)),
        lambda: r.set_layer("planar", site_layers(site)["planar"]["xyz"], values=site_layers(site)["planar"]["values"]),
        lambda: r.set_detail(0.5),
        lambda: r.occluder_depth(T),
    ):
        change()
        r.render(img, T, STATUS)
        assert not r.info.reused
        r.render(img, T, STATUS)
        assert r.info.reused
    r.set_config(r.config.replace(reuse_px=0.0))
    r.render(img, T, STATUS)
    assert not r.info.reused
    r.set_config(r.config.replace(reuse_px=0.25, layers=["planar", "joint_sets"]))  # two drawn layers: never
    r.render(img, T, STATUS)
    r.render(img, T, STATUS)
    assert not r.info.reused


def test_blend_inside_the_box_equals_the_blend_of_every_pixel() -> None:
    rng = np.random.default_rng(4)
    n = 500
    rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    a256 = blend_weights(np.where(rng.random(n) < 0.2, 0, 255).astype(np.uint8), 0.6)
    ibuf = np.full((60, 80), -1, np.int32)
    ibuf[12:40, 20:71] = rng.integers(0, n, (28, 51))
    img = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    rows, cols = np.arange(120) // 2, np.arange(160) // 2  # a raster half as wide
    every, boxed = img.copy(), img.copy()
    n_every = blend(every, ibuf, rgb, a256, rows, cols)
    n_boxed = blend(boxed, ibuf, rgb, a256, rows, cols, np.array([12, 39, 20, 70]), blend_tables(rgb, a256))
    assert n_every == n_boxed > 0 and np.array_equal(every, boxed)
    # and the integer blend itself: ((256 - a) out + a rgb + 128) >> 8 where a point is drawn
    i = ibuf[rows][:, cols]
    a = np.where(i >= 0, a256[np.maximum(i, 0)], 0).astype(np.int32)[..., None]
    ref = ((256 - a) * img.astype(np.int32) + a * rgb[np.maximum(i, 0)].astype(np.int32) + 128) >> 8
    assert np.array_equal(every, ref.astype(np.uint8))
    assert blend(img.copy(), ibuf, rgb, a256, rows, cols, np.array([60, -1, 80, -1])) == 0  # an empty box
