"""ViSP ``.cao`` model export and import (format V1, as ViSP's model-based tracker reads it).

Layout of a V1 file (``#`` starts a comment line; counts precede each section)::

    V1
    load("other.cao", t=[tx; ty; tz], tu=[ux; uy; uz])   # optional includes, paths relative to this file,
                                                          # placement T(t, theta-u) (tu in rad, or "90deg")
    N_points      then N lines "x y z"
    N_lines       then N lines "i j [name=...]"
    N_faces_from_lines   then "k l1 .. lk [name=...]"      (a polygon through the listed lines)
    N_faces_from_points  then "k p1 .. pk [name=...]"      (a polygon, counter-clockwise seen from outside)
    N_cylinders   then "p1 p2 radius"        -- ignored here, with a warning
    N_circles     then "radius pc p1 p2"     -- ignored here, with a warning

ViSP tracks the edges of visible faces and every line that is not part of a face.
**Export** writes each closed loop of template segments of one structural plane as a
face from points (ordered counter-clockwise seen from outside, i.e. its right-hand
normal agrees with the segments' outward face normal) and every other segment as a
line; ``name=plane_<id>`` carries the plane id.  **Import** turns lines and the edges of
all faces into template segments (an edge shared by two faces once, with both face
normals), faces into the optional template surface (``patches``), and the file's
frame into the slope frame.

Frames: the model frame ``o`` of the .cao file is the slope frame; ViSP's initial
pose ``cMo`` maps it into the camera, so ``T_slope_camera_init = inverse(cMo)``.
"""

from __future__ import annotations

import itertools
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from rock_geometry.errors import FormatVersionError
from rock_geometry.template import EdgeTemplate, TemplateError, from_segments
from rock_susceptibility.template.geometry import chain_edges

__all__ = [
    "CaoModel",
    "export_cao",
    "import_cao",
    "load_pose_file",
    "read_cao",
    "thetau_to_matrix",
    "write_cao",
]


class CaoModel:
    """Parsed geometry of a .cao file (all includes merged, in the top file's frame).

    ``points`` (N, 3) [m]; ``lines`` list of (i, j, name); ``faces`` list of (point index list, name),
    faces from lines converted to point loops.
    """

    def __init__(self) -> None:
        self.points: list[NDArray[np.float64]] = []
        self.lines: list[tuple[int, int, str]] = []
        self.faces: list[tuple[list[int], str]] = []
        self.ignored: dict[str, int] = {"cylinders": 0, "circles": 0}

    @property
    def xyz(self) -> NDArray[np.float64]:
        return np.asarray(self.points, dtype=np.float64).reshape(-1, 3)


