"""Procedural rock albedo for the synthetic cliff (pure numpy + OpenCV).

The texture is an image over the main-face (u, v) domain (see
:class:`~rock_sim.geometry.FaceFrame`): row 0 is the top of the
face (largest v), column 0 is the left edge (smallest u).  It combines a
per-facet base tone, multi-scale value noise, downward streaked stains (water /
iron oxide), sparse lichen patches and darker joint traces along facet
boundaries.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray


def value_noise(shape: tuple[int, int], cell_px: float, rng: np.random.Generator) -> NDArray[np.float32]:
    """Smooth noise in [-1, 1] of feature size ``cell_px`` [texels] (bicubic upsampling of a random grid)."""
    h, w = shape
    gh, gw = max(2, int(np.ceil(h / cell_px)) + 2), max(2, int(np.ceil(w / cell_px)) + 2)
    grid = rng.uniform(-1.0, 1.0, size=(gh, gw)).astype(np.float32)
    up = cv2.resize(grid, (int(gw * cell_px), int(gh * cell_px)), interpolation=cv2.INTER_CUBIC)
    return np.clip(up[:h, :w], -1.0, 1.0)


def fbm(
    shape: tuple[int, int], cells_px: list[float], rng: np.random.Generator, gain: float = 0.6
) -> NDArray[np.float32]:
    """Sum of value-noise octaves (feature sizes ``cells_px`` [texels], largest first), roughly in [-1, 1]."""
    out = np.zeros(shape, np.float32)
    amp, tot = 1.0, 0.0
    for c in cells_px:
        if c < 1.0:
            continue
        out += amp * value_noise(shape, c, rng)
        tot += amp
        amp *= gain
    return out / max(tot, 1e-6)


def make_rock_texture(
    labels: NDArray[np.int32],
    facet_set: NDArray[np.int32],
    texel_m: float,
    rng: np.random.Generator,
    facet_normals: NDArray[np.float64] | None = None,
    trace_min_angle_deg: float = 12.0,
    facet_area_m2: NDArray[np.float64] | None = None,
    fissure_min_area_m2: float = 2.0,
) -> NDArray[np.uint8]:
    """Rock-like sRGB albedo (H, W, 3) uint8 for a facet label raster.

    Args:
        labels: (H, W) facet id per texel (-1: none).
        facet_set: (n_facets,) joint-set index of each facet (-1 for non-joint surfaces).
        texel_m: texel size on the face [m].
        rng: seeded generator (the texture is deterministic given it).
        facet_normals: (n_facets, 3) unit normals; when given, joint traces are drawn only where the
            normals of the two facets differ by more than ``trace_min_angle_deg`` (sharp edges).
        facet_area_m2: (n_facets,) areas; facets larger than ``fissure_min_area_m2`` get a few thin
            inner fissures (texture only: visual clutter inside big planes, as in the paper's fig. 11c).
    """
    h, w = labels.shape
    n_f = len(facet_set)
    per_m = 1.0 / texel_m
    # base tone: light grey-beige limestone, varying by facet and slightly by set
    base_rgb = np.array([0.60, 0.565, 0.51], np.float32)
    facet_gain = rng.uniform(0.82, 1.10, size=n_f + 1).astype(np.float32)
    set_tint = rng.uniform(-0.015, 0.015, size=(8, 3)).astype(np.float32)
    lab = np.where(labels >= 0, labels, n_f)
    gain = facet_gain[lab]
    sid = np.where(labels >= 0, facet_set[np.clip(labels, 0, max(n_f - 1, 0))] if n_f else -1, -1)
    tint = np.where((sid >= 0)[..., None], set_tint[np.clip(sid, 0, 7)], 0.0)
    img = base_rgb[None, None, :] * gain[..., None] + tint

    # multi-scale brightness noise (2 m ... 1.5 cm)
    scales = [2.0 * per_m, 0.6 * per_m, 0.2 * per_m, 0.06 * per_m, 0.02 * per_m]
    n1 = fbm((h, w), scales, rng, gain=0.65)
    img *= (1.0 + 0.22 * n1)[..., None]
    # fine grain (speckle at texel scale), colour-independent
    grain = rng.normal(0.0, 0.035, size=(h, w)).astype(np.float32)
    img *= (1.0 + grain)[..., None]
    # warm / cool colour variation at the metre scale
    hue = fbm((h, w), [3.0 * per_m, 1.0 * per_m], rng)
    img[..., 0] *= 1.0 + 0.06 * hue
    img[..., 2] *= 1.0 - 0.06 * hue

    # stains: vertically streaked (long in v, narrow in u) dark / rusty bands running down the face
    sh, sw = max(2, int(h / (1.5 * per_m))), max(2, int(w / (0.25 * per_m)))
    streak = cv2.resize(rng.uniform(0, 1, (sh, sw)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    streak = np.clip((streak - 0.72) / 0.28, 0.0, 1.0) ** 1.5
    streak *= 0.5 + 0.5 * np.clip(value_noise((h, w), 0.8 * per_m, rng) + 0.5, 0, 1)
    rust = rng.uniform(0.0, 1.0)
    stain_col = np.array([0.30 + 0.12 * rust, 0.27 + 0.04 * rust, 0.24], np.float32)
    img = img * (1.0 - 0.55 * streak[..., None]) + stain_col * 0.55 * streak[..., None] * 0.6

    # lichen: sparse grey-green blotches
    lich = np.clip((value_noise((h, w), 0.35 * per_m, rng) - 0.55) / 0.45, 0.0, 1.0)
    lich *= np.clip(value_noise((h, w), 2.5 * per_m, rng) + 0.3, 0.0, 1.0)
    lichen_col = np.array([0.50, 0.52, 0.42], np.float32)
    img = img * (1.0 - 0.6 * lich[..., None]) + lichen_col * 0.6 * lich[..., None]

    # joint traces: darker, slightly irregular bands along facet boundaries
    boundary = np.zeros((h, w), np.uint8)
    cos_min = np.cos(np.radians(trace_min_angle_deg))
    for sl_a, sl_b in (
        ((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
        ((slice(1, None), slice(None)), (slice(None, -1), slice(None))),
    ):
        la, lb = labels[sl_a], labels[sl_b]
        diff = la != lb
        if facet_normals is not None and n_f:
            fn = np.asarray(facet_normals, np.float32)
            iy, ix = np.nonzero(diff)  # only boundary texels (a few percent) need the normals
            pa, pb = la[iy, ix], lb[iy, ix]
            ca, cb = np.clip(pa, 0, n_f - 1), np.clip(pb, 0, n_f - 1)
            sharp = np.einsum("ij,ij->i", fn[ca], fn[cb]) < cos_min
            keep = sharp | (pa < 0) | (pb < 0)
            diff[iy[~keep], ix[~keep]] = False
        # both texels of a differing pair: the trace is then centred on the boundary between them, not
        # half a texel to one side of it
        boundary[sl_a] |= diff.astype(np.uint8)
        boundary[sl_b] |= diff.astype(np.uint8)
    dist = cv2.distanceTransform((1 - boundary).astype(np.uint8), cv2.DIST_L2, 3)
    width_px = 0.018 * per_m * (1.0 + 0.6 * value_noise((h, w), 0.3 * per_m, rng))
    trace = np.exp(-dist / np.maximum(width_px, 0.5))
    img *= (1.0 - 0.5 * trace)[..., None]

    # inner fissures of big planes: thin, wandering dark cracks that stay inside their facet
    if facet_area_m2 is not None and n_f:
        crack = np.zeros((h, w), np.uint8)
        big = np.flatnonzero(np.asarray(facet_area_m2) >= fissure_min_area_m2)
        if len(big):
            in_big = np.isin(labels, big)
            ys, xs = np.nonzero(in_big)
            lab_at = labels[ys, xs]
            order = np.argsort(lab_at, kind="stable")
            sorted_lab = lab_at[order]
            for fid in big:
                lo, hi = np.searchsorted(sorted_lab, [fid, fid + 1])
                sel = order[lo:hi]
                if len(sel) == 0:
                    continue
                n_cracks = int(rng.integers(1, 2 + int(np.sqrt(facet_area_m2[fid]))))
                for _ in range(n_cracks):
                    k = int(rng.choice(sel))
                    p = np.array([xs[k], ys[k]], np.float64)
                    ang = rng.uniform(0, 2 * np.pi)
                    pts = [p.copy()]
                    for _ in range(int(rng.integers(15, 60))):
                        ang += rng.normal(0, 0.35)
                        p = p + 0.02 * per_m * np.array([np.cos(ang), np.sin(ang)])
                        pts.append(p.copy())
                    poly = np.round(np.array(pts)).astype(np.int32).reshape(-1, 1, 2)
                    cv2.polylines(crack, [poly], False, 255, thickness=max(1, int(round(0.004 * per_m))))
            crack_f = cv2.GaussianBlur(crack.astype(np.float32) / 255.0, (3, 3), 0)
            crack_f *= in_big
            img *= (1.0 - 0.45 * crack_f)[..., None]

    img = np.clip(img, 0.0, 1.0)
    out: NDArray[np.uint8] = (img * 255.0 + 0.5).astype(np.uint8)
    return out
