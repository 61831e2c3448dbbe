"""Tests of the synthetic site's data model, formats and ground truth (rock_sim.site, site_io) on the site
generator's output (a DFN site, rock_sim.dfn): determinism, save / load, conforming exact mesh, cloud,
overhangs, realised set orientations, the failure-zone oracle, edges, TIR and init pose.  The DFN's own
properties (realised spacing, joint faces, weathering) are in test_sim_dfn.py."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rock_geometry.errors import FormatVersionError
from rock_sim.dfn import default_dfn_spec, generate_dfn_site
from rock_sim.kinematics_gt import facet_margins
from rock_sim.site import FORMAT_VERSION, GT_FILE, realised_set_orientations
from rock_sim.site_io import load_site, save_site
from rock_sim.site_spec import SiteError
from rock_susceptibility.orientation import (
    angle_diff_deg,
    dip_dipdir_to_normal,
    intersection_trend_plunge,
    normal_to_dip_dipdir,
)


def small_spec(seed: int = 0, n_sets: int = 4, **kw):
    """A DFN site of the default size (10 x 8 m; smaller ones may lack overhangs) at 5 cm spacing."""
    args = {"texel_m": 0.02, "point_spacing_m": 0.05}
    args.update(kw)
    return default_dfn_spec(seed, n_sets=n_sets, **args)


@pytest.fixture(scope="module")
def site():
    return generate_dfn_site(small_spec(1))


# --------------------------------------------------------------------------- determinism, io


def test_same_seed_gives_identical_site(site):
    again = generate_dfn_site(small_spec(1))
    for name in (
        "vertices",
        "faces",
        "face_facet",
        "uv",
        "texture",
        "cloud_xyz",
        "cloud_rgb",
        "cloud_normal",
        "cloud_facet",
    ):
        a, b = getattr(site, name), getattr(again, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert np.array_equal(a, b), name
    assert json.dumps(site.ground_truth) == json.dumps(again.ground_truth)


def test_other_seed_gives_other_site(site):
    other = generate_dfn_site(small_spec(2, make_cloud=False))
    assert other.vertices.shape != site.vertices.shape or not np.allclose(other.vertices, site.vertices)
    assert other.ground_truth["joint_sets"] != site.ground_truth["joint_sets"]


def test_save_load_round_trip(site, tmp_path):
    save_site(site, tmp_path)
    for f in ("site.obj", "site.mtl", "site_texture.png", "cloud.ply", GT_FILE):
        assert (tmp_path / f).is_file(), f
    back = load_site(tmp_path)
    for name in (
        "vertices",
        "faces",
        "face_facet",
        "uv",
        "texture",
        "cloud_xyz",
        "cloud_rgb",
        "cloud_normal",
        "cloud_facet",
    ):
        a, b = getattr(site, name), getattr(back, name)
        assert a.shape == b.shape, name
        assert np.array_equal(a, b), name
    assert back.ground_truth == json.loads(json.dumps(site.ground_truth))
    assert len(back.facets) == len(site.facets)
    assert np.allclose(back.facet_normals, site.facet_normals)
    assert np.array_equal(back.T_slope_camera_init, site.T_slope_camera_init)
    assert np.array_equal(back.tir_corners, site.tir_corners)
    s0, p0, _ = site.edge_segments()
    s1, p1, _ = back.edge_segments()
    assert np.array_equal(p0, p1) and np.allclose(s0, s1)
    # the MTL references the texture; the PLY header names the fields downstream readers expect
    assert "map_Kd site_texture.png" in (tmp_path / "site.mtl").read_text()
    header = (tmp_path / "cloud.ply").read_bytes()[:600].decode("ascii", "replace")
    for prop in ("float x", "uchar red", "float nx", "int facet_id", "binary_little_endian"):
        assert prop in header


def test_version_errors(site, tmp_path):
    save_site(site, tmp_path)
    gt = json.loads((tmp_path / GT_FILE).read_text())
    gt["format_version"] = FORMAT_VERSION + 41
    (tmp_path / GT_FILE).write_text(json.dumps(gt))
    with pytest.raises(FormatVersionError, match="format_version"):
        load_site(tmp_path)
    del gt["format_version"]
    (tmp_path / GT_FILE).write_text(json.dumps(gt))
    with pytest.raises(FormatVersionError, match="missing format_version"):
        load_site(tmp_path)
    with pytest.raises(SiteError, match="missing"):
        load_site(tmp_path / "nowhere")


def test_default_spec_validation():
    with pytest.raises(SiteError, match="n_sets"):
        default_dfn_spec(0, n_sets=7)
    with pytest.raises(SiteError, match="unknown"):
        default_dfn_spec(0, no_such_field=1)
    with pytest.raises(SiteError, match="sample_step_m"):
        generate_dfn_site(default_dfn_spec(0, sample_step_m=0.0))


# --------------------------------------------------------------------------- mesh and facets


def test_mesh_is_conforming_and_labels_exact(site):
    V, F = site.vertices, site.faces
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    assert (area2 > 0).all()
    n /= area2[:, None]
    fn = site.face_normals
    # outward winding and the exact facet plane
    big = area2 > 1e-6
    assert np.all(np.einsum("ij,ij->i", n[big], fn[big]) > 1 - 1e-6)
    pts = np.array([f.point for f in site.facets])[site.face_facet]
    off = np.einsum("fkj,fj->fk", tri - pts[:, None, :], fn)
    assert np.abs(off).max() < 1e-6
    # every edge is used by two triangles except on the outer rectangle (no T-junctions, no cracks)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    uniq, cnt = np.unique(e, axis=0, return_counts=True)
    assert cnt.max() == 2
    border = uniq[cnt == 1]
    uvw = site.frame.to_face(V)
    du0, dv0, du1, dv1 = site.ground_truth["main_face"]["domain_uv"]
    on_edge = (
        (np.abs(uvw[:, 0] - du0) < 1e-6)
        | (np.abs(uvw[:, 0] - du1) < 1e-6)
        | (np.abs(uvw[:, 1] - dv0) < 1e-6)
        | (np.abs(uvw[:, 1] - dv1) < 1e-6)
    )
    assert on_edge[border].all()


def test_facets_are_consistent(site):
    areas = np.bincount(
        site.face_facet,
        0.5
        * np.linalg.norm(
            np.cross(*(site.vertices[site.faces][:, [1, 2]] - site.vertices[site.faces][:, [0]]).transpose(1, 0, 2)),
            axis=1,
        ),
        len(site.facets),
    )
    for f in site.facets:
        assert abs(np.linalg.norm(f.normal) - 1) < 1e-9
        dip, dd = normal_to_dip_dipdir(f.normal)
        assert abs(dip - f.dip_deg) < 1e-9 and angle_diff_deg(dd, f.dip_direction_deg) < 1e-9
        assert f.overhang == (f.normal[2] < 0)
        assert abs(areas[f.id] - f.area_m2) < 1e-9 * max(1.0, f.area_m2)
        if len(f.polygon):
            assert np.abs((f.polygon - f.point) @ f.normal).max() < 1e-6
    # the surface faces the observer (south): every outward normal has a component towards -y, except the
    # walls of the height field's steps (normal across the face; test_sim_dfn bounds their area)
    faces_out = np.array([f.kind != "step" for f in site.facets])
    assert faces_out.sum() >= 10
    assert (site.facet_normals[faces_out] @ site.frame.e_w > 0.1).all()


def test_cloud_matches_facets(site):
    spec = site.spec
    n_f = site.facet_normals[site.cloud_facet]
    assert np.allclose(site.cloud_normal, n_f, atol=1e-6)
    pts = np.array([f.point for f in site.facets])[site.cloud_facet]
    dist = np.einsum("ij,ij->i", site.cloud_xyz - pts, n_f)
    rough = max(js.roughness_m for js in spec.joint_sets)  # the JRC-like amplitude of the DFN sets
    assert np.abs(dist).max() < 6 * (spec.noise_m + rough)
    assert 0.3 * spec.noise_m < np.std(dist) < 3 * (spec.noise_m + rough)
    # even spacing: nearest-neighbour distance close to the design spacing
    d, _ = cKDTree(site.cloud_xyz).query(site.cloud_xyz, k=2)
    med = np.median(d[:, 1])
    assert 0.5 * spec.point_spacing_m < med < 1.1 * spec.point_spacing_m
    # no holes in the true site's cloud (the survey simulator makes them): one point per spacing^2
    expected = sum(f.area_m2 for f in site.facets) / spec.point_spacing_m**2
    assert 0.85 * expected < len(site.cloud_xyz) < 1.02 * expected
    # colours come from the texture: not constant, rock-like (no saturated colours)
    rgb = site.cloud_rgb.astype(float)
    assert rgb.std(axis=0).min() > 5
    assert np.abs(rgb[:, 0] - rgb[:, 2]).mean() < 40


def test_cloud_normals_agree_with_local_plane_fits(site):
    """PCA normals of the cloud (what DSE will compute) agree with the true facet normals."""
    xyz, lab = site.cloud_xyz, site.cloud_facet
    big = [f.id for f in site.facets if f.area_m2 > 1.0]
    assert len(big) >= 5
    for fid in big[:12]:
        p = xyz[lab == fid]
        c = p - p.mean(axis=0)
        _w, v = np.linalg.eigh(c.T @ c)
        n = v[:, 0]
        ang = math.degrees(math.acos(min(1.0, abs(float(n @ site.facets[fid].normal)))))
        assert ang < 2.0, (fid, ang)


def test_overhangs_present(site):
    ov = [f for f in site.facets if f.overhang]
    assert len(ov) >= 5
    assert all(f.normal[2] < 0 for f in ov)
    assert sum(f.area_m2 for f in ov) > 1.0
    mask = site.overhang_mask
    assert 0 < mask.sum() < len(mask)
    assert (site.cloud_normal[mask, 2] < 0).all() and (site.cloud_normal[~mask, 2] >= 0).all()
    assert sorted(site.ground_truth["overhang_facet_ids"]) == sorted(f.id for f in ov)


def _axial_deg(a, b):
    """Angle [deg] between two unit vectors as axes (sign ignored)."""
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


def test_realised_set_orientations(site):
    """The ground truth's realised set means: the point-weighted axial mean of each set's facets — one axis
    for the sub-vertical set whose normals point both up and down (a plain mean of the normals would tip
    towards the horizontal), near the configured mean but not equal to it."""
    gt = site.ground_truth
    real = realised_set_orientations(gt)
    counts = np.bincount(site.cloud_facet, minlength=max(f.id for f in site.facets) + 1)
    n_exposed = 0
    for k, (js, (dip, dd)) in enumerate(zip(gt["joint_sets"], real)):
        fs = [f for f in site.facets if f.set_id == k and f.kind == "joint"]
        assert js["realised"]["facets"] == len(fs) and js["realised"]["points"] == sum(counts[f.id] for f in fs)
        if not fs:  # a set the excavation does not expose: no realised orientation
            assert math.isnan(dip) and math.isnan(dd)
            continue
        n_exposed += 1
        axis = dip_dipdir_to_normal(dip, dd)
        mean = dip_dipdir_to_normal(js["dip_deg"], js["dip_direction_deg"])

        # the realised axis lies within the cone of its facets' normals about the configured mean (as axes:
        # the sub-vertical set's normals point both up and down); how far depends on the set's scatter and
        # on how few planes the excavation exposes (a handful per set on a DFN site, one may carry most points)
        ang = _axial_deg(axis, mean)
        assert ang <= max(_axial_deg(f.normal, mean) for f in fs) + 1e-6, (k, ang)
        # it is the axis the facets' normals scatter least about (point-weighted)
        w = counts[[f.id for f in fs]].astype(float)
        n = np.array([f.normal for f in fs])

        def spread(a, w=w, n=n):
            return float(np.sum(w * (1.0 - (n @ a) ** 2)))

        rng = np.random.default_rng(k)
        for _ in range(20):
            other = axis + rng.normal(0.0, 0.02, 3)
            assert spread(axis) <= spread(other / np.linalg.norm(other)) + 1e-9
    assert n_exposed >= 3
    j1 = gt["joint_sets"][0]
    assert j1["subvertical"] and real[0][0] > 80.0
    assert real != [(js["dip_deg"], js["dip_direction_deg"]) for js in gt["joint_sets"]]
    # ground truth written before the field existed: the designed means
    old = {"joint_sets": [{k: v for k, v in js.items() if k != "realised"} for js in gt["joint_sets"]]}
    assert realised_set_orientations(old) == [(js["dip_deg"], js["dip_direction_deg"]) for js in gt["joint_sets"]]


def test_tir_and_init_pose(site):
    gt = site.ground_truth
    # TIR: a rectangle on the main face at the observer's altitude, facing the init camera
    c = np.array(gt["tir"]["corners"])
    assert c.shape == (4, 3) and c[:, 2].min() < 1.0 and c[:, 2].max() < 6.0
    T = np.array(gt["init_pose"]["T_slope_camera"])
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    z_axis = T[:3, 2]
    assert abs(z_axis[2]) < 1e-9 and z_axis[1] > 0.99  # level, looking north
    assert T[1, 3] < c[:, 1].min() - 3


# --------------------------------------------------------------------------- failure zones


def _oracle(normal, sets, t=20.0, min_plunge=5.0):
    """Plain restatement of the paper's table (eqs. 3–11), independent of kinematics_gt, with the ground
    truth's sliding floor: a plane or wedge axis plunging less than ``min_plunge`` [deg] cannot slide."""
    dip, dd = (float(x) for x in normal_to_dip_dipdir(normal))
    over = normal[2] < 0
    planar, topp, wedge = set(), set(), set()
    for i, (bi, ai) in enumerate(sets):
        if over:
            if angle_diff_deg(dd, ai + 180) < t and bi > min_plunge:
                planar.add(i)
            if angle_diff_deg(dd, ai) < t:
                topp.add(i)
        else:
            if angle_diff_deg(dd, ai) < t and min_plunge < bi < dip:
                planar.add(i)
            if angle_diff_deg(dd, ai + 180) < t and 90 - bi < dip:
                topp.add(i)
    for i in range(len(sets)):
        for j in range(i + 1, len(sets)):
            tr, pl = (float(x) for x in intersection_trend_plunge(sets[i][0], sets[i][1], sets[j][0], sets[j][1]))
            if over:
                ok = angle_diff_deg(dd, tr + 180) < t
            else:
                ok = angle_diff_deg(dd, tr) < t and pl < dip
            if ok and pl > min_plunge:
                wedge.add((i, j))
    return planar, wedge, topp


