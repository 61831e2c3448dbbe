"""The tiled kinematic stage (issue 28 §3): ``rockar prepare susceptibility`` per tile on Dask writes the untiled
stage's outputs, merged across tiles; COPC surveys are read through their spatial index."""

from __future__ import annotations

import argparse
import copy
import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import distributed
import laspy
import numpy as np
import pytest
from tiled_fixtures import loopback_client, write_las

from rock_geometry.errors import ConfigError
from rock_sim.dfn import default_dfn_spec, generate_dfn_site
from rock_susceptibility.cloud_io import read_cloud
from rock_susceptibility.discontinuities.evaluate import match_sets
from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig
from rock_susceptibility.discontinuities.tiled import (
    TileGrid,
    bin_survey,
    copc_survey,
    copc_tile_points,
    run_tiled,
    tile_raw_path,
)
from rock_susceptibility.kin_outputs import LAYER_FILES, read_summary
from rockar_tools import bench_discontinuities_tiled as bench_tiled
from rockar_tools import cli_prepare_all, cli_susceptibility, cli_susceptibility_tiled
from rockar_tools.cli_susceptibility_tiled import run_tiled_susceptibility

COPC_FIXTURE = Path(__file__).parent / "data" / "site.copc.laz"
ORIGIN = np.array([500_000.0, 4_100_000.0, 300.0])


@pytest.fixture(scope="module")
def client() -> Iterator[distributed.Client]:
    """Two in-process workers on loopback TCP (the ``--scheduler`` path)."""
    with loopback_client() as c:
        yield c


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:
    """A DFN cliff (8 x 5 m at 5 cm) as a georeferenced LAS, its true joint sets as a YAML list, and the config."""
    d = tmp_path_factory.mktemp("kin_tiled")
    spec = default_dfn_spec(3, width_m=8.0, height_m=5.0, point_spacing_m=0.05)
    s = generate_dfn_site(spec)
    las = d / "site.las"
    write_las(las, np.asarray(s.cloud_xyz, dtype=np.float64), ORIGIN)
    sets = [
        {"id": f"J{k + 1}", "dip_deg": j.dip_deg, "dip_direction_deg": j.dip_direction_deg, "spacing_m": j.spacing_m}
        | {"persistence_m": j.persistence_m}
        for k, j in enumerate(spec.joint_sets)
    ]
    js_path = d / "sets.json"
    js_path.write_text(json.dumps({"joint_sets": sets}))
    cfg = copy.deepcopy(cli_susceptibility.DEFAULTS)
    cfg["figures"] = False
    return las, js_path, cfg


_UNTILED: dict[str, Path] = {}


def _untiled(site: tuple[Path, Path, dict], tmp: pytest.TempPathFactory, mode: str) -> Path:
    """The untiled stage's directory for ``normals.mode`` ``mode`` (run once per module)."""
    if mode not in _UNTILED:
        las, js, cfg = site
        c = copy.deepcopy(cfg)
        c["normals"]["mode"] = mode
        out = tmp.mktemp(f"untiled_{mode}")
        cli_susceptibility.run_from_files(las, js, out, c, progress=False)
        _UNTILED[mode] = out
    return _UNTILED[mode]


