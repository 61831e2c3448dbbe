"""Compiled (numba) per-pixel shading kernels of the renderer.

They compute exactly what the numpy path of :meth:`SiteRenderer.render` computes
(``backend="numpy"`` stays as the readable reference; the tests compare the two),
in one pass over the pixels without temporaries.  Conventions as in ``render.py``:
ray directions have unit camera z, ``t_hit`` is the z-depth, texture lookups are
bilinear with clamped borders at texel centres (integer coordinates).
"""

from __future__ import annotations

import math

import numba
import numpy as np

KIND_SKY, KIND_MESH, KIND_GROUND = 0, 1, 2
GROUND_TEXEL_M = 0.02  # must equal render.GROUND_TEXEL_M


@numba.njit(cache=True, nogil=True)
def geometry_pass(t_hit, prim, d_world, origin, face_normals, sun, ground_z, want_ground_shadow):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    """Per pixel: kind (0 sky, 1 mesh, 2 ground), surface point, outward-to-camera normal, Lambert term.

    Returns (kind int8 (N,), P float32 (N, 3), nrm float32 (N, 3), lam float32 (N,), need_shadow bool (N,)).
    """
    n = t_hit.shape[0]
    kind = np.zeros(n, np.int8)
    P = np.zeros((n, 3), np.float32)
    nrm = np.zeros((n, 3), np.float32)
    lam = np.zeros(n, np.float32)
    need = np.zeros(n, np.bool_)
    g_lam = max(sun[2], 0.0)
    for i in range(n):
        dx, dy, dz = d_world[i, 0], d_world[i, 1], d_world[i, 2]
        t = t_hit[i]
        if math.isfinite(t):
            kind[i] = KIND_MESH
            f = prim[i]
            nx, ny, nz = face_normals[f, 0], face_normals[f, 1], face_normals[f, 2]
            if nx * dx + ny * dy + nz * dz > 0:  # seen from behind
                nx, ny, nz = -nx, -ny, -nz
            P[i, 0] = origin[0] + dx * t
            P[i, 1] = origin[1] + dy * t
            P[i, 2] = origin[2] + dz * t
            nrm[i, 0], nrm[i, 1], nrm[i, 2] = nx, ny, nz
            lm = nx * sun[0] + ny * sun[1] + nz * sun[2]
            lam[i] = lm if lm > 0 else 0.0
            need[i] = lm > 0
        elif dz < -1e-6:
            tg = (ground_z - origin[2]) / dz
            if tg > 0:
                kind[i] = KIND_GROUND
                P[i, 0] = origin[0] + dx * tg
                P[i, 1] = origin[1] + dy * tg
                P[i, 2] = origin[2] + dz * tg
                nrm[i, 2] = 1.0
                lam[i] = g_lam
                need[i] = want_ground_shadow and g_lam > 0
    return kind, P, nrm, lam, need


@numba.njit(cache=True, nogil=True)
def _bilinear(tex, x, y, out, i):  # type: ignore[no-untyped-def]  # pragma: no cover - numba
    H, W = tex.shape[0], tex.shape[1]
    x0f = math.floor(x)
    y0f = math.floor(y)
    fx = x - x0f
    fy = y - y0f
    x0 = int(x0f)
    y0 = int(y0f)
    x1 = x0 + 1
    y1 = y0 + 1
    x0 = min(max(x0, 0), W - 1)
    x1 = min(max(x1, 0), W - 1)
    y0 = min(max(y0, 0), H - 1)
    y1 = min(max(y1, 0), H - 1)
    for c in range(3):
        a = tex[y0, x0, c] * (1 - fx) + tex[y0, x1, c] * fx
        b = tex[y1, x0, c] * (1 - fx) + tex[y1, x1, c] * fx
        out[i, c] = a * (1 - fy) + b * fy