def test_failure_zones_match_oracle_and_are_nonempty(site):
    gt = site.ground_truth
    fz = gt["failure_zones"]
    sets = [(js["dip_deg"], js["dip_direction_deg"]) for js in gt["joint_sets"]]
    P = {z["facet_id"]: set(z["set_ids"]) for z in fz["planar"]}
    Tt = {z["facet_id"]: set(z["set_ids"]) for z in fz["toppling"]}
    Wd = {z["facet_id"]: {tuple(p) for p in z["set_pairs"]} for z in fz["wedge"]}
    for f in site.facets:
        p, w, t = _oracle(f.normal, sets)
        assert P.get(f.id, set()) == p, f.id
        assert Tt.get(f.id, set()) == t, f.id
        assert Wd.get(f.id, set()) == w, f.id
    n = len(site.facets)
    amb = set(fz["ambiguous_facet_ids"])
    for mech in ("planar", "wedge", "toppling"):
        ids = {z["facet_id"] for z in fz[mech]}
        clear_pos = ids - set(fz["ambiguous"][mech])
        assert len(clear_pos) >= 3, mech
        assert len(ids) < n, mech  # not everything is feasible
        assert set(fz["ambiguous"][mech]) <= amb


def test_ambiguity_marks_near_boundary_facets(site):
    gt = site.ground_truth
    fz = gt["failure_zones"]
    sets = [(js["dip_deg"], js["dip_direction_deg"]) for js in gt["joint_sets"]]
    for f in site.facets[:200]:
        m = facet_margins(tuple(f.normal), sets)
        for mech in ("planar", "wedge", "toppling"):
            if abs(m[mech].margin) < gt["failure_zones"]["ambiguity_deg"]:
                assert f.id in fz["ambiguous"][mech]
            if f.id not in fz["ambiguous"][mech]:
                # perturbing the normal by 2.5 degrees never changes a clear facet's outcome
                rng = np.random.default_rng(f.id)
                for _ in range(4):
                    ax = np.cross(f.normal, rng.normal(size=3))
                    ax /= np.linalg.norm(ax)
                    a = math.radians(2.5)
                    nn = f.normal * math.cos(a) + np.cross(ax, f.normal) * math.sin(a)
                    m2 = facet_margins(tuple(nn), sets)
                    assert (m2[mech].margin > 0) == (m[mech].margin > 0)