def thetau_to_matrix(t: ArrayLike, tu: ArrayLike) -> NDArray[np.float64]:
    """4x4 homogeneous matrix from a translation [m] and a theta-u rotation vector [rad] (ViSP's buildFrom)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(tu, dtype=np.float64)).as_matrix()
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


_LOAD_RE = re.compile(r"^\s*load\s*\((.*)\)", re.IGNORECASE)


def _params(rest: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for m in re.finditer(r"(\w+)\s*=\s*(\"[^\"]*\"|\S+)", rest):
        out[m.group(1)] = m.group(2).strip('"')
    return out


def _parse_vec3(text: str, angles: bool, src: str) -> NDArray[np.float64]:
    vals = [v.strip() for v in re.split(r"[;,]", text) if v.strip()]
    if len(vals) != 3:
        raise TemplateError(f"{src}: load(): expected 3 values in [{text}], got {len(vals)}")
    out = []
    for v in vals:
        deg = "deg" in v
        num = v.replace("deg", "").replace("rad", "").strip()
        try:
            x = float(num)
        except ValueError as exc:
            raise TemplateError(f"{src}: load(): {v!r} is not a number") from exc
        out.append(np.radians(x) if (angles and deg) else x)
    return np.asarray(out)


class _Lines:
    """Line reader that skips comment lines and blank lines (ViSP's removeComment)."""

    def __init__(self, text: str, src: str) -> None:
        self.rows = text.splitlines()
        self.i = 0
        self.src = src

    def peek(self) -> str | None:
        while self.i < len(self.rows):
            s = self.rows[self.i].strip()
            if s and not s.startswith("#"):
                return s
            self.i += 1
        return None

    def next(self, what: str) -> str:
        s = self.peek()
        if s is None:
            raise TemplateError(f"{self.src}: file ends early; expected {what}")
        self.i += 1
        return s

    def count(self, what: str, optional: bool = False) -> int:
        s = self.peek()
        if s is None:
            if optional:
                return 0
            raise TemplateError(f"{self.src}: file ends early; expected the number of {what}")
        self.i += 1
        tok = s.split("#")[0].split()
        try:
            n = int(tok[0])
        except (ValueError, IndexError) as exc:
            raise TemplateError(f"{self.src}: line {self.i}: expected the number of {what}, got {s!r}") from exc
        if n < 0 or n > 10_000_000:
            raise TemplateError(f"{self.src}: line {self.i}: bad number of {what}: {n}")
        return n


def _ints(tokens: list[str], n: int, src: str, line_no: int, what: str) -> list[int]:
    try:
        return [int(x) for x in tokens[:n]]
    except ValueError as exc:
        raise TemplateError(f"{src}: line {line_no}: {what}: expected {n} integers, got {tokens[:n]}") from exc


def _read_includes(
    rd: _Lines, p: Path, src: str, T: NDArray[np.float64], stack: tuple[str, ...], model: CaoModel
) -> None:
    """The ``load("part.cao", t=[...], tu=[...])`` lines at the top of a file, read into ``model``."""
    while True:
        s = rd.peek()
        if s is None or not s.lower().startswith("load"):
            break
        rd.i += 1
        mm = _LOAD_RE.match(s)
        if not mm:
            raise TemplateError(f"{src}: line {rd.i}: bad load() statement {s!r}")
        body = mm.group(1)
        fm = re.match(r'\s*"([^"]+)"(.*)', body)
        if not fm:
            raise TemplateError(f'{src}: line {rd.i}: load() needs a quoted file name, as load("part.cao")')
        inc = Path(fm.group(1))
        inc_path = inc if inc.is_absolute() else p.parent / inc
        rest = fm.group(2)
        t = np.zeros(3)
        tu = np.zeros(3)
        tm = re.search(r"\bt\s*=\s*\[([^\]]*)\]", rest)
        um = re.search(r"\btu\s*=\s*\[([^\]]*)\]", rest)
        if tm:
            t = _parse_vec3(tm.group(1), False, src)
        if um:
            tu = _parse_vec3(um.group(1), True, src)
        key = str(inc_path.resolve())
        if key in stack + (str(p),):
            warnings.warn(f"{src}: cyclic load() of {inc_path} ignored", stacklevel=3)
            continue
        read_cao(inc_path, T @ thetau_to_matrix(t, tu), stack + (str(p),), model)


def _read_points(rd: _Lines, src: str, T: NDArray[np.float64], model: CaoModel) -> int:
    """The point list (transformed by ``T`` into the model frame); returns its length."""
    n_pts = rd.count("points")
    R, tt = T[:3, :3], T[:3, 3]
    for _ in range(n_pts):
        s = rd.next("a point 'x y z'")
        tok = s.split("#")[0].split()
        try:
            xyz = np.array([float(x) for x in tok[:3]])
        except ValueError as exc:
            raise TemplateError(f"{src}: line {rd.i}: point: expected 3 numbers, got {s!r}") from exc
        if len(xyz) != 3 or not np.all(np.isfinite(xyz)):
            raise TemplateError(f"{src}: line {rd.i}: point: expected 3 finite numbers, got {s!r}")
        model.points.append(R @ xyz + tt)
    return n_pts


def read_cao(
    path: str | Path,
    _T: NDArray[np.float64] | None = None,
    _stack: tuple[str, ...] = (),
    _model: CaoModel | None = None,
) -> CaoModel:
    """Parse a .cao file (V1, or V2 whose points carry two extra image coordinates) with its includes."""
    p = Path(path).resolve()
    src = str(path)
    T = np.eye(4) if _T is None else _T
    model = CaoModel() if _model is None else _model
    try:
        text = p.read_text()
    except FileNotFoundError as exc:
        raise TemplateError(f"{src}: .cao file not found") from exc
    except UnicodeDecodeError as exc:
        raise TemplateError(f"{src}: not a text .cao file ({exc})") from exc
    rd = _Lines(text, src)
    head = rd.next("the version header V1")
    m = re.match(r"^V(\d+)", head)
    if not m:
        raise TemplateError(f"{src}: first line must be the format version 'V1', got {head!r}")
    version = int(m.group(1))
    if version not in (0, 1, 2):
        raise FormatVersionError(f"{src}: .cao format version V{version} is not supported (V1 expected)")
    _read_includes(rd, p, src, T, _stack, model)
    base = len(model.points)
    n_pts = _read_points(rd, src, T, model)
    n_local = n_pts

    def check(idx: list[int], what: str) -> list[int]:
        for k in idx:
            if k < 0 or k >= n_local:
                raise TemplateError(f"{src}: line {rd.i}: {what} uses point {k}, but the file has {n_local} points")
        return [base + k for k in idx]

    n_lines = rd.count("lines")
    local_lines: list[tuple[int, int]] = []
    for _ in range(n_lines):
        s = rd.next("a line 'i j'")
        tok = s.split()
        ij = check(_ints(tok, 2, src, rd.i, "line"), "line")
        name = _params(" ".join(tok[2:])).get("name", "")
        local_lines.append((ij[0], ij[1]))
        model.lines.append((ij[0], ij[1], name))
    n_fl = rd.count("faces from lines")
    in_face: set[tuple[int, int]] = set()
    for _ in range(n_fl):
        s = rd.next("a face from lines")
        tok = s.split()
        k = _ints(tok, 1, src, rd.i, "face from lines")[0]
        ids = _ints(tok[1:], k, src, rd.i, "face from lines")
        for li in ids:
            if li < 0 or li >= len(local_lines):
                raise TemplateError(
                    f"{src}: line {rd.i}: face uses line {li}, but the file has {len(local_lines)} lines"
                )
        paths = chain_edges(np.asarray([local_lines[li] for li in ids], dtype=np.int64))
        if len(paths) == 1 and paths[0][0] == paths[0][-1]:
            loop = [int(x) for x in paths[0][:-1]]
        else:  # not a closed chain: ViSP takes the lines' first points as the corners
            loop = [local_lines[li][0] for li in ids]
        for li in ids:
            in_face.add(local_lines[li])
        name = _params(" ".join(tok[1 + k :])).get("name", "")
        model.faces.append((loop, name))
    # lines that belong to a face from lines are edges of that face, not separate lines
    if in_face:
        keep = [ln for ln in model.lines[len(model.lines) - n_lines :] if (ln[0], ln[1]) not in in_face]
        model.lines = model.lines[: len(model.lines) - n_lines] + keep
    n_fp = rd.count("faces from points")
    for _ in range(n_fp):
        s = rd.next("a face from points")
        tok = s.split()
        k = _ints(tok, 1, src, rd.i, "face from points")[0]
        ids = check(_ints(tok[1:], k, src, rd.i, "face from points"), "face")
        if k < 3:
            raise TemplateError(f"{src}: line {rd.i}: a face needs at least 3 points, got {k}")
        name = _params(" ".join(tok[1 + k :])).get("name", "")
        model.faces.append((ids, name))
    n_cyl = rd.count("cylinders", optional=True)
    for _ in range(n_cyl):
        rd.next("a cylinder")
    n_cir = rd.count("circles", optional=True)
    for _ in range(n_cir):
        rd.next("a circle")
    if n_cyl or n_cir:
        warnings.warn(
            f"{src}: {n_cyl} cylinder(s) and {n_cir} circle(s) ignored (RockAR tracks straight edges only)",
            stacklevel=2,
        )
        model.ignored["cylinders"] += n_cyl
        model.ignored["circles"] += n_cir
    return model


def _newell(pts: NDArray[np.float64]) -> NDArray[np.float64]:
    n = np.zeros(3)
    for a, b in zip(pts, np.roll(pts, -1, axis=0)):
        n += np.array([(a[1] - b[1]) * (a[2] + b[2]), (a[2] - b[2]) * (a[0] + b[0]), (a[0] - b[0]) * (a[1] + b[1])])
    norm = np.linalg.norm(n)
    return n / norm if norm > 1e-15 else np.full(3, np.nan)


def _plane_from_name(name: str) -> int:
    m = re.search(r"plane_(-?\d+)", name or "")
    return int(m.group(1)) if m else -1


def cao_to_segments(
    model: CaoModel,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], dict[str, NDArray[Any]]]:
    """Segments (M,2,3), face normals (M,2,3), plane ids (M,) and the triangulated faces of a parsed model."""
    xyz = model.xyz
    # merge coincident points (includes may repeat them)
    key = np.round(xyz / 1e-7).astype(np.int64)
    _, uid, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    edges: dict[tuple[int, int], dict[str, Any]] = {}
    tris: list[list[int]] = []

    def add(i: int, j: int, normal: NDArray[np.floating[Any]] | None, pid: int) -> None:
        a, b = int(inv[i]), int(inv[j])
        if a == b:
            return
        k = (min(a, b), max(a, b))
        e = edges.setdefault(k, {"normals": [], "pid": pid})
        if normal is not None and len(e["normals"]) < 2:
            e["normals"].append(normal)
        if e["pid"] < 0:
            e["pid"] = pid

    for loop, name in model.faces:
        pts = xyz[loop]
        n = _newell(pts)
        pid = _plane_from_name(name)
        for a, b in zip(loop, loop[1:] + loop[:1]):
            add(a, b, n if np.all(np.isfinite(n)) else None, pid)
        u = [int(inv[i]) for i in loop]
        tris.extend([[u[0], u[k], u[k + 1]] for k in range(1, len(u) - 1)])
    for i, j, name in model.lines:
        add(i, j, None, _plane_from_name(name))
    uxyz = xyz[uid]
    keys = sorted(edges)
    segs = np.array([[uxyz[a], uxyz[b]] for a, b in keys], dtype=np.float64).reshape(-1, 2, 3)
    nrm = np.full((len(keys), 2, 3), np.nan)
    pids = np.full(len(keys), -1, dtype=np.int64)
    for m_, k in enumerate(keys):
        for s, n in enumerate(edges[k]["normals"]):
            nrm[m_, s] = n
        pids[m_] = edges[k]["pid"]
    patches = {"vertices": uxyz, "faces": np.asarray(tris, dtype=np.int64).reshape(-1, 3)}
    return segs, nrm, pids, patches


