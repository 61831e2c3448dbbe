"""``match_sets``: errors of sub-vertical sets described on either side of the vertical (issue 4 accuracy)."""

from __future__ import annotations

import numpy as np
import pytest

from rock_susceptibility.discontinuities.evaluate import match_sets


@pytest.mark.parametrize(
    "detected, truth, dip_err, dd_err",
    [
        ((89.3, 359.2), (86.8, 179.3), 3.9, 0.1),  # past the vertical: 90.7/179.2 vs 86.8/179.3
        ((89.0, 10.0), (89.0, 190.0), 2.0, 0.0),
        ((86.8, 179.3), (89.3, 359.2), 3.9, 0.1),
        ((45.0, 120.0), (46.0, 121.0), 1.0, 1.0),
        ((30.0, 358.0), (31.0, 2.0), 1.0, 4.0),  # across north, not past the vertical
    ],
)
def test_dip_errors_match_the_angle_between_the_planes(detected, truth, dip_err, dd_err) -> None:
    m = match_sets([detected], [truth])
    assert m.pairs == [(0, 0)]
    assert m.dip_err_deg[0] == pytest.approx(dip_err, abs=1e-6)
    assert m.dipdir_err_deg[0] == pytest.approx(dd_err, abs=1e-6)
    # for a pair of steep planes with about the same strike the dip error is the angle between them
    if detected[0] > 80 and truth[0] > 80:
        assert m.dip_err_deg[0] == pytest.approx(m.angle_deg[0], abs=0.05)


def test_unmatched_sets_are_missed_and_invented() -> None:
    m = match_sets([(45.0, 120.0), (10.0, 300.0)], [(46.0, 121.0), (80.0, 30.0)])
    assert m.pairs == [(0, 0)] and m.missed == [1] and m.invented == [1]
    assert np.isfinite(m.max_angle_deg)
