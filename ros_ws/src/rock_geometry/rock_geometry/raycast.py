"""First-hit ray casting on a triangle mesh (Intel Embree through ``embreex``) and a light mesh reader.

:class:`RayCaster` gives, for a batch of rays, the distance to the first hit, the hit triangle's index and its
unit face normal. It is what the live graph ray casts with (the VIO's site mesh, the tracker's occlusion test):
Open3D's ``RaycastingScene`` is also Embree, but importing Open3D costs ~190 MB of RSS and ~0.4 s of CPU per
process, ``embreex`` ~9 MB and ~0.15 s (measured on the 2-core VM, docs/PERFORMANCE.md).

- Rays are cast one after the other on the calling thread (embreex's loop over ``rtcIntersect1``): the
  result does not depend on a thread count. Embree builds its BVH once, on its TBB worker threads.
- Embree works in float32, like Open3D's scene. The vertices are shifted to the centre of their bounding box
  (in float64) before the float32 cast, so large coordinates keep their precision; ``t`` does not change.
- The scene is "robust" (``RTC_SCENE_FLAG_ROBUST``, embreex's default): a ray through an edge shared by two
  triangles hits one of them, never slips between them.

:func:`read_triangles` reads a Wavefront OBJ with a small parser (``v`` and ``f`` records, polygons fanned into
triangles, the face order kept); other formats (PLY, STL, OFF, glTF) go through trimesh, imported only then
(``import trimesh`` loads scipy: ~60 MB and 0.5 s of CPU in a node process).

Pure (no rclpy).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh
from numpy.typing import ArrayLike, NDArray

from rock_geometry.errors import ConfigError

__all__ = ["RayCaster", "RayHits", "read_triangles"]

F64 = NDArray[np.float64]
I64 = NDArray[np.int64]

#: Embree's ray end for "no limit" (it takes a finite float32; Open3D passes inf, which means the same)
_FAR = float(np.finfo(np.float32).max)


@dataclass(frozen=True)
class RayHits:
    """First hits of N rays.

    ``t`` (N,): distance along the ray in units of the direction's length (metres for unit directions),
    ``inf`` where the ray misses; ``prim`` (N,): index of the hit triangle in the mesh's face list, -1 on a
    miss; ``normal`` (N, 3): unit normal of the hit triangle, ``(v1 - v0) x (v2 - v0)`` (right-handed
    winding), 0 on a miss.
    """

    t: F64
    prim: I64
    normal: F64

    @property
    def hit(self) -> NDArray[np.bool_]:
        """(N,) True where the ray hit the mesh."""
        return np.asarray(self.prim >= 0, dtype=np.bool_)


class RayCaster:
    """First-hit ray casting on a fixed triangle mesh (Embree BVH, built once).

    ``vertices`` (V, 3) finite coordinates [m]; ``faces`` (F, 3) vertex indices (integers in [0, V));
    ``source`` names the mesh in error messages (e.g. its file). Raises :class:`ConfigError` on an empty or
    malformed mesh.
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike, *, source: str = "mesh") -> None:
        V, Fc = _checked_mesh(vertices, faces, source)
        self.source = source
        self.n_vertices = len(V)
        self.n_faces = len(Fc)
        lo, hi = V.min(axis=0), V.max(axis=0)
        self._centre = 0.5 * (lo + hi)
        nrm = np.cross(V[Fc[:, 1]] - V[Fc[:, 0]], V[Fc[:, 2]] - V[Fc[:, 0]])
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        #: (F, 3) unit face normals (0 for a degenerate triangle, which Embree never reports as hit)
        self.face_normals: F64 = np.divide(nrm, length, out=np.zeros_like(nrm), where=length > 0)
        self._scene: Any = rtcore_scene.EmbreeScene()
        self._mesh: Any = TriangleMesh(
            self._scene,
            np.ascontiguousarray(V - self._centre, dtype=np.float32),
            np.ascontiguousarray(Fc, dtype=np.int32),
        )

    @classmethod
    def from_file(cls, path: str | Path) -> RayCaster:
        """A caster on the triangle mesh in ``path`` (see :func:`read_triangles`)."""
        V, Fc = read_triangles(path)
        return cls(V, Fc, source=str(path))

    def cast(self, origins: ArrayLike, directions: ArrayLike, t_max: float = np.inf) -> RayHits:
        """First hits of the rays ``origins + t * directions``, ``0 <= t <= t_max``.

        ``origins`` (3,) for one shared origin, or (N, 3); ``directions`` (N, 3), any non-zero length (``t`` is
        in its units). A ray with a non-finite or zero component set is reported as a miss.
        """
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        n = len(d)
        o = np.asarray(origins, dtype=np.float64)
        shared = o.shape == (3,)
        if not shared and o.shape != (n, 3):
            raise ValueError(f"RayCaster.cast: origins of shape {o.shape} for {n} directions; give (3,) or ({n}, 3)")
        t = np.full(n, np.inf)
        prim = np.full(n, -1, dtype=np.int64)
        normal = np.zeros((n, 3))
        # one pass each (row-wise np.all over (N, 3) costs ~5x more): a non-finite component makes the squared
        # length non-finite, a zero direction makes it 0
        dd = np.einsum("ij,ij->i", d, d)
        ok = np.isfinite(dd) & (dd > 0.0)
        if shared:
            ok &= bool(np.all(np.isfinite(o)))
        else:
            ok &= np.isfinite(np.einsum("ij,ij->i", o, o))
        if n == 0 or not t_max >= 0.0 or not ok.any():
            return RayHits(t, prim, normal)
        every = bool(ok.all())
        idx = None if every else np.flatnonzero(ok)
        m = n if idx is None else len(idx)
        o32 = np.empty((m, 3), dtype=np.float32)
        if shared:
            o32[:] = o - self._centre
        else:
            o32[:] = (o if idx is None else o[idx]) - self._centre
        d32 = np.ascontiguousarray(d if idx is None else d[idx], dtype=np.float32)
        res = self._scene.run(o32, d32, dists=np.full(m, min(float(t_max), _FAR), dtype=np.float32), output=1)
        p = np.asarray(res["primID"], dtype=np.int64)
        got = p >= 0
        sel = np.flatnonzero(got) if idx is None else idx[got]
        pg = p[got]
        prim[sel] = pg
        t[sel] = res["tfar"][got]
        normal[sel] = self.face_normals[pg]
        return RayHits(t, prim, normal)