def import_cao(
    path: str | Path,
    cMo: NDArray[np.float64] | None = None,
    camera: dict[str, Any] | None = None,
    origin: ArrayLike | None = None,
) -> EdgeTemplate:
    """A template (kind ``CAO``) from a ViSP model; ``cMo`` (4x4) is the initial pose in ViSP's convention."""
    model = read_cao(path)
    segs, nrm, pids, patches = cao_to_segments(model)
    if len(segs) == 0:
        raise TemplateError(f"{path}: the model has no lines or faces, so no edges to track")
    T_init = np.eye(4) if cMo is None else np.linalg.inv(np.asarray(cMo, dtype=np.float64))
    return from_segments(
        segs,
        nrm,
        kind="CAO",
        plane_ids=pids,
        T_slope_camera_init=T_init,
        camera=camera,
        origin=origin,
        params={
            "source": str(path),
            "ignored": model.ignored,
            "n_faces": len(model.faces),
            "n_lines": len(model.lines),
        },
        patches=dict(patches) if len(patches["faces"]) else None,
    )


def _closed_loops(
    t: EdgeTemplate, tol: float = 1e-7
) -> tuple[NDArray[np.float64], NDArray[np.int64], list[tuple[list[int], int]], list[tuple[int, int, int]]]:
    """Unique points, per-segment point ids, closed same-plane loops (point ids, plane id) and leftover lines."""
    pts = t.segments.reshape(-1, 3)
    key = np.round(pts / tol).astype(np.int64)
    _, uid, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel().reshape(-1, 2)
    upts = pts[uid]
    faces: list[tuple[list[int], int]] = []
    used = np.zeros(len(t), dtype=bool)
    for pid in sorted(set(t.plane_ids.tolist())):
        if pid < 0:
            continue
        sel = np.flatnonzero((t.plane_ids == pid) & (inv[:, 0] != inv[:, 1]))
        if len(sel) < 3:
            continue
        e = inv[sel]
        key2 = {tuple(sorted(x)): s for x, s in zip(e.tolist(), sel.tolist())}
        for path in chain_edges(e):
            if len(path) >= 4 and path[0] == path[-1]:
                segs_in = [key2[tuple(sorted((int(a), int(b))))] for a, b in itertools.pairwise(path)]
                loop = [int(x) for x in path[:-1]]
                # counter-clockwise seen from outside: right-hand normal along the outward face normal
                n = _newell(upts[loop])
                ref = np.nanmean(t.face_normals[segs_in, 0], axis=0)
                if np.all(np.isfinite(ref)) and np.all(np.isfinite(n)):
                    if n @ ref < 0:
                        loop = loop[::-1]
                    faces.append((loop, pid))
                    used[segs_in] = True
    lines = [
        (int(inv[m, 0]), int(inv[m, 1]), int(t.plane_ids[m])) for m in np.flatnonzero(~used) if inv[m, 0] != inv[m, 1]
    ]
    return upts, inv, faces, lines


