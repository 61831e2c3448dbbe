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
from rock_tracking.overlay.splat import blend, blend_tables, blend_weights, upsample_map  # noqa: E402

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


def test_a_renderer_that_drew_other_views_draws_what_a_fresh_one_draws(site) -> None:
    """Each splat resets only the boxes of the raster the previous one wrote (and not the z-buffer when the
    occluder's floor replaces it): after views far apart, with and without the occluder's floor (``occlusion``),
    the map raster halved and back, every overlay is bit for bit a fresh renderer's.  Were a box not reset, the
    last view's depths or indices would hide or draw points here."""
    cam = site_camera(site, 0.5)
    img = np.full((cam.height, cam.width, 3), 90, np.uint8)
    views = [oblique_pose(site, 25.0, 1.5), oblique_pose(site, -10.0, -1.0), oblique_pose(site, 40.0, 2.5)]
    steps = [
        (views[0], {"occlusion": "all"}, 1.0),
        (views[1], {"occlusion": "none"}, 1.0),  # after a floor: the whole z-buffer must be emptied
        (views[2], {"occlusion": "none"}, 1.0),  # only the last box
        (views[0], {"occlusion": "all"}, 0.5),
        (views[1], {"occlusion": "all"}, 1.0),
        (_turned(views[1], 4.0), {"occlusion": "drawn"}, 1.0),
    ]
    r = _renderer(cam, site, reuse_px=0.0)
    for T, cfg, detail in steps:
        r.set_config(r.config.replace(**cfg))
        r.set_detail(detail)
        out = r.render(img, T, STATUS)
        fresh = _renderer(cam, site, reuse_px=0.0, **cfg)
        fresh.set_detail(detail)
        assert np.array_equal(out, fresh.render(img, T, STATUS)), (cfg, detail)
        assert r.info.pixels_drawn["planar"] == fresh.info.pixels_drawn["planar"] > 0


def test_the_blend_of_a_raster_half_the_image_size_is_the_integer_blend_of_each_output_pixel() -> None:
    """An image twice the raster (1280x720 on 640x360, a halved raster) is blended 2 x 2 output pixels per raster
    pixel; other sizes through the index maps: both give the integer blend of every output pixel, boxed or not."""
    rng = np.random.default_rng(7)
    n = 300
    rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    a256 = blend_weights(np.where(rng.random(n) < 0.2, 0, 255).astype(np.uint8), 0.7)
    ibuf = np.full((50, 70), -1, np.int32)
    ibuf[7:33, 11:60] = rng.integers(-1, n, (26, 49))
    for H, W in ((100, 140), (99, 141), (100, 139)):  # twice the raster; odd sizes (index maps)
        img = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        rows, cols = upsample_map(H, 50), upsample_map(W, 70)
        i = ibuf[rows][:, cols]
        a = np.where(i >= 0, a256[np.maximum(i, 0)], 0).astype(np.int32)[..., None]
        ref = ((256 - a) * img.astype(np.int32) + a * rgb[np.maximum(i, 0)].astype(np.int32) + 128) >> 8
        for box in (None, np.array([7, 32, 11, 59]), np.array([9, 20, 30, 31])):
            out = img.copy()
            drawn = blend(out, ibuf, rgb, a256, rows, cols, box)
            if box is None:
                assert np.array_equal(out, ref.astype(np.uint8))
                assert drawn == int(np.count_nonzero((i >= 0) & (a[..., 0] > 0)))
            else:  # inside the box's output pixels the blend, elsewhere the image untouched
                inside = (rows[:, None] >= box[0]) & (rows[:, None] <= box[1]) & (cols >= box[2]) & (cols <= box[3])
                assert np.array_equal(out[inside], ref.astype(np.uint8)[inside])
                assert np.array_equal(out[~inside], img[~inside])
