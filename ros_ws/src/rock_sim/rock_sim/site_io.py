"""Reading and writing a synthetic site directory (the formats a UAV SfM pipeline gives).

``site.obj`` + ``site.mtl`` + ``site_texture.png`` (textured mesh), ``cloud.ply`` (binary
PLY: x y z float32, red green blue, nx ny nz, facet_id), ``mesh_labels.npz`` (triangle →
facet) and the versioned ``ground_truth.json``. The data model is in :mod:`.site`, whose
``Site.save``, ``load_site`` and ``read_cloud_ply`` call these functions.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from rock_geometry.errors import FormatVersionError
from rock_sim.geometry import FaceFrame
from rock_sim.site import (
    CLOUD_FILE,
    FORMAT_VERSION,
    GT_FILE,
    KIND,
    LABELS_FILE,
    MTL_FILE,
    OBJ_FILE,
    TEXTURE_FILE,
    Facet,
    Site,
)
from rock_sim.site_spec import JointSetSpec, SiteError, SiteSpec


def _write_obj(d: Path, vertices: NDArray[Any], faces: NDArray[Any], uv: NDArray[Any], fnormals: NDArray[Any]) -> None:
    (d / MTL_FILE).write_text(
        f"# RockAR synthetic site material\nnewmtl rock\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {TEXTURE_FILE}\n"
    )
    F = len(faces)
    lines = [
        f"# RockAR synthetic site mesh (slope frame, metres), format_version {FORMAT_VERSION}",
        f"mtllib {MTL_FILE}",
    ]
    lines.append("\n".join(f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()))
    lines.append("\n".join(f"vt {s!r} {t!r}" for s, t in uv.reshape(-1, 2).astype(np.float64).tolist()))
    lines.append("\n".join(f"vn {x:.9f} {y:.9f} {z:.9f}" for x, y, z in fnormals))
    lines.append("usemtl rock")
    f1 = faces + 1
    vt = np.arange(3 * F).reshape(F, 3) + 1
    lines.append(
        "\n".join(
            f"f {a}/{ta}/{k} {b}/{tb}/{k} {c}/{tc}/{k}"
            for k, ((a, b, c), (ta, tb, tc)) in enumerate(zip(f1.tolist(), vt.tolist()), start=1)
        )
    )
    (d / OBJ_FILE).write_text("\n".join(lines) + "\n")


def _read_obj(path: Path) -> tuple[NDArray[np.float64], NDArray[np.int32], NDArray[np.float32]]:
    v, vt, fv, ft = [], [], [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                v.append(line.split()[1:4])
            elif line.startswith("vt "):
                vt.append(line.split()[1:3])
            elif line.startswith("f "):
                parts = [p.split("/") for p in line.split()[1:]]
                if len(parts) != 3:
                    raise SiteError(f"{path}: only triangles are supported, got a face with {len(parts)} corners")
                fv.append([int(p[0]) - 1 for p in parts])
                ft.append([int(p[1]) - 1 if len(p) > 1 and p[1] else -1 for p in parts])
    V = np.array(v, np.float64).reshape(-1, 3)
    Fv = np.array(fv, np.int32).reshape(-1, 3)
    VT = np.array(vt, np.float32).reshape(-1, 2)
    Ft = np.array(ft, np.int64).reshape(-1, 3)
    uv = VT[Ft] if len(VT) and (Ft >= 0).all() else np.zeros((len(Fv), 3, 2), np.float32)
    return V, Fv, uv


_PLY_FIELDS = [
    ("x", "<f4"),
    ("y", "<f4"),
    ("z", "<f4"),
    ("red", "u1"),
    ("green", "u1"),
    ("blue", "u1"),
    ("nx", "<f4"),
    ("ny", "<f4"),
    ("nz", "<f4"),
    ("facet_id", "<i4"),
]
_PLY_TYPES = {"<f4": "float", "u1": "uchar", "<i4": "int", "<f8": "double"}


def _write_ply(path: Path, xyz: NDArray[Any], rgb: NDArray[Any], nrm: NDArray[Any], facet: NDArray[Any]) -> None:
    arr = np.zeros(len(xyz), dtype=_PLY_FIELDS)
    arr["x"], arr["y"], arr["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    arr["red"], arr["green"], arr["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    arr["nx"], arr["ny"], arr["nz"] = nrm[:, 0], nrm[:, 1], nrm[:, 2]
    arr["facet_id"] = facet
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment RockAR synthetic site cloud, slope frame [m], origin 0 0 0",
    ]
    header.append(f"comment format_version {FORMAT_VERSION}")
    header.append(f"element vertex {len(arr)}")
    header += [f"property {_PLY_TYPES[t]} {n}" for n, t in _PLY_FIELDS]
    header.append("end_header")
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(arr.tobytes())


def read_cloud_ply(path: str | Path) -> dict[str, NDArray[Any]]:
    """Read a binary little-endian PLY vertex element (as written by :meth:`Site.save`) into field arrays."""
    p = Path(path)
    inv = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8", "uchar": "u1", "uint8": "u1"}
    inv.update({"int": "<i4", "int32": "<i4", "uint": "<u4", "short": "<i2", "ushort": "<u2", "char": "i1"})
    with open(p, "rb") as fh:
        if fh.readline().strip() != b"ply":
            raise SiteError(f"{p}: not a PLY file")
        fields, n, fmt = [], None, None
        while True:
            line = fh.readline()
            if not line:
                raise SiteError(f"{p}: truncated PLY header")
            tok = line.decode("ascii", "replace").split()
            if not tok:
                continue
            if tok[0] == "format":
                fmt = tok[1]
            elif tok[0] == "element":
                if tok[1] != "vertex" and n is not None:
                    break
                n = int(tok[2])
            elif tok[0] == "property" and n is not None:
                if tok[1] == "list":
                    raise SiteError(f"{p}: list properties are not supported in the vertex element")
                fields.append((tok[2], inv[tok[1]]))
            elif tok[0] == "end_header":
                break
        if fmt != "binary_little_endian":
            raise SiteError(f"{p}: PLY format {fmt!r} not supported here; expected binary_little_endian")
        if n is None:
            raise SiteError(f"{p}: the PLY header has no vertex element")
        data = np.frombuffer(fh.read(), dtype=np.dtype(fields), count=n)
    return {name: data[name].copy() for name, _ in fields}


def save_site(site: Site, directory: str | Path) -> Path:
    """Write site.obj/.mtl/_texture.png, cloud.ply, mesh_labels.npz and ground_truth.json into ``directory``."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    _write_obj(d, site.vertices, site.faces, site.uv, site.face_normals)
    if not cv2.imwrite(str(d / TEXTURE_FILE), cv2.cvtColor(site.texture, cv2.COLOR_RGB2BGR)):
        raise SiteError(f"could not write {d / TEXTURE_FILE}")
    _write_ply(d / CLOUD_FILE, site.cloud_xyz, site.cloud_rgb, site.cloud_normal, site.cloud_facet)
    np.savez_compressed(d / LABELS_FILE, format_version=FORMAT_VERSION, face_facet=site.face_facet)
    (d / GT_FILE).write_text(json.dumps(site.ground_truth, indent=1))
    return d