def write_cao(t: EdgeTemplate, path: str | Path) -> Path:
    """Export ``t`` as a ViSP V1 .cao file (slope frame coordinates [m]); returns the file written."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    upts, _, faces, lines = _closed_loops(t)
    out = ["V1", f"# RockAR template export: kind {t.kind}, {len(t)} segments, slope frame [m]"]
    out.append("# 3D Points")
    out.append(f"{len(upts)}")
    out.extend(f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in upts)
    out.append("# 3D Lines")
    out.append(f"{len(lines)}")
    out.extend(f"{a} {b}" + (f" name=plane_{pid}" if pid >= 0 else "") for a, b, pid in lines)
    out.append("# Faces from 3D lines")
    out.append("0")
    out.append("# Faces from 3D points (counter-clockwise seen from outside)")
    out.append(f"{len(faces)}")
    out.extend(f"{len(loop)} " + " ".join(str(i) for i in loop) + f" name=plane_{pid}" for loop, pid in faces)
    out.append("# 3D cylinders")
    out.append("0")
    out.append("# 3D circles")
    out.append("0")
    p.write_text("\n".join(out) + "\n")
    return p


def export_cao(t: EdgeTemplate, path: str | Path) -> Path:
    """Alias of :func:`write_cao`."""
    return write_cao(t, path)


def load_pose_file(path: str | Path) -> NDArray[np.float64]:
    """ViSP ``cMo`` from a .pos file (6 numbers: tx ty tz [m], theta-u [rad]) or a 3x4 / 4x4 matrix file."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError as exc:
        raise TemplateError(f"{p}: pose file not found") from exc
    nums: list[float] = []
    for row in text.splitlines():
        row = row.split("#")[0].replace(",", " ").replace("[", " ").replace("]", " ").replace(";", " ")
        for tok in row.split():
            try:
                nums.append(float(tok))
            except ValueError as exc:
                raise TemplateError(f"{p}: {tok!r} is not a number; a pose is 6 numbers or a 3x4 / 4x4 matrix") from exc
    if len(nums) == 6:
        T = thetau_to_matrix(nums[:3], nums[3:])
    elif len(nums) == 12:
        T = np.vstack([np.asarray(nums).reshape(3, 4), [0, 0, 0, 1]])
    elif len(nums) == 16:
        T = np.asarray(nums).reshape(4, 4)
    else:
        raise TemplateError(
            f"{p}: {len(nums)} numbers; a pose is 6 (tx ty tz tux tuy tuz, ViSP .pos) or a 3x4 / 4x4 matrix"
        )
    if not np.all(np.isfinite(T)):
        raise TemplateError(f"{p}: pose has NaN / inf")
    R = T[:3, :3]
    if (
        np.abs(R.T @ R - np.eye(3)).max() > 1e-4
        or abs(np.linalg.det(R) - 1) > 1e-4
        or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9
    ):
        raise TemplateError(f"{p}: the matrix is not a rigid transform (rotation + translation)")
    return T