@numba.njit(cache=True, nogil=True)
def radiance_pass(  # type: ignore[no-untyped-def]  # numba kernel: no annotations
    kind,
    P,
    nrm,
    lam,
    vis,
    prim,
    bary,
    tc0,
    te1,
    te2,
    tex,
    albedo_in,
    use_tex,
    ground_tex,
    d_world,
    sun_share,
    sky_share,
    dusk,
):  # pragma: no cover
    """Linear radiance (N, 3) from the geometry pass, shadow visibility and the albedo sources."""
    n = kind.shape[0]
    out = np.zeros((n, 3), np.float32)
    alb = np.zeros((1, 3), np.float32)
    GH, GW = ground_tex.shape[0], ground_tex.shape[1]
    for i in range(n):
        k = kind[i]
        if k == KIND_MESH:
            if use_tex:
                f = prim[i]
                b1, b2 = bary[i, 0], bary[i, 1]
                x = tc0[f, 0] + b1 * te1[f, 0] + b2 * te2[f, 0]
                y = tc0[f, 1] + b1 * te1[f, 1] + b2 * te2[f, 1]
                _bilinear(tex, x, y, alb, 0)
            else:
                alb[0, 0], alb[0, 1], alb[0, 2] = albedo_in[i, 0], albedo_in[i, 1], albedo_in[i, 2]
            nz = nrm[i, 2]
            e = sun_share * 3.2 * lam[i] * vis[i] + sky_share * 1.1 * (0.6 + 0.4 * nz) + 0.12 * max(-nz, 0.0)
            out[i, 0] = alb[0, 0] * e
            out[i, 1] = alb[0, 1] * e
            out[i, 2] = alb[0, 2] * e
        elif k == KIND_GROUND:
            gx = P[i, 0] / GROUND_TEXEL_M
            gy = P[i, 1] / GROUND_TEXEL_M
            x0f = math.floor(gx)
            y0f = math.floor(gy)
            fx = gx - x0f
            fy = gy - y0f
            x0 = int(x0f) % GW
            y0 = int(y0f) % GH
            x1 = (x0 + 1) % GW
            y1 = (y0 + 1) % GH
            g = (ground_tex[y0, x0] * (1 - fx) + ground_tex[y0, x1] * fx) * (1 - fy) + (
                ground_tex[y1, x0] * (1 - fx) + ground_tex[y1, x1] * fx
            ) * fy
            e = sun_share * 3.2 * lam[i] * vis[i] + sky_share * 1.1
            s = 0.7 + 0.6 * g
            out[i, 0] = 0.20 * s * e
            out[i, 1] = 0.18 * s * e
            out[i, 2] = 0.15 * s * e
        else:
            dx, dy, dz = d_world[i, 0], d_world[i, 1], d_world[i, 2]
            elev = dz / math.sqrt(dx * dx + dy * dy + dz * dz)
            a = min(max(elev, 0.0), 1.0) ** 0.6
            hz = (0.75, 0.80, 0.86)
            zn = (0.28, 0.45, 0.75)
            dk = (0.9, 0.6, 0.45)
            az = math.atan2(dx, dy)
            hill = (
                0.035
                + 0.02 * math.sin(3.0 * az + 1.0)
                + 0.012 * math.sin(7.0 * az + 2.0)
                + 0.006 * math.sin(17.0 * az + 0.5)
            )
            if elev < hill:
                tone = 0.75 + 0.25 * math.sin(37.0 * az) * math.sin(211.0 * elev + 3.0 * az)
                e = sun_share * 1.6 + sky_share * 1.1
                hc = (0.16, 0.17, 0.12)
                for c in range(3):
                    out[i, c] = 0.6 * hc[c] * tone * e + 0.4 * 0.5 * hz[c] * 1.6
            else:
                for c in range(3):
                    col = (1 - a) * hz[c] + a * zn[c]
                    col = col * (1 - 0.35 * dusk) + dk[c] * 0.35 * dusk * (1 - a)
                    out[i, c] = col * 1.6
    return out