@pytest.fixture(scope="module")
def untiled(site: tuple[Path, Path, dict], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _untiled(site, tmp_path_factory, "segment")


def _points(directory: Path, name: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    c = read_cloud(directory / name)
    return c.xyz + c.origin, c.fields


def _by_xyz(xyz: np.ndarray) -> np.ndarray:
    return np.lexsort(xyz.T[::-1])


def test_one_tile_is_the_untiled_stage_byte_for_byte(
    site: tuple[Path, Path, dict], untiled: Path, client: distributed.Client, tmp_path: Path
) -> None:
    """A tile larger than the survey: the same points, normals and order, so the merged writers give the same
    files as the untiled ones (the summary differs only in its timing, source and tiled blocks)."""
    las, js, cfg = site
    summary = run_tiled_susceptibility(las, js, tmp_path, cfg, tile_m=50.0, client=client, progress=False)
    assert summary["tiled"]["tiles"] == 1
    for name in (*LAYER_FILES.values(), "susceptibility_survey.ply"):
        assert (tmp_path / name).read_bytes() == (untiled / name).read_bytes(), name
    a, b = laspy.read(str(tmp_path / "susceptibility.laz")), laspy.read(str(untiled / "susceptibility.laz"))
    assert a.header.point_count == b.header.point_count
    assert np.array_equal(a.points.array, b.points.array)
    ref = read_summary(untiled)
    assert summary["stats"]["n_points"] == ref["stats"]["n_points"]
    for m in ("planar", "wedge", "toppling"):
        got, want = summary["stats"]["mechanisms"][m], ref["stats"]["mechanisms"][m]
        for k in ("n_feasible", "index_p50", "index_p90", "index_max", "per_set" if m != "wedge" else "per_pair"):
            assert got[k] == want[k], (m, k)
        assert got["index_mean"] == pytest.approx(want["index_mean"], rel=1e-12)


@pytest.mark.parametrize("mode", ["local", "segment"])
def test_tiles_merge_to_the_untiled_outputs(
    site: tuple[Path, Path, dict],
    client: distributed.Client,
    tmp_path: Path,
    tmp_path_factory: pytest.TempPathFactory,
    mode: str,
) -> None:
    """3 m tiles cut the 8 m cliff: every point is written once (its core tile's) and the areas add up.  With the
    paper's per-point k-NN normals (``local``) every per-point result is the untiled one; with the facet-scale
    normals (``segment``, the default) a facet cut by a border is fitted per tile, so the normals move slightly:
    measured here, feasibility agrees on 99.9 % of the points and the index within 0.0023 at the 95th percentile."""
    las, js, cfg = site
    c = copy.deepcopy(cfg)
    c["normals"]["mode"] = mode
    ref_dir = _untiled(site, tmp_path_factory, mode)
    summary = run_tiled_susceptibility(las, js, tmp_path, c, tile_m=3.0, client=client, progress=False)
    assert summary["tiled"]["tiles"] >= 3 and not summary["tiled"]["tiles_skipped"]
    ref = read_summary(ref_dir)
    assert summary["stats"]["n_points"] == ref["stats"]["n_points"]
    assert summary["stats"]["n_joint_set_points"] == pytest.approx(ref["stats"]["n_joint_set_points"], rel=0.02)
    assert summary["stats"]["total_area_m2"] == pytest.approx(ref["stats"]["total_area_m2"], rel=1e-9)
    xt, ft = _points(tmp_path, "susceptibility_survey.ply")
    xu, fu = _points(ref_dir, "susceptibility_survey.ply")
    it, iu = _by_xyz(xt), _by_xyz(xu)
    assert np.array_equal(xt[it], xu[iu])  # the same points, each once
    for m in ("planar", "wedge", "toppling"):
        st, su = ft[f"susceptibility_{m}"][it], fu[f"susceptibility_{m}"][iu]
        got, want = summary["stats"]["mechanisms"][m], ref["stats"]["mechanisms"][m]
        if mode == "local":
            assert np.array_equal(st, su), m
            assert got["n_feasible"] == want["n_feasible"] and got["index_p90"] == want["index_p90"]
            continue
        both = (st > 0) & (su > 0)
        assert ((st > 0) == (su > 0)).mean() >= 0.995, m
        assert np.percentile(np.abs(st - su)[both], 95) <= 0.01, m
        assert got["feasible_area_share"] == pytest.approx(want["feasible_area_share"], abs=0.005)
        assert got["index_p50"] == pytest.approx(want["index_p50"], abs=0.01)
    if mode == "local":
        assert np.array_equal(ft["dip"][it], fu["dip"][iu]) and np.array_equal(ft["overhang"][it], fu["overhang"][iu])
    for name in LAYER_FILES.values():  # every layer is a readable cloud with the untiled one's fields
        assert set(read_cloud(tmp_path / name).fields) == set(read_cloud(ref_dir / name).fields), name


def test_tiled_options_follow_a_tiled_joint_sets_file(tmp_path: Path) -> None:
    js = tmp_path / "joint_sets.json"
    js.write_text(json.dumps({"joint_sets": [], "tiled": {"tile_m": 25.0, "overlap_m": 2.0}}))
    parser = argparse.ArgumentParser()
    cli_susceptibility.add_arguments(parser)
    args = parser.parse_args(["c.laz", "--joint-sets", str(js), "--out", str(tmp_path / "o")])
    assert cli_susceptibility_tiled.tiled_options(args) == (25.0, 2.0)
    args = parser.parse_args(["c.laz", "--joint-sets", str(js), "--out", "o", "--tile-m", "10", "--overlap-m", "1"])
    assert cli_susceptibility_tiled.tiled_options(args) == (10.0, 1.0)
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps({"joint_sets": []}))
    args = parser.parse_args(["c.laz", "--joint-sets", str(plain), "--out", "o"])
    assert cli_susceptibility_tiled.tiled_options(args) is None
    args = parser.parse_args(["c.laz", "--joint-sets", str(plain), "--out", "o", "--subsample-m", "0.02"])
    with pytest.raises(ConfigError, match="--subsample-m only applies to the tiled mode"):
        cli_susceptibility_tiled.tiled_options(args)


def test_bad_tiled_input_names_the_fix(site: tuple[Path, Path, dict], tmp_path: Path) -> None:
    las, js, cfg = site
    bad = copy.deepcopy(cfg)
    bad["normals"]["use_file_normals"] = True
    with pytest.raises(ConfigError, match="use_file_normals is not available in tiled mode"):
        run_tiled_susceptibility(las, js, tmp_path, bad, tile_m=3.0, progress=False)
    with pytest.raises(ConfigError, match="--subsample-m -1"):
        run_tiled_susceptibility(las, js, tmp_path, cfg, tile_m=3.0, subsample_m=-1.0, progress=False)


def test_copc_tiles_are_read_by_bounds_queries(tmp_path: Path) -> None:
    """The committed COPC fixture (written with copc-lib, see data/make_copc_fixture.py): every tile read through
    the spatial index holds the same points as the tile binned from the same survey read as a plain LAZ stream."""
    survey = copc_survey(str(COPC_FIXTURE), str(tmp_path), 2.0, 0.5)
    assert survey.copc and survey.points == laspy.read(str(COPC_FIXTURE)).header.point_count
    binned = bin_survey(str(COPC_FIXTURE), str(tmp_path / "bin"), 2.0, 0.5, chunk_points=5000)
    assert binned.grid == survey.grid and np.allclose(binned.origin, survey.origin)
    assert np.degrees(np.arccos(min(1.0, abs(float(binned.outward @ survey.outward))))) < 10.0
    grid: TileGrid = survey.grid
    assert grid.nx * grid.ny >= 4
    for t in range(grid.nx * grid.ny):
        got = copc_tile_points(str(COPC_FIXTURE), t, grid, survey.origin)
        f = tile_raw_path(str(tmp_path / "bin"), t)
        want = np.fromfile(f, dtype=np.float64).reshape(-1, 3) if f.is_file() else np.zeros((0, 3))
        assert len(got) == len(want), t
        assert np.array_equal(got[_by_xyz(got)], want[_by_xyz(want)]), t
        if len(got):
            assert len(got) < survey.points  # a query reads the tile, not the survey


def test_copc_and_laz_reads_give_the_same_stages(
    site: tuple[Path, Path, dict], client: distributed.Client, tmp_path: Path
) -> None:
    """The COPC fixture read through its index and the same file read as a LAZ stream: the same sets from the
    tiled discontinuity stage, and the same per-point kinematic results (``local`` normals, compared by point)."""
    _, js, cfg = site
    plain = tmp_path / "plain.laz"
    shutil.copyfile(COPC_FIXTURE, plain)
    runs = {
        p: run_tiled(str(p), DiscontinuityConfig(), tile_m=3.0, client=client, progress=False)
        for p in (COPC_FIXTURE, plain)
    }
    a, b = runs[COPC_FIXTURE], runs[plain]
    assert a.info["read"] == "copc bounds queries" and b.info["read"] == "las stream binned"
    assert a.info["analysed_points"] == b.info["analysed_points"]
    m = match_sets(
        [(s.dip_deg, s.dip_direction_deg) for s in a.result.joint_sets],
        [(s.dip_deg, s.dip_direction_deg) for s in b.result.joint_sets],
    )
    assert len(m.pairs) == len(b.result.joint_sets) >= 1 and m.max_angle_deg < 0.5
    c = copy.deepcopy(cfg)
    c["normals"]["mode"] = "local"
    out = {}
    for p in (COPC_FIXTURE, plain):
        out[p] = tmp_path / p.name.replace(".", "_")
        s = run_tiled_susceptibility(p, js, out[p], c, tile_m=3.0, client=client, progress=False)
        assert s["stats"]["n_points"] == laspy.read(str(COPC_FIXTURE)).header.point_count
    xa, fa = _points(out[COPC_FIXTURE], "susceptibility_survey.ply")
    xb, fb = _points(out[plain], "susceptibility_survey.ply")
    ia, ib = _by_xyz(xa), _by_xyz(xb)
    assert np.array_equal(xa[ia], xb[ib])
    for k in ("susceptibility_planar", "susceptibility_wedge", "susceptibility_toppling", "overhang"):
        assert np.array_equal(fa[k][ia], fb[k][ib]), k


def test_prepare_all_runs_both_point_stages_tiled_and_caches(
    site: tuple[Path, Path, dict], client: distributed.Client, tmp_path: Path
) -> None:
    las, _, _ = site
    cfg = {"format_version": 1, "susceptibility": {"figures": False, "normals": {"mode": "local"}}}
    tiling = cli_prepare_all.Tiling(3.0, 1.0, client)
    logs: list[str] = []
    status = cli_prepare_all.run_chain(cfg, tmp_path, tmp_path / "out", cloud=las, tiling=tiling, log=logs.append)
    assert status["discontinuities"] == "ran" and status["susceptibility"] == "ran", logs
    joint = json.loads((tmp_path / "out" / "discontinuities" / "joint_sets.json").read_text())
    assert joint["tiled"]["tile_m"] == 3.0 and joint["joint_sets"]
    summary = read_summary(tmp_path / "out" / "susceptibility")
    assert summary["tiled"]["tiles"] >= 3 and summary["stats"]["n_points"] > 0
    again = cli_prepare_all.run_chain(cfg, tmp_path, tmp_path / "out", cloud=las, tiling=tiling, log=logs.append)
    assert again["discontinuities"] == "cached" and again["susceptibility"] == "cached"


def test_bench_keeps_unmeasured_tiled_keys_with_their_run_dates(tmp_path: Path) -> None:
    old = {
        "total_1m_s": 10.0,
        "total_5m_s": 15.0,
        "total_100m_s": 136.5,
        "kinematics_100m_s": 578.6,
        "tiled_keys_kept_from": "2026-12-24T08:45:42+0000: total_100m_s",
        "_meta": {"date": "2026-12-24T11:48:14+0000"},
    }
    p = tmp_path / "old.json"
    p.write_text(json.dumps(old))
    kept = bench_tiled._kept(str(p), {"kinematics_20m_s": 82.8}, single_size=True)
    assert kept["total_100m_s"] == 136.5 and kept["kinematics_100m_s"] == 578.6 and kept["total_1m_s"] == 10.0
    assert "total_5m_s" not in kept  # measured by every run
    dates = bench_tiled.kept_dates(kept["tiled_keys_kept_from"])
    assert dates == {
        "total_100m_s": "2026-12-24T08:45:42+0000",
        "kinematics_100m_s": "2026-12-24T11:48:14+0000",
        "total_1m_s": "2026-12-24T11:48:14+0000",
    }
    assert "total_1m_s" not in bench_tiled._kept(str(p), {}, single_size=False)