def test_hand_worked_kinematics():
    """Blocks one can draw: a south-facing 75° face with simple sets."""
    south75 = (0.0, -math.sin(math.radians(75)), math.cos(math.radians(75)))
    sets = [(45.0, 180.0), (70.0, 0.0), (60.0, 130.0), (60.0, 230.0)]
    m = facet_margins(south75, sets)
    assert m["planar"].feasible_items == [(0,)]  # 45° out-dipping joint daylights in a 75° face
    assert m["toppling"].feasible_items == [(1,)]  # 70° into-slope joint: 90-70=20 < 75
    assert (2, 3) in m["wedge"].feasible_items  # the symmetric pair's axis plunges south
    # an overhang facing south-down: the south-dipping joint slides out, the north-dipping one topples
    over = (0.0, -0.5, -math.sqrt(0.75))
    mo = facet_margins(over, sets)
    assert (0,) in mo["planar"].feasible_items and (1,) in mo["toppling"].feasible_items
    # wrap-around at 0/360: a face dipping 355° with a set dipping 10° towards 5°
    n = np.array(
        [
            math.sin(math.radians(80)) * math.sin(math.radians(355)),
            math.sin(math.radians(80)) * math.cos(math.radians(355)),
            math.cos(math.radians(80)),
        ]
    )
    assert facet_margins(tuple(n), [(30.0, 5.0)])["planar"].feasible_items == [(0,)]


