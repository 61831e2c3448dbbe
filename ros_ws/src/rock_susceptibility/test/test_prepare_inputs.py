"""Issue 25 §5: ``rockar prepare`` refuses bad input at once — one line naming the file/option and the fix,
exit code 2, no traceback; a degenerate cloud (collinear, one point repeated) is an error, not a result."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest

from rock_susceptibility.cloud_io import CloudIOError, PointCloudData, require_surface
from rock_susceptibility.discontinuities.pipeline import DiscontinuityConfig, run_pipeline
from rockar_tools import cli_discontinuities, cli_susceptibility, cli_template


def _run(module, argv: list[str], capsys) -> tuple[int, str]:
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    code = module.run(parser.parse_args(argv))
    err = capsys.readouterr().err
    return code, err


def _one_line_error(err: str, *names: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip() and "%|" not in ln and "\r" not in ln]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in names:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def plane(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 10, (2000, 3))
    pts[:, 2] = 0.3 * pts[:, 0] + rng.normal(0, 0.01, 2000)
    path = tmp_path / "plane.xyz"
    np.savetxt(path, pts)
    return path


@pytest.mark.parametrize("kind", ["collinear", "identical"])
def test_degenerate_cloud_is_an_error_naming_the_file(tmp_path: Path, capsys, kind: str) -> None:
    rng = np.random.default_rng(1)
    if kind == "collinear":
        t = rng.uniform(0, 10, 3000)
        pts = np.c_[t, 2 * t, 0.5 * t + 1]
    else:
        pts = np.tile([[1.0, 2.0, 3.0]], (5000, 1))
    cloud = tmp_path / f"{kind}.xyz"
    np.savetxt(cloud, pts)
    code, err = _run(cli_discontinuities, [str(cloud), "--out", str(tmp_path / "o"), "--no-figures"], capsys)
    assert code == 2
    line = _one_line_error(err, f"{kind}.xyz", "degenerate")
    assert ("one line" in line) if kind == "collinear" else ("one position" in line)
    assert not (tmp_path / "o" / "joint_sets.json").exists()  # no invented result
    # the library refuses too, whoever calls it
    with pytest.raises(CloudIOError, match=f"{kind}.xyz"):
        run_pipeline(PointCloudData(xyz=pts.astype(np.float64), path=str(cloud)), DiscontinuityConfig())


def test_surfaces_pass_the_degeneracy_check() -> None:
    rng = np.random.default_rng(2)
    flat = np.c_[rng.uniform(0, 5, (500, 2)), np.zeros(500)]  # a planar slope is a surface
    require_surface(PointCloudData(xyz=flat))
    line = np.c_[np.linspace(0, 1, 500), np.zeros(500), np.zeros(500)]
    line[7, 1] = 0.05  # one point off the line: not collinear any more
    require_surface(PointCloudData(xyz=line))
    with pytest.raises(CloudIOError, match="only 3 point"):
        require_surface(PointCloudData(xyz=np.eye(3)))


def test_cloud_path_that_is_a_directory_or_text(tmp_path: Path, capsys) -> None:
    d = tmp_path / "scans"
    d.mkdir()
    code, err = _run(cli_discontinuities, [str(d), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "no such file" not in err
    _one_line_error(err, "scans", "is a directory")
    words = tmp_path / "notes.txt"
    words.write_text("hello world foo\nbar baz qux\n")
    code, err = _run(cli_discontinuities, [str(words), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "the cloud is empty" not in err
    _one_line_error(err, "notes.txt", "not a point cloud", "hello world foo")


@pytest.mark.parametrize("value", ["nan", "inf", "-0.1", "0"])
def test_subsample_checked_up_front(plane: Path, tmp_path: Path, capsys, value: str) -> None:
    code, err = _run(cli_discontinuities, [str(plane), "--subsample", value, "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    _one_line_error(err, "--subsample", "finite number > 0")
    assert not (tmp_path / "o").exists()  # refused before any work


@pytest.mark.parametrize("seed", ["999/999", "95/10", "45/400", "nan/10", "80"])
def test_seed_set_out_of_range_refused(plane: Path, tmp_path: Path, capsys, seed: str) -> None:
    code, err = _run(cli_discontinuities, [str(plane), "--seed-set", seed, "--out", str(tmp_path / "o")], capsys)
    assert code == 2
    _one_line_error(err, "--seed-set", seed, "80/120")
    cfg = DiscontinuityConfig(seeds=[[999.0, 999.0]])
    with pytest.raises(ValueError, match="seeds"):
        cfg.validate()
    with pytest.raises(ValueError, match="subsample_m"):
        DiscontinuityConfig(subsample_m=math.nan).validate()


def test_out_that_is_a_file_or_not_writable(plane: Path, tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "out.txt"
    blocker.write_text("")
    for out, why in ((blocker, "is not a directory"), (blocker / "sub", "cannot write there")):
        code, err = _run(cli_discontinuities, [str(plane), "--out", str(out), "--no-figures"], capsys)
        assert code == 2
        _one_line_error(err, str(out), why)
    js = tmp_path / "joint_sets.json"
    js.write_text('{"joint_sets": []}')
    code, err = _run(cli_susceptibility, [str(plane), "--joint-sets", str(js), "--out", str(blocker)], capsys)
    assert code == 2
    _one_line_error(err, str(blocker), "is not a directory")
    mesh = tmp_path / "m.obj"
    mesh.write_text("v 0 0 0\n")
    code, err = _run(cli_template, ["--mesh", str(mesh), "--joint-sets", str(js), "--out", str(blocker)], capsys)
    assert code == 2
    _one_line_error(err, str(blocker), "is not a directory")
