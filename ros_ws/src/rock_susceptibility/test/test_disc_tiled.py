"""The streamed, tiled discontinuity stage (issue 28 §3): same sets as the untiled pipeline, planes cut by a tile
border merged into one, chunked reading gives the same tiles, bad input errors name the value and the fix."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import distributed
import laspy
import numpy as np
import pytest
from tiled_fixtures import loopback_client, write_las

from rock_sim.dfn import default_dfn_spec, generate_dfn_site
from rock_susceptibility.cloud_io import CloudIOError, PointCloudData
from rock_susceptibility.discontinuities.evaluate import match_sets
from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig, DiscontinuityResult, run_pipeline
from rock_susceptibility.discontinuities.tiled import (
    TiledError,
    TiledPlane,
    TiledResult,
    bin_survey,
    check_tiling,
    copc_survey,
    make_client,
    run_tiled,
    tile_raw_path,
    write_tiled_outputs,
)

TILE_M = 3.0


@pytest.fixture(scope="module")
def client() -> Iterator[distributed.Client]:
    """A client of a scheduler on loopback TCP (the ``--scheduler`` path), its two workers threads of this process."""
    with loopback_client() as c:
        yield c


def test_bad_worker_count_names_the_value() -> None:
    with pytest.raises(TiledError, match="--workers 0"):
        make_client(workers=0)


@pytest.fixture(scope="module")
def site_las(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """A small DFN cliff (8 x 5 m at 5 cm) in georeferenced coordinates, and its local points as the LAS holds them."""
    site = generate_dfn_site(default_dfn_spec(3, width_m=8.0, height_m=5.0, point_spacing_m=0.05))
    path = tmp_path_factory.mktemp("tiled") / "site.las"
    origin = np.array([500_000.0, 4_100_000.0, 300.0])
    write_las(path, np.asarray(site.cloud_xyz, dtype=np.float64), origin)
    las = laspy.read(str(path))
    xyz = np.stack([las.x, las.y, las.z], axis=1) - np.floor(np.asarray(las.header.mins))
    return path, xyz


@pytest.fixture(scope="module")
def runs(site_las: tuple[Path, np.ndarray], client: distributed.Client) -> tuple[DiscontinuityResult, TiledResult]:
    path, xyz = site_las
    cfg = DiscontinuityConfig()
    untiled = run_pipeline(PointCloudData(xyz), cfg)
    tiled = run_tiled(str(path), DiscontinuityConfig(), tile_m=TILE_M, client=client, progress=False)
    return untiled, tiled


def test_tiled_sets_match_untiled_within_half_a_degree(runs: tuple[DiscontinuityResult, TiledResult]) -> None:
    untiled, tiled = runs
    assert tiled.info["tiles"] >= 3  # the 8 m cliff is cut by two or more borders
    u = [(s.dip_deg, s.dip_direction_deg) for s in untiled.joint_sets]
    t = [(s.dip_deg, s.dip_direction_deg) for s in tiled.result.joint_sets]
    m = match_sets(t, u)
    assert len(t) == len(u) == len(m.pairs)
    assert m.max_angle_deg <= 0.5
    # every analysed point counted once: the tiles' cores partition the survey
    assert tiled.info["analysed_points"] == pytest.approx(len(untiled.cloud), rel=0.02)


def test_a_plane_cut_by_a_tile_border_is_one_plane(runs: tuple[DiscontinuityResult, TiledResult]) -> None:
    untiled, tiled = runs
    assert tiled.info["planes_cut_by_border"] >= 1
    x0 = float(np.floor(untiled.cloud.xyz[:, 0].min()))  # the tile grid starts at the survey's minimum x
    borders = x0 + TILE_M * np.arange(1, 4)
    crossing = [
        p
        for p in untiled.planes[:10]
        if any(
            untiled.cloud.xyz[p.point_index, 0].min() < b < untiled.cloud.xyz[p.point_index, 0].max() for b in borders
        )
    ]
    assert crossing, "the site should have a large plane across a tile border"
    for p in crossing:
        near = [q for q in tiled.result.planes if np.linalg.norm(q.centroid - p.centroid) < 0.3]
        assert near, f"untiled plane of {p.points} points at {p.centroid.round(2)} has no tiled counterpart"
        q = max(near, key=lambda q: q.points)
        assert isinstance(q, TiledPlane) and len(q.tiles) >= 2  # pieces of two tiles, merged
        assert q.points == pytest.approx(p.points, rel=0.15)
        cos = abs(float(np.dot(q.normal, p.normal)))
        assert np.degrees(np.arccos(min(cos, 1.0))) < 1.0


def test_outputs_written_with_the_untiled_writers(
    runs: tuple[DiscontinuityResult, TiledResult], tmp_path: Path
) -> None:
    _, tiled = runs
    paths = write_tiled_outputs(tiled, tmp_path)
    assert {"joint_sets", "sets_csv", "planes_csv"} <= set(paths)
    text = paths["joint_sets"].read_text()
    assert '"tiled"' in text and '"planes"' in text
    assert len(paths["planes_csv"].read_text().splitlines()) == len(tiled.result.planes) + 1


def test_chunked_reading_gives_the_same_tiles(site_las: tuple[Path, np.ndarray], tmp_path: Path) -> None:
    path, _ = site_las
    whole = bin_survey(str(path), str(tmp_path / "whole"), TILE_M, 0.5, chunk_points=10**9)
    small = bin_survey(str(path), str(tmp_path / "small"), TILE_M, 0.5, chunk_points=7_777)
    assert whole.tile_points == small.tile_points and len(whole.tile_points) >= 3
    for t in whole.tile_points:  # same points in the same order (laspy's scaling may differ by 1 ulp per chunk)
        a = np.fromfile(tile_raw_path(whole.work_dir, t)).reshape(-1, 3)
        np.testing.assert_allclose(np.fromfile(tile_raw_path(small.work_dir, t)).reshape(-1, 3), a, rtol=0, atol=1e-9)
    # margins: more memberships than points, each point in exactly one core
    assert sum(whole.tile_points.values()) > whole.points
    cores = 0
    for t in whole.tile_points:
        xyz = np.fromfile(tile_raw_path(whole.work_dir, t)).reshape(-1, 3)
        cores += int(whole.grid.core_mask(xyz, t).sum())
    assert cores == whole.points
    np.testing.assert_allclose(small.outward, whole.outward, atol=1e-9)


def test_a_reused_work_dir_gives_the_same_tiles(site_las: tuple[Path, np.ndarray], tmp_path: Path) -> None:
    """A second run into the same ``--work-dir`` (an interrupted run left its tile files) rewrites each tile's file
    instead of appending to it; a COPC survey's work dir is created like a binned one's."""
    path, _ = site_las
    first = bin_survey(str(path), str(tmp_path / "w"), TILE_M, 0.5)
    before = {t: tile_raw_path(first.work_dir, t).read_bytes() for t in first.tile_points}
    again = bin_survey(str(path), str(tmp_path / "w"), TILE_M, 0.5, chunk_points=7_777)
    assert again.tile_points == first.tile_points
    for t, raw in before.items():
        assert len(tile_raw_path(again.work_dir, t).read_bytes()) == len(raw), t
    copc = Path(__file__).parent / "data" / "site.copc.laz"
    assert Path(copc_survey(str(copc), str(tmp_path / "new" / "work"), TILE_M, 0.5).work_dir).is_dir()


@pytest.mark.parametrize(
    ("tile", "overlap", "words"),
    [(0.0, 0.0, "--tile-m"), (float("nan"), 0.0, "--tile-m"), (-5.0, 1.0, "--tile-m"), (4.0, 2.0, "--overlap-m")],
)
def test_bad_tile_size_or_overlap_names_the_value_and_the_fix(tile: float, overlap: float, words: str) -> None:
    with pytest.raises(TiledError, match=words):
        check_tiling(tile, overlap)


def test_missing_or_wrong_file_is_a_clear_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.laz"
    with pytest.raises(CloudIOError, match=r"nope\.laz: no such file"):
        bin_survey(str(missing), str(tmp_path / "w"), 10.0)
    ply = tmp_path / "cloud.ply"
    ply.write_text("ply\n")
    with pytest.raises(CloudIOError, match="reads LAS/LAZ"):
        bin_survey(str(ply), str(tmp_path / "w"), 10.0)
    bad = tmp_path / "bad.las"
    bad.write_bytes(b"LASF" + b"\0" * 50)
    with pytest.raises(CloudIOError, match=r"bad\.las: cannot read"):
        bin_survey(str(bad), str(tmp_path / "w"), 10.0)


def test_cli_errors(tmp_path: Path) -> None:
    from rockar_tools.cli import main

    out = str(tmp_path / "out")
    assert main(["prepare", "discontinuities", str(tmp_path / "x.las"), "--out", out, "--workers", "2"]) == 2
    assert main(["prepare", "discontinuities", str(tmp_path / "x.las"), "--out", out, "--tile-m", "-1"]) == 2
    assert main(["prepare", "discontinuities", str(tmp_path / "x.las"), "--out", out, "--tile-m", "10"]) == 2
