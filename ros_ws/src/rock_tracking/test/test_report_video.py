"""Videos browsers play and a report folder that travels (issue 26 part 5).

H.264 / yuv420p with ``moov`` first (checked with ffmpeg and by walking the MP4 boxes); the demo's report
folder is self-contained and headless Chromium plays its video (skipped without chromium, except under
``CI=true``).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import imageio_ffmpeg
import numpy as np
import pytest

from rock_tracking.video import VideoError, VideoWriter, moov_before_mdat, video_codec
from rockar_tools.session_report import SessionAnalysis, write_report

REPO = Path(__file__).resolve().parents[4]
CHROMIUM = Path("/usr/bin/chromium")


def test_writer_is_h264_yuv420p_faststart(tmp_path: Path) -> None:
    path = tmp_path / "odd.mp4"
    with VideoWriter(path, 15.0, (101, 75)) as w:  # odd sizes: padded for 4:2:0
        for k in range(20):
            f = np.zeros((75, 101, 3), np.uint8)
            f[:, 5 * k : 5 * k + 5] = (255, 128, 0)
            w.write(f)
        with pytest.raises(VideoError, match=r"\(75, 101, 3\) uint8"):
            w.write(np.zeros((74, 101, 3), np.uint8))
    assert video_codec(path) == ("h264", "yuv420p")
    assert moov_before_mdat(path)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert tuple(meta["size"]) == (102, 76)
    got = [np.frombuffer(b, np.uint8).reshape(76, 102, 3) for b in reader]
    assert len(got) == 20
    # the orange bar of frame 10 is where it was drawn (lossy codec: compare coarse colours)
    bar = got[10][:75, 52:53].astype(int).mean(axis=0)[0]
    assert abs(bar[0] - 255) < 40 and abs(bar[1] - 128) < 40 and bar[2] < 40
    with pytest.raises(VideoError, match="frame rate"):
        VideoWriter(tmp_path / "x.mp4", 0.0, (10, 10))


def _analysis() -> SessionAnalysis:
    t = np.linspace(0, 4, 40)
    return SessionAnalysis(
        bag="bags/low_light",
        counts={"/camera/image_raw/compressed": 121},
        duration_s=4.0,
        t0_ns=0,
        pose_t=t,
        pose_source=["EDGE"] * 30 + ["VIO"] * 10,
        edge_t=t,
        edge_inlier=np.full(40, 0.7),
        edge_state=["TRACKING"] * 40,
        err_t=t,
        err_trans_m=np.full(40, 0.01),
        err_rot_deg=np.full(40, 0.1),
        err_source=["EDGE"] * 40,
        latency_ms=np.full(40, 20.0),
        camera_frames=121,
        overlay_frames=121,
    )


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A report written with a bag's frames as its video and a figure from outside, then moved away."""
    from rock_msgs_py import contract as C
    from rockar_tools.demo import video_from_bag

    base = tmp_path_factory.mktemp("report")
    elsewhere = base / "prepared" / "discontinuities"
    elsewhere.mkdir(parents=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [1, 0])
    fig.savefig(elsewhere / "stereonet.png")
    plt.close(fig)
    video = base / "work" / "overlay.mp4"
    frames = video_from_bag(REPO / "bags" / "low_light", video, topic=C.TOPIC_IMAGE_COMPRESSED, fps=30.0)
    assert frames == 121
    out = base / "run" / "report"
    write_report(_analysis(), out, extra_figures={"stereonet": elsewhere / "stereonet.png"}, video=video)
    moved = base / "copied" / "report"
    shutil.copytree(out, moved)
    shutil.rmtree(base / "run")
    shutil.rmtree(base / "prepared")
    shutil.rmtree(base / "work")
    return moved


def test_report_folder_is_self_contained(report: Path) -> None:
    md = (report / "report.md").read_text()
    html = (report / "report.html").read_text()
    assert str(report.parent.parent) not in md + html  # no absolute path to where it was written
    import re

    links = re.findall(r"\]\(([^)]+)\)", md) + re.findall(r"src='([^']+)'", html)
    assert any(x.endswith(".mp4") for x in links) and any("stereonet" in x for x in links)
    for rel in links:
        assert not Path(rel).is_absolute() and (report / rel).is_file(), rel
    assert video_codec(report / "overlay.mp4") == ("h264", "yuv420p") and moov_before_mdat(report / "overlay.mp4")
    assert video_codec(report / "overlay.webm")[0] == "vp9"


def test_chromium_plays_the_report_video(report: Path) -> None:
    if not CHROMIUM.exists():
        msg = "Debian chromium is not installed: apt-get install chromium chromium-driver (scripts/bootstrap.sh)"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=["--autoplay-policy=no-user-gesture-required"])
        try:
            page = browser.new_page()
            page.goto((report / "report.html").as_uri())
            page.wait_for_function("document.querySelector('video').readyState >= 2", timeout=20000)
            state = page.evaluate(
                "() => { const v = document.querySelector('video'); v.play(); "
                "return [v.currentSrc, v.readyState, v.error && v.error.code] }"
            )
            assert state[0].endswith("overlay.mp4"), state  # the H.264 source is the one played
            t0 = page.evaluate("document.querySelector('video').currentTime")
            page.wait_for_function(f"document.querySelector('video').currentTime > {t0} + 0.5", timeout=20000)
            images = page.evaluate("Array.from(document.images).map(i => [i.src, i.complete && i.naturalWidth > 0])")
            assert images and all(ok for _, ok in images), images
        finally:
            browser.close()
