"""The look-away metrics separate the error the VIO inherits at the loss from what it grows out of view."""

from __future__ import annotations

import numpy as np
import pytest

from rock_tracking.vio.metrics import segment_metrics, summarise
from rock_tracking.vio.replay import FrameRecord


def _records(offset_at: float, growth_m_s: float) -> list[FrameRecord]:
    """30 Hz: 1 s EDGE, 12 s out of view (VIO pose off by ``offset_at`` [m] + ``growth_m_s`` x time along x),
    1 s EDGE; the camera walks 0.1 m/s along y."""
    out = []
    for i in range(int(14 * 30)):
        t = i / 30.0
        T_gt = np.eye(4)
        T_gt[1, 3] = 0.1 * t
        away = 1.0 <= t < 13.0
        T_vio = T_gt.copy()
        if away:
            T_vio[0, 3] += offset_at + growth_m_s * (t - 1.0)
        cov = np.eye(6) * 1e-4
        out.append(
            FrameRecord(
                int(t * 1e9),
                "VIO" if away else "EDGE",
                T_vio,
                cov,
                T_vio,
                cov,
                T_gt,
                not away,
                "LOST" if away else "TRACKING",
                False,
                0.0,
                0.0,
                [],
                1.0,
                1.0,
            )
        )
    return out


@pytest.mark.parametrize(("offset", "growth"), [(0.05, 0.0), (0.0, 0.005), (0.02, 0.003)])
def test_loss_error_is_what_the_drift_starts_from(offset: float, growth: float) -> None:
    recs = _records(offset, growth)
    (seg,) = segment_metrics(recs)
    assert seg["loss_m"] == pytest.approx(offset, abs=1e-9)
    assert seg["loss_deg"] == pytest.approx(0.0, abs=1e-9)
    # the 10 s drift is the inherited error plus what grew in the 10 s
    assert seg["drift_10s_m"] == pytest.approx(offset + growth * 10.0, abs=1e-6)
    s = summarise(recs)
    assert s["loss_m"] == pytest.approx(offset, abs=1e-9) and s["drift_10s_m"] == pytest.approx(seg["drift_10s_m"])
