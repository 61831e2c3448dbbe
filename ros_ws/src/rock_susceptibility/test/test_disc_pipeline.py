"""End-to-end DSE pipeline on synthetic patch clouds and on the real qCompass LAZ: outputs, CLI, formats."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from disc_synth import patch_cloud

from rock_geometry.errors import ConfigError, FormatVersionError
from rock_susceptibility.cloud_io import PointCloudData, read_cloud, write_ply
from rock_susceptibility.discontinuities import DiscontinuityConfig, load_joint_sets, run_pipeline, write_outputs
from rock_susceptibility.discontinuities import pipeline as stages
from rock_susceptibility.discontinuities.outputs import JointSetsError, result_to_dict
from rock_susceptibility.orientation import angle_diff_deg

REPO = Path(__file__).resolve().parents[4]
REAL_LAZ = REPO.parent / "shared" / "data" / "real" / "qcompass-example" / "example_data.laz"
SETS = [(80.0, 120.0, 1.0), (35.0, 300.0, 0.8), (89.0, 30.0, 1.2), (60.0, 210.0, 0.9)]


@pytest.fixture(scope="module")
def patch_result():
    pc = patch_cloud(SETS, planes_per_set=5, seed=11)
    cloud = PointCloudData(pc.xyz, origin=np.array([244398.0, 6010935.0, 18.0]))
    return pc, run_pipeline(cloud, DiscontinuityConfig(dominant_min_points=800))


def test_sets_orientation_spacing_and_planes(patch_result) -> None:
    pc, r = patch_result
    assert len(r.joint_sets) == len(SETS)
    found = [(s.dip_deg, s.dip_direction_deg) for s in r.joint_sets]
    for dip, dd, spacing in SETS:
        err = [abs(d - dip) + angle_diff_deg(a, dd) for d, a in found]
        j = int(np.argmin(err))
        s = r.joint_sets[j]
        assert abs(s.dip_deg - dip) <= 2.0
        assert angle_diff_deg(s.dip_direction_deg, dd) <= 2.0 or dip > 88.5  # dd of a ~vertical plane may flip
        assert s.spacing_m == pytest.approx(spacing, rel=0.15)
        assert s.planes == 5
    true_dom = int((pc.plane_points >= 800).sum())
    assert sum(p.dominant for p in r.planes) == true_dom
    # every point of a true plane in one detected plane (purity of the segmentation)
    for pid in range(len(pc.plane_points)):
        labels = r.plane_labels[pc.plane_id == pid]
        top = np.bincount(labels[labels >= 0]).max()
        assert top / len(labels) > 0.95  # patches of different sets intersect: points near the crossing lines
    assert set(r.timings_s) == {"subsample", "local_planes", "sets", "planes", "statistics"}


def test_outputs_written_and_read_back(patch_result, tmp_path: Path) -> None:
    _, r = patch_result
    paths = write_outputs(r, tmp_path / "out")
    for key in ("joint_sets", "segmented_cloud", "stereonet", "segmented_3d", "report"):
        assert paths[key].is_file() and paths[key].stat().st_size > 0
    data = load_joint_sets(paths["joint_sets"])
    assert data["format_version"] == 1
    assert data["origin"] == [244398.0, 6010935.0, 18.0]
    assert [s["id"] for s in data["joint_sets"]] == [f"J{i + 1}" for i in range(len(r.joint_sets))]
    for key in ("dip_deg", "dip_direction_deg", "fisher_k", "share", "spacing_m", "persistence_m"):
        assert all(isinstance(s[key], float) for s in data["joint_sets"])
    plane = data["planes"][0]
    for key in ("id", "set_id", "centroid", "normal", "points", "area_m2", "extent_dip_m", "extent_strike_m"):
        assert key in plane
    assert plane["set_id"].startswith("J") and data["params"]["k"] == 30
    seg = read_cloud(paths["segmented_cloud"])
    np.testing.assert_array_equal(seg.origin, r.origin)
    np.testing.assert_array_equal(seg.fields["set_id"], r.set_labels)
    np.testing.assert_array_equal(seg.fields["plane_id"], r.plane_labels)
    np.testing.assert_allclose(seg.xyz, r.cloud.xyz, atol=1e-5)
    # one colour per set
    for s in range(len(r.joint_sets)):
        assert len(np.unique(seg.rgb[seg.fields["set_id"] == s], axis=0)) == 1
    assert "| J1 |" in paths["report"].read_text()


def test_load_joint_sets_rejects_bad_versions(tmp_path: Path) -> None:
    p = tmp_path / "j.json"
    p.write_text(json.dumps({"origin": [0, 0, 0], "joint_sets": [], "planes": []}))
    with pytest.raises(FormatVersionError, match="no format_version"):
        load_joint_sets(p)
    p.write_text(json.dumps({"format_version": 99, "origin": [0, 0, 0], "joint_sets": [], "planes": []}))
    with pytest.raises(FormatVersionError, match="99"):
        load_joint_sets(p)
    p.write_text(json.dumps({"format_version": 1, "origin": [0, 0, 0], "joint_sets": [{"id": "J1"}], "planes": []}))
    with pytest.raises(JointSetsError, match="lacks"):
        load_joint_sets(p)
    p.write_text("{not json")
    with pytest.raises(JointSetsError, match=r"j.json"):
        load_joint_sets(p)


def test_deterministic() -> None:
    pc = patch_cloud(SETS[:2], planes_per_set=3, seed=12)
    a = run_pipeline(PointCloudData(pc.xyz))
    b = run_pipeline(PointCloudData(pc.xyz))
    np.testing.assert_array_equal(a.set_labels, b.set_labels)
    np.testing.assert_array_equal(a.plane_labels, b.plane_labels)
    assert [s.dip_deg for s in a.joint_sets] == [s.dip_deg for s in b.joint_sets]


def test_stages_run_one_by_one_give_the_pipeline_result() -> None:
    pc = patch_cloud(SETS[:2], planes_per_set=5, seed=14)
    cfg = DiscontinuityConfig(dominant_min_points=300)
    whole = run_pipeline(PointCloudData(pc.xyz), cfg)
    cloud = stages.subsample_stage(PointCloudData(pc.xyz), cfg)
    lp = stages.local_planes_stage(cloud, cfg)
    sets = stages.sets_stage(cloud, lp, cfg)
    assert sets.set_labels.shape == (len(cloud),) and sets.slope_face_mask.dtype == bool
    planes = stages.planes_stage(cloud, lp, sets, cfg)
    joint_sets = stages.statistics_stage(lp, sets.detection, planes, cfg)
    np.testing.assert_array_equal(planes.set_labels, whole.set_labels)
    np.testing.assert_array_equal(planes.plane_labels, whole.plane_labels)
    assert len(joint_sets) == len(whole.joint_sets) == 2
    for a, b in zip(joint_sets, whole.joint_sets):
        np.testing.assert_array_equal(a.axis, b.axis)
        assert (a.id, a.points, a.planes, a.fisher_k, a.spacing_m) == (
            b.id,
            b.points,
            b.planes,
            b.fisher_k,
            b.spacing_m,
        )
    assert [p.points for p in planes.planes] == [p.points for p in whole.planes]
    assert planes.eps_m == whole.eps_m and planes.rejected_sets == whole.rejected_sets


def test_config_validation(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown"):
        DiscontinuityConfig.from_dict({"kk": 3}, "x.yaml")
    with pytest.raises(ConfigError, match="cone_deg"):
        DiscontinuityConfig.from_dict({"cone_deg": 120})
    for bad_k in (-1.0, float("nan")):
        with pytest.raises(ConfigError, match="spacing_strip_plane_k"):
            DiscontinuityConfig.from_dict({"spacing_strip_plane_k": bad_k})
    assert DiscontinuityConfig.from_dict({"spacing_strip_plane_k": 0}).spacing_strip_plane_k == 0
    for bad_k in (-0.5, float("inf")):
        with pytest.raises(ConfigError, match="plane_exposure_k"):
            DiscontinuityConfig.from_dict({"plane_exposure_k": bad_k})
    for key, bad in (
        ("merge_rms_ratio", 0.5),
        ("split_rms_ratio", 0.9),
        ("absorb_iterations", -1),
        ("absorb_rms_k", 0),
    ):
        with pytest.raises(ConfigError, match=key):
            DiscontinuityConfig.from_dict({"experimental": {key: bad}}, "x.yaml")
    with pytest.raises(ConfigError, match="unknown experimental"):
        DiscontinuityConfig.from_dict({"experimental": {"split": 2}}, "x.yaml")
    dse = {"merge_rms_ratio": None, "split_rms_ratio": 0, "absorb_iterations": 0}
    DiscontinuityConfig.from_dict({"experimental": dse})  # = DSE
    y = tmp_path / "c.yaml"
    y.write_text("discontinuities:\n  k: 20\n  n_sets: 2\n")
    cfg = DiscontinuityConfig.from_yaml(y)
    assert cfg.k == 20 and cfg.n_sets == 2
    packaged = REPO / "ros_ws" / "src" / "rock_susceptibility" / "config" / "discontinuities.yaml"
    assert DiscontinuityConfig.from_yaml(packaged) == DiscontinuityConfig()  # documented defaults = code defaults


def test_cli_semi_automatic(tmp_path: Path, capsys) -> None:
    from rockar_tools import cli_discontinuities as cli

    pc = patch_cloud(SETS[:3], planes_per_set=3, seed=13)
    src = tmp_path / "c.ply"
    write_ply(src, pc.xyz)
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    args = parser.parse_args([str(src), "--out", str(tmp_path / "o"), "--n-sets", "2", "--no-figures"])
    assert cli.run(args) == 0
    data = load_joint_sets(tmp_path / "o" / "joint_sets.json")
    assert len(data["joint_sets"]) == 2
    assert data["input_sha256"] and "| J2 |" in capsys.readouterr().out
    bad = parser.parse_args([str(tmp_path / "missing.ply"), "--out", str(tmp_path / "o2")])
    assert cli.run(bad) == 2


@pytest.mark.skipif(not REAL_LAZ.is_file(), reason=f"real-data sample not found at {REAL_LAZ} (../shared missing)")
def test_real_qcompass_laz_smoke(tmp_path: Path) -> None:
    """Robustness on a real SfM outcrop (no published joint orientations: plausibility only)."""
    cloud = read_cloud(REAL_LAZ, subsample=0.03)
    assert 30_000 < len(cloud) < 268_035
    assert cloud.origin[0] == 244398.0 and cloud.origin[1] == 6010935.0
    r = run_pipeline(cloud, DiscontinuityConfig(dominant_min_points=300))
    assert 1 <= len(r.joint_sets) <= 10
    assert all(0 <= s.dip_deg <= 90 and s.share > 0.01 for s in r.joint_sets)
    assert [s.share for s in r.joint_sets] == sorted((s.share for s in r.joint_sets), reverse=True)  # J1 most
    # the outcrop's large surfaces make pole peaks that the set validation rejects (one to four effective
    # planes): the points lie on density peaks all the same — assigned to sets or held by rejected peaks
    assert (r.set_labels >= 0).mean() > 0.1
    assert (r.set_labels >= 0).mean() + sum(x["share"] for x in r.rejected_sets) > 0.3
    assert len(r.planes) > 0
    paths = write_outputs(r, tmp_path / "real")
    data = load_joint_sets(paths["joint_sets"])
    assert data["input_sha256"] == "ec0a8547c840d754203263be459becd39f00f1d6e3a892e659bf90a760f00969"
    assert all(p.is_file() for p in paths.values())
    # the outcrop is a gently inclined surface: normals point up (outward) for nearly all points
    assert (r.local.normal[:, 2] > 0).mean() > 0.95


def test_rough_face_that_is_no_set_stays_apart_and_a_set_forming_the_face_is_reported() -> None:
    """The slope-face mode is judged like a set.  A rough face (one connected surface, 12 random undulations of
    2 cm) has no family of planes: it is the slope face apart (``slope_face`` with no ``set_id``), its points
    flagged.  A face made of four parallel planes of one set (0.8 m apart) is that set, ``forms_slope_face``.

    Known limitation, not asserted: the rough face's tilted facets also make a roughness "set" 17° off the face
    (64 small planes), with the thresholds before issue 29 as well as now."""
    rng = np.random.default_rng(3)
    u, v = np.meshgrid(np.arange(0, 10, 0.04), np.arange(0, 8, 0.04))
    u, v = u.ravel(), v.ravel()
    y = np.zeros(len(u))
    for _ in range(12):
        k, th, ph = rng.uniform(4, 12), rng.uniform(0, np.pi), rng.uniform(0, 2 * np.pi)
        y += 0.02 * np.sin(k * (np.cos(th) * u + np.sin(th) * v) + ph)
    face = np.c_[u, y + rng.normal(0, 0.003, len(u)), v]  # vertical face, outward +y
    others = patch_cloud([(35.0, 300.0, 0.8), (60.0, 90.0, 0.9)], planes_per_set=5, seed=4)
    cfg = DiscontinuityConfig(outward_hint=[0.0, 1.0, 0.0])
    rough = run_pipeline(PointCloudData(np.vstack([face, others.xyz + [5.0, 3.0, 4.0]])), cfg)
    data = result_to_dict(rough)
    assert data["slope_face"] is not None and data["slope_face"]["set_id"] is None
    assert rough.slope_face_mask is not None and rough.slope_face_mask[: len(face)].mean() > 0.3
    assert not any(s["forms_slope_face"] for s in data["joint_sets"])
    assert any(x.get("slope_face") for x in rough.rejected_sets)
    for dip, dd, _ in [(35.0, 300.0, 0.8), (60.0, 90.0, 0.9)]:  # the real sets are still there
        assert any(abs(s.dip_deg - dip) < 2 and angle_diff_deg(s.dip_direction_deg, dd) < 2 for s in rough.joint_sets)
    # the same face as four parallel planes of one set: a set, flagged
    steps = patch_cloud([(90.0, 180.0, 0.8)], planes_per_set=4, patch_size_m=(3.0, 5.0), seed=5)
    cfg = DiscontinuityConfig(outward_hint=[0.0, -1.0, 0.0])  # patches are no cliff: say where the face looks
    made = run_pipeline(PointCloudData(np.vstack([steps.xyz, others.xyz + [0.0, 3.0, 0.0]])), cfg)
    data = result_to_dict(made)
    flagged = [s for s in data["joint_sets"] if s["forms_slope_face"]]
    assert len(flagged) == 1 and data["slope_face"]["set_id"] == flagged[0]["id"]
    assert flagged[0]["planes"] >= 4 and abs(flagged[0]["spacing_m"] - 0.8) < 0.12


def test_sets_closer_than_the_separation_after_the_planes_are_one_set() -> None:
    """Two sets whose axes from planes end 1.5° apart share one family: the smaller joins the larger (points and
    planes), reported under ``merged``, its axis the mean of all their planes; a set 40° away is left alone."""
    from rock_susceptibility.discontinuities.planes import Plane
    from rock_susceptibility.discontinuities.sets import SetDetection
    from rock_susceptibility.orientation import dip_dipdir_to_normal

    cfg = DiscontinuityConfig()
    axes = np.array([dip_dipdir_to_normal(85, 190), dip_dipdir_to_normal(86, 191.5), dip_dipdir_to_normal(50, 90)])
    labels = np.repeat(np.array([0, 1, 2, -1], np.int32), [50, 20, 30, 5])

    def plane(s: int, normal: np.ndarray, start: int, n: int) -> Plane:
        c = np.zeros(3)
        return Plane(s, np.arange(start, start + n), c, normal, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, (0, 1, 0, 1))

    planes = [plane(0, axes[0], 0, 50), plane(1, axes[1], 50, 20), plane(2, axes[2], 70, 30)]
    det = SetDetection(axes.copy(), np.array([3.0, 2.0, 1.0]), None)  # type: ignore[arg-type]
    books = stages._PlaneBooks(det, labels.copy(), planes)
    stages._merge_sets_closer_than_separation(books, cfg)
    assert len(books.det.axes) == 2
    assert [p.set_index for p in books.planes] == [0, 0, 1]
    assert np.array_equal(books.set_labels, np.repeat(np.array([0, 0, 1, -1], np.int32), [50, 20, 30, 5]))
    w = np.array([50.0, 20.0])
    n = axes[:2]
    mean = np.linalg.eigh((n * w[:, None]).T @ n)[1][:, -1]
    assert abs(float(books.det.axes[0] @ mean)) == pytest.approx(1.0, abs=1e-9)
    assert np.allclose(books.det.axes[1], axes[2])
    (entry,) = books.det.merged
    assert entry["stage"] == "after the planes" and entry["angle_deg"] < cfg.min_separation_deg


def test_a_strip_fitted_nearer_another_set_goes_back_unless_it_runs_between_two_other_sets_planes() -> None:
    """Set A (axis z; planes at z = 0, 1, 3, tilted 3° either way about x) and set B 40° off it.  A 6 cm wide,
    2 m long strip at z = 2 runs along y, inside A's plane, but its fitted normal is tilted 25° about its long
    axis: 15° from B's axis, nearer B than A.  Such a normal is fixed only about the long axis, so the strip is
    tested as an edge strip first: it goes back on A's scanline as a narrow exposure (the missing plane at
    z = 2).  Flanked along its length by planes of two other sets, it is their crease and stays out."""
    from rock_susceptibility.discontinuities.planes import make_plane, neighbourhood_radius, set_frame
    from rock_susceptibility.discontinuities.sets import SetDetection

    rng = np.random.default_rng(11)
    a = np.array([0.0, 0.0, 1.0])
    b = np.array([np.sin(np.radians(40.0)), 0.0, np.cos(np.radians(40.0))])
    gx, gy = (g.ravel() for g in np.meshgrid(np.arange(0.0, 2.0, 0.02), np.arange(0.0, 2.0, 0.02)))
    blocks = [np.c_[gx, gy, z + sign * np.tan(np.radians(3.0)) * gy] for z, sign in ((0.0, 1), (1.0, -1), (3.0, 1))]
    t = np.radians(25.0)
    uu, vv = (g.ravel() for g in np.meshgrid(np.arange(0.0, 0.06, 0.01), np.arange(0.0, 2.0, 0.01)))
    blocks.append(np.c_[1.0 + uu * np.cos(t), vv, 2.0 - uu * np.sin(t)])
    xyz = np.concatenate(blocks) + rng.normal(0.0, 0.002, (sum(len(x) for x in blocks), 3))
    starts = np.cumsum([0] + [len(x) for x in blocks])
    rot = set_frame(a)
    planes = []
    for i in range(len(blocks)):
        idx = np.arange(starts[i], starts[i + 1])
        planes.append(make_plane(xyz[idx], np.tile(a, (len(idx), 1)), idx, rot, 0))
    strip = planes[-1]
    assert abs(float(strip.normal @ b)) > abs(float(strip.normal @ a))  # fitted nearer B
    det = SetDetection(np.array([a, b]), np.array([2.0, 1.0]), None)  # type: ignore[arg-type]
    cfg = DiscontinuityConfig()
    r = neighbourhood_radius(xyz, cfg.k)
    mean, _, n, n_other, n_strips, n_narrow = stages._scanline_spacing(planes, 0, det, cfg, xyz, r, planes)
    assert (n, n_other, n_strips, n_narrow) == (4, 0, 0, 1)
    assert mean == pytest.approx(1.0, abs=0.03)
    without, _, n3, *_ = stages._scanline_spacing(planes[:3], 0, det, cfg, xyz, r, planes)
    assert n3 == 3 and without == pytest.approx(1.5, abs=0.05)  # the plane at z = 2 missing
    # two other sets' planes along either side of the strip (0.5 and 2.5 cm off its edges): their crease
    sides = [xyz[starts[3] : starts[4]] + [dx, 0.0, 0.0] for dx in (-0.05, 0.07)]
    xyz2 = np.concatenate([xyz, *sides])
    n0 = len(xyz)
    spans = ((1, np.arange(n0, n0 + len(sides[0]))), (2, np.arange(n0 + len(sides[0]), len(xyz2))))
    flank = [make_plane(xyz2[idx], np.tile(a, (len(idx), 1)), idx, rot, k) for k, idx in spans]
    _, _, n_c, other_c, *_ = stages._scanline_spacing(planes, 0, det, cfg, xyz2, r, planes + flank)
    assert (n_c, other_c) == (3, 1)
    _, _, n_one, *_ = stages._scanline_spacing(planes, 0, det, cfg, xyz2, r, planes + flank[:1])
    assert n_one == 4  # one other set along it: a crease of one of A's planes with it, back on A's line
