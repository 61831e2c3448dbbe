"""The demo's closing summary line: figures with their unit and one decimal, "-" where the report has none."""

from __future__ import annotations

import math

import pytest

from rockar_tools.demo import _figure


@pytest.mark.parametrize(
    "value, scale, unit, text",
    [
        (0.0221288190267658, 100.0, "cm", "2.2 cm"),  # metres shown in cm
        (111.96446599999999, 1.0, "ms", "112.0 ms"),
        (None, 1.0, "ms", "-"),  # no overlay matched a camera frame
        (math.nan, 100.0, "cm", "-"),  # no ground truth
        ("n/a", 1.0, "ms", "-"),
    ],
)
def test_summary_figure(value: object, scale: float, unit: str, text: str) -> None:
    assert _figure(value, scale, unit) == text
