"""``rockar calibrate camera`` / ``board`` (issue 24 §1) on a ChArUco board video rendered here through a known
plumb_bob camera (blur + noise), and its refusals."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from rock_geometry.camera import PinholeCamera
from rock_geometry.errors import ConfigError
from rock_sim.calib_scene import TRUE_D, TRUE_K, BoardRenderer, board_poses
from rock_tracking.calib.camera import (
    BoardDetector,
    BoardSpec,
    CalibrationRefused,
    Detection,
    ViewCollector,
    calibrate_views,
    output_camera,
    write_board_pdf,
)
from rockar_tools.cli import main as rockar

SPEC = BoardSpec()


@pytest.fixture(scope="module")
def board_video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """30 views of the board (lossless FFV1 video, 640x480)."""
    ren = BoardRenderer(SPEC)
    rng = np.random.default_rng(11)
    path = tmp_path_factory.mktemp("calib") / "board.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"FFV1"), 10.0, (640, 480), True)
    assert vw.isOpened()
    for R, t in board_poses(SPEC, 30, seed=3):
        vw.write(cv2.cvtColor(ren.render(R, t, rng), cv2.COLOR_GRAY2BGR))
    vw.release()
    return path


def test_calibrates_the_rendered_board_video_within_bounds(
    board_video: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "camera.yaml"
    assert rockar(["calibrate", "camera", str(board_video), "--out", str(out)]) == 0
    cam = PinholeCamera.from_yaml(out)
    assert (cam.width, cam.height, cam.distortion_model) == (640, 480, "plumb_bob")
    assert abs(cam.fx / TRUE_K[0, 0] - 1) <= 0.003 and abs(cam.fy / TRUE_K[1, 1] - 1) <= 0.003
    assert abs(cam.cx - TRUE_K[0, 2]) <= 1.0 and abs(cam.cy - TRUE_K[1, 2]) <= 1.0
    assert abs(cam.D[0] - TRUE_D[0]) < 0.02
    text = capsys.readouterr()
    assert "RMS" in text.out and "ready" in text.err and "cells [####/####/####]" in text.err
    # the same aspect ratio is scaled (and says so); another is refused
    big = tmp_path / "camera_1280.yaml"
    assert rockar(["calibrate", "camera", str(board_video), "--out", str(big), "--output-size", "1280x960"]) == 0
    assert "SCALED" in capsys.readouterr().out
    cam2 = PinholeCamera.from_yaml(big)
    assert (cam2.width, cam2.height) == (1280, 960) and cam2.fx == pytest.approx(2 * cam.fx)
    assert (
        rockar(
            ["calibrate", "camera", str(board_video), "--out", str(tmp_path / "x.yaml"), "--output-size", "1280x720"]
        )
        == 3
    )
    assert "another aspect ratio" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()


def test_too_few_views_and_a_board_never_seen_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ren = BoardRenderer(SPEC)
    rng = np.random.default_rng(5)
    few = tmp_path / "few"
    few.mkdir()
    for i, (R, t) in enumerate(board_poses(SPEC, 6, seed=1)):
        cv2.imwrite(str(few / f"{i:03d}.png"), ren.render(R, t, rng))
    assert rockar(["calibrate", "camera", str(few), "--out", str(tmp_path / "a.yaml")]) == 3
    err = capsys.readouterr().err
    assert "REFUSED" in err and "9 more views" in err and "tilt" in err
    blank = tmp_path / "blank"
    blank.mkdir()
    for i in range(4):
        cv2.imwrite(str(blank / f"{i}.png"), (rng.random((480, 640)) * 255).astype(np.uint8))
    assert rockar(["calibrate", "camera", str(blank), "--out", str(tmp_path / "b.yaml")]) == 3
    assert "never seen in 4 frames" in capsys.readouterr().err
    assert rockar(["calibrate", "camera", str(tmp_path / "nope"), "--out", str(tmp_path / "c.yaml")]) == 2
    assert "no such image folder" in capsys.readouterr().err


def _projected_views(n: int, seed: int, noise_px: float) -> ViewCollector:
    """Exact projections of the board corners (no rendering) with Gaussian pixel noise."""
    rng = np.random.default_rng(seed)
    col = ViewCollector(640, 480, min_views=10)
    pts = SPEC.corner_points()
    for R, t in board_poses(SPEC, n, seed):
        uv, _ = cv2.projectPoints(pts, cv2.Rodrigues(R)[0], t, TRUE_K, TRUE_D)
        uv = uv.reshape(-1, 2) + rng.normal(0, noise_px, (len(pts), 2))
        col.add(Detection(uv, pts.copy(), np.arange(len(pts))))
    return col


def test_outlier_views_are_rejected_and_a_high_rms_is_refused() -> None:
    col = _projected_views(24, 2, 0.1)
    bad = col.views[4]
    bad.image_points = bad.image_points + np.random.default_rng(0).normal(0, 1.5, bad.image_points.shape)
    res = calibrate_views(col)
    assert 4 in res.rejected and res.n_views == len(col.views) - len(res.rejected)
    assert abs(res.camera.fx / TRUE_K[0, 0] - 1) < 0.002 and res.rms_px < 0.2
    assert "rejected" in res.report()
    with pytest.raises(CalibrationRefused, match=r"reprojection RMS .* > 1.0 px"):
        calibrate_views(_projected_views(24, 3, 2.0))


def test_output_camera_scaling_rules() -> None:
    cam = PinholeCamera(640, 480, TRUE_K, TRUE_D)
    same, note = output_camera(cam, 640, 480)
    assert same is cam and "resolution used" in note
    half, note = output_camera(cam, 320, 240)
    assert half.fx == pytest.approx(cam.fx / 2) and "SCALED" in note
    with pytest.raises(CalibrationRefused, match="sensor crop is unknown"):
        output_camera(cam, 640, 360)


def test_board_pdf_and_checkerboard_detection(tmp_path: Path) -> None:
    pdf = write_board_pdf(SPEC, tmp_path / "board.pdf")
    assert pdf.read_bytes()[:5] == b"%PDF-"
    with pytest.raises(ConfigError, match="does not fit on A4"):
        write_board_pdf(BoardSpec(squares_x=14, square_m=0.03), tmp_path / "big.pdf")
    assert rockar(["calibrate", "board", "--out", str(tmp_path / "b2.pdf"), "--squares", "8x6"]) == 0
    checker = BoardSpec(kind="checkerboard", squares_x=9, squares_y=7, square_m=0.025)
    (R, t), *_ = board_poses(checker, 1, seed=0)
    img = BoardRenderer(checker).render(R, t, np.random.default_rng(0))
    det = BoardDetector(checker)(img)
    assert det is not None and len(det.ids) == 8 * 6
    uv, _ = cv2.projectPoints(det.object_points, cv2.Rodrigues(R)[0], t, TRUE_K, TRUE_D)
    assert np.sqrt(np.mean(np.sum((uv.reshape(-1, 2) - det.image_points) ** 2, axis=1))) < 0.3
