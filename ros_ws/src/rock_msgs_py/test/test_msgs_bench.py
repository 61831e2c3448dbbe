"""Smoke tests of the `rockar bench msgs` pieces (they measure, so only structure is asserted here)."""

from __future__ import annotations

import numpy as np
import pytest

from rockar_tools import bench_msgs


def test_measure_images_and_cloud_small() -> None:
    rng = np.random.default_rng(40)
    img = bench_msgs.measure_images(32, 24, rng)
    assert set(img) == {"copy", "to_msg", "to_img", "to_img_copy"}
    assert all(v > 0 for v in img.values())
    cloud = bench_msgs.measure_cloud(2000, rng, repeat=2)
    assert set(cloud) == {"build", "parse"} and all(v > 0 for v in cloud.values())


@pytest.mark.graph
def test_dds_two_process_transport_short() -> None:
    """One second of 64x48 frames to a subscriber process: frames cross, the child is always stopped."""
    res = bench_msgs.measure_dds(64, 48, rate_hz=20.0, duration_s=1.0, rng=np.random.default_rng(41))
    assert res["sent"] == 20
    assert 1 <= res["received"] <= 20  # best effort: the bench reports the ratio; here only that frames cross
    assert 100 <= res["domain"] <= 200
    assert np.isfinite(res["p50"]) and res["p50"] >= 0.0