def test_five_sets_generate():
    """With the gentle bedding J5 the site still has every mechanism and its overhangs."""
    s = generate_dfn_site(small_spec(4, n_sets=5, make_cloud=False, texel_m=0.04))
    assert len(s.joint_sets) == 5
    fz = s.ground_truth["failure_zones"]
    for mech in ("planar", "wedge", "toppling"):
        assert len(fz[mech]) > 0, mech
    assert any(f.overhang for f in s.facets)
    assert {f.set_id for f in s.facets} >= {0, 1, 2, 3}


def test_edge_segments_lie_on_both_planes(site):
    segs, pairs, normals = site.edge_segments()
    assert len(segs) > 50
    pts = np.array([f.point for f in site.facets])
    for k in (0, 1):
        ok = pairs[:, k] >= 0
        f = pairs[ok, k]
        for end in (0, 1):
            d = np.einsum("ij,ij->i", segs[ok, end] - pts[f], site.facet_normals[f])
            assert np.abs(d).max() < 1e-6
    assert np.isnan(normals[pairs[:, 1] < 0, 1]).all()
    assert np.allclose(normals[pairs[:, 1] >= 0, 1], site.facet_normals[pairs[pairs[:, 1] >= 0, 1]])
    lengths = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
    assert (lengths > 0).all()
    # sharp edges of dominant planes exist (what the tracker locks on)
    cosang = np.einsum("ij,ij->i", normals[:, 0], np.nan_to_num(normals[:, 1]))
    assert ((cosang < math.cos(math.radians(30))) & (lengths > 0.8) & (pairs[:, 1] >= 0)).sum() >= 10


@pytest.mark.parametrize("seed", [10, 11])
def test_invariants_hold_across_seeds(seed):
    """Every mechanism has clearly feasible facets and there are overhangs, not on a lucky seed only."""
    s = generate_dfn_site(small_spec(seed, make_cloud=False, texel_m=0.04))
    fz = s.ground_truth["failure_zones"]
    for mech in ("planar", "wedge", "toppling"):
        assert len({z["facet_id"] for z in fz[mech]} - set(fz["ambiguous"][mech])) >= 2, mech
    assert any(f.overhang and f.area_m2 > 0.3 for f in s.facets)