def _checked_mesh(vertices: ArrayLike, faces: ArrayLike, source: str) -> tuple[F64, I64]:
    """(V, 3) float64 vertices and (F, 3) int64 faces, or a :class:`ConfigError` naming ``source``."""
    V = np.asarray(vertices, dtype=np.float64)
    Fa = np.asarray(faces)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise ConfigError(f"{source}: vertices of shape {V.shape}; a triangle mesh needs (V, 3) with V >= 3")
    if Fa.ndim != 2 or Fa.shape[1] != 3 or len(Fa) == 0:
        raise ConfigError(f"{source}: faces of shape {Fa.shape}; a triangle mesh needs (F, 3) vertex indices, F >= 1")
    bad = ~np.all(np.isfinite(V), axis=1)
    if bad.any():
        raise ConfigError(
            f"{source}: {int(bad.sum())} of {len(V)} vertices are not finite (first: vertex {int(np.argmax(bad))}); "
            "fix or drop them in the mesh"
        )
    if not np.issubdtype(Fa.dtype, np.integer):
        if not (np.issubdtype(Fa.dtype, np.floating) and np.all(np.isfinite(Fa)) and np.all(Fa == np.round(Fa))):
            raise ConfigError(f"{source}: faces of dtype {Fa.dtype} are not vertex indices (integers)")
    Fc = Fa.astype(np.int64)
    lo, hi = int(Fc.min()), int(Fc.max())
    if lo < 0 or hi >= len(V):
        raise ConfigError(f"{source}: face index {lo if lo < 0 else hi} outside [0, {len(V)}) vertices")
    if len(Fc) >= 2**31 or len(V) >= 2**31:
        raise ConfigError(f"{source}: {len(Fc)} faces / {len(V)} vertices exceed Embree's 32-bit indices")
    return V, Fc


def read_triangles(path: str | Path) -> tuple[F64, I64]:
    """Read a triangle mesh file: (vertices (V, 3) float64, faces (F, 3) int64), faces in file order.

    ``.obj`` is parsed here (``v x y z`` and ``f i[/t[/n]] ...`` records; 1-based or negative indices;
    polygons fanned into triangles); any other format is read by trimesh (``process=False``: no vertex
    merging or face reordering). Raises :class:`ConfigError` naming the file when it is missing, unreadable
    or holds no triangles.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise ConfigError(f"mesh {p}: no such file; give a triangle mesh (e.g. the site's site.obj)")
    if p.suffix.lower() == ".obj":
        V, Fc = _read_obj(p)
    else:
        V, Fc = _read_with_trimesh(p)
    if len(V) == 0 or len(Fc) == 0:
        raise ConfigError(f"mesh {p}: no triangles read ({len(V)} vertices, {len(Fc)} faces); expected a triangle mesh")
    return V, Fc


def _read_obj(p: Path) -> tuple[F64, I64]:
    verts: list[list[str]] = []
    tris: list[tuple[int, int, int]] = []
    try:
        with open(p, encoding="utf-8", errors="replace") as fh:
            for lineno, line in enumerate(fh, start=1):
                if line.startswith("v "):
                    xyz = line.split()[1:4]
                    if len(xyz) != 3:
                        raise ConfigError(f"mesh {p}:{lineno}: vertex {line.strip()!r} has fewer than 3 coordinates")
                    verts.append(xyz)
                elif line.startswith("f "):
                    nv = len(verts)
                    try:
                        ids = [int(tok.split("/", 1)[0]) for tok in line.split()[1:]]
                    except ValueError:
                        raise ConfigError(f"mesh {p}:{lineno}: face {line.strip()!r} has a non-integer index") from None
                    if len(ids) < 3 or 0 in ids:
                        raise ConfigError(
                            f"mesh {p}:{lineno}: face {line.strip()!r} needs at least 3 non-zero (1-based) indices"
                        )
                    ids = [i - 1 if i > 0 else nv + i for i in ids]
                    tris.extend((ids[0], ids[k], ids[k + 1]) for k in range(1, len(ids) - 1))
    except OSError as exc:
        raise ConfigError(f"mesh {p}: cannot read it ({exc})") from exc
    try:
        V = np.array(verts, dtype=np.float64).reshape(-1, 3)
    except ValueError as exc:
        raise ConfigError(f"mesh {p}: a vertex coordinate is not a number ({exc})") from exc
    return V, np.array(tris, dtype=np.int64).reshape(-1, 3)


def _read_with_trimesh(p: Path) -> tuple[F64, I64]:
    import trimesh  # lazy: ~60 MB and 0.5 s of CPU (it loads scipy); the OBJ path does without it

    try:
        mesh = trimesh.load(str(p), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds (ValueError, KeyError, its own) on a bad file
        raise ConfigError(f"mesh {p}: trimesh cannot read it ({type(exc).__name__}: {exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh):
        raise ConfigError(f"mesh {p}: no triangle mesh in it (trimesh read a {type(mesh).__name__})")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