def load_site(directory: str | Path) -> Site:
    """Read a directory written by :meth:`Site.save`; raises FormatVersionError on a bad version."""
    d = Path(directory)
    gt_path = d / GT_FILE
    if not gt_path.is_file():
        raise SiteError(f"{gt_path}: missing; a site directory needs {GT_FILE} (write one with Site.save)")
    gt = json.loads(gt_path.read_text())
    ver = gt.get("format_version")
    if ver is None:
        raise FormatVersionError(f"{gt_path}: missing format_version; expected {FORMAT_VERSION}")
    if ver != FORMAT_VERSION:
        raise FormatVersionError(f"{gt_path}: unsupported format_version {ver!r}; this reader knows {FORMAT_VERSION}")
    if gt.get("kind") != KIND:
        raise SiteError(f"{gt_path}: kind {gt.get('kind')!r} is not {KIND!r}")
    spec_d = dict(gt["spec"])
    spec_d["joint_sets"] = [JointSetSpec(**js) for js in spec_d.get("joint_sets", [])]
    known = set(SiteSpec.__dataclass_fields__)
    spec = SiteSpec(**{k: v for k, v in spec_d.items() if k in known})
    V, Fv, uv = _read_obj(d / OBJ_FILE)
    lab = np.load(d / LABELS_FILE)
    if int(lab["format_version"]) != FORMAT_VERSION:
        raise FormatVersionError(f"{d / LABELS_FILE}: unsupported format_version {int(lab['format_version'])}")
    face_facet = lab["face_facet"].astype(np.int32)
    if len(face_facet) != len(Fv):
        raise SiteError(f"{d / LABELS_FILE}: {len(face_facet)} labels for {len(Fv)} faces in {OBJ_FILE}")
    tex = cv2.imread(str(d / TEXTURE_FILE), cv2.IMREAD_COLOR)
    if tex is None:
        raise SiteError(f"{d / TEXTURE_FILE}: missing or unreadable texture")
    tex = cv2.cvtColor(tex, cv2.COLOR_BGR2RGB)
    cl = read_cloud_ply(d / CLOUD_FILE)
    xyz = np.stack([cl["x"], cl["y"], cl["z"]], axis=1).astype(np.float64)
    rgb = np.stack([cl["red"], cl["green"], cl["blue"]], axis=1).astype(np.uint8)
    nrm = np.stack([cl["nx"], cl["ny"], cl["nz"]], axis=1).astype(np.float32)
    facets = [Facet.from_json(f) for f in gt["facets"]]
    ff = gt["main_face"]["face_frame"]
    frame = FaceFrame(*(np.asarray(ff[k], np.float64) for k in ("origin", "e_u", "e_v", "e_w")))
    cam = gt["camera"]
    return Site(
        spec=spec,
        vertices=V,
        faces=Fv,
        face_facet=face_facet,
        uv=uv.astype(np.float32),
        texture=np.asarray(tex, np.uint8),
        cloud_xyz=xyz,
        cloud_rgb=rgb,
        cloud_normal=nrm,
        cloud_facet=cl["facet_id"].astype(np.int32),
        facets=facets,
        joint_sets=list(spec.joint_sets),
        ground_truth=gt,
        T_slope_camera_init=np.asarray(gt["init_pose"]["T_slope_camera"], np.float64),
        tir_corners=np.asarray(gt["tir"]["corners"], np.float64),
        camera_K=np.asarray(cam["K"], np.float64),
        camera_size=(int(cam["width"]), int(cam["height"])),
        camera_D=np.asarray(cam["D"], np.float64),
        frame=frame,
    )
