"""``rockar sim site`` / ``rockar sim session`` end to end on a tiny real site (issue 3 §1, §4)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rock_msgs_py import rosenv

rosenv.apply()

from rockar_tools.cli import main  # noqa: E402


def test_session_errors_name_the_fix(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sim", "session", "--site", str(tmp_path / "nosite"), "--out", str(tmp_path / "bag")])
    assert code == 2
    assert "rockar sim site" in capsys.readouterr().err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    code = main(["sim", "session", "--site", str(tmp_path), "--out", str(tmp_path / "full")])
    assert code == 2 and "not empty" in capsys.readouterr().err
    code = main(["sim", "session", "--site", str(tmp_path), "--out", str(tmp_path / "b2"), "--lux", "-1"])
    assert code == 2 and "lux" in capsys.readouterr().err


def test_sim_site_is_the_dfn_generator_and_names_bad_fields(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``sim site`` and its alias ``sim dfn`` take DfnSpec fields; a wrong one is named with the valid ones."""
    for cmd in ("site", "dfn"):
        code = main(["sim", cmd, "--out", str(tmp_path / cmd), "--face-set", "0", "--set", "hole_fraction=0"])
        err = capsys.readouterr().err
        assert code == 2 and "DfnSpec has no field 'hole_fraction'" in err and "weathering_radius_m" in err
        assert not (tmp_path / cmd).exists()


@pytest.mark.slow
def test_site_and_session_end_to_end(tmp_path: Path) -> None:
    """A small site, a 3 s session: ground truth is the pose the frame was rendered at."""
    from rock_msgs_py import contract as C
    from rock_msgs_py.image import compressed_to_array
    from rock_msgs_py.pose_msgs import pose_stamped_to_matrix, stamp_to_ns
    from rock_sim.site_io import load_site
    from rock_susceptibility.template.render import SiteRenderer
    from rock_tracking.bag import decode, open_bag

    site_dir = tmp_path / "site"
    assert main(["sim", "site", "--seed", "3", "--out", str(site_dir), "--set", "point_spacing_m=0.08"]) == 0
    assert (site_dir / "camera.yaml").is_file()
    bag = tmp_path / "front"
    args = ["sim", "session", "--site", str(site_dir), "--scenario", "front", "--seconds", "3", "--seed", "5"]
    assert main([*args, "--compressed", "--quiet", "--out", str(bag)]) == 0
    meta = json.loads((bag / "session.json").read_text())
    assert meta["format_version"] == 1 and meta["camera"]["frames"] == 91
    reader = open_bag(bag)
    frames = [decode(m) for m in reader.messages([C.TOPIC_IMAGE_COMPRESSED])]
    gts = [decode(m) for m in reader.messages([C.TOPIC_GT_POSE])]
    assert len(frames) == len(gts) == 91
    assert [stamp_to_ns(f.header.stamp) for f in frames] == [stamp_to_ns(g.header.stamp) for g in gts]
    site = load_site(site_dir)
    np.testing.assert_allclose(pose_stamped_to_matrix(gts[0]), site.T_slope_camera_init, atol=1e-9)
    renderer = SiteRenderer.from_site(site)
    w, h = site.camera_size
    for i in (0, 60):
        ref = renderer.render(site.camera_K, w, h, pose_stamped_to_matrix(gts[i]), noise=False).rgb.astype(float)
        img = compressed_to_array(frames[i]).astype(float)
        other = renderer.render(site.camera_K, w, h, pose_stamped_to_matrix(gts[(i + 45) % 91]), noise=False).rgb
        err_same = np.abs(img - ref).mean()
        err_other = np.abs(img - other.astype(float)).mean()
        assert err_same < 0.5 * err_other, (err_same, err_other)

    # the ingest node's synthetic sources play the same session (same poses, camera, stamps offset)
    from rock_tracking.ingest.config import IngestConfig, build_sources

    cfg = IngestConfig(
        camera_source="synthetic",
        imu_source="synthetic",
        synthetic_site_dir=str(site_dir),
        synthetic_scenario="front",
        synthetic_seconds=3.0,
        synthetic_seed=5,
    )
    src = build_sources(cfg, base_ns=10**18)
    assert src.calibration is not None and (src.calibration.width, src.calibration.height) == tuple(site.camera_size)
    fr = src.camera.read()
    assert fr is not None and fr.index == 0
    np.testing.assert_allclose(fr.T_slope_camera, pose_stamped_to_matrix(gts[0]), atol=1e-9)
    assert fr.stamp_ns == 10**18 + (stamp_to_ns(gts[0].header.stamp) - meta["start_time_ns"])
    img0 = compressed_to_array(frames[0]).astype(float)
    assert np.abs(fr.image.astype(float) - img0).mean() < 3.0  # same render (bag copy is JPEG q85)
    samples = src.imu.read_due()
    assert samples and samples[0].stamp_ns == 10**18
