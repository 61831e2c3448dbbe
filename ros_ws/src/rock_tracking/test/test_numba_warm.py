"""rockar_tools.numba_warm (run by scripts/bootstrap.sh): every part runs and compiles its kernels."""

from __future__ import annotations

import pytest

from rockar_tools import numba_warm


@pytest.mark.parametrize("part", sorted(numba_warm.PARTS))
def test_every_warm_up_part_runs(part: str) -> None:
    """A part that raised would leave its kernels to compile at the first graph start (the bootstrap goes on)."""
    numba_warm.PARTS[part]()


def test_the_overlay_has_no_warm_up_part() -> None:
    """The renderer's kernels are C (rock_tracking/overlay/_splat.c): nothing of it to compile at start-up."""
    assert "overlay" not in numba_warm.PARTS
    assert not hasattr(numba_warm, "warm_overlay")


def test_main_names_a_failing_part_and_still_succeeds(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def broken() -> None:
        raise RuntimeError("no kernels here")

    monkeypatch.setattr(numba_warm, "PARTS", {"broken": broken})
    assert numba_warm.main() == 0
    assert "broken: skipped" in capsys.readouterr().out


def test_the_warm_ups_cover_what_real_inputs_need() -> None:
    """A real camera has distortion (the undistortion kernel): it was compiled on the first real frame before.
    (The edge tracker's kernels are C: no part warms them.)"""
    from rock_geometry import _camera_kernels, camera

    camera.warm_kernels()
    assert _camera_kernels.undistort_kernel.signatures
    assert "tracker" not in numba_warm.PARTS
