"""The VIO process's BLAS thread pools (issue 24: the sliding window's products ran multi-threaded)."""

from __future__ import annotations

import numpy as np
import pytest

from rock_tracking.vio.blas import blas_threads, limit_blas_threads


def test_limit_blas_threads_sets_every_openblas_pool_and_can_restore_it() -> None:
    before = blas_threads()
    if not before:
        pytest.skip("this NumPy has no OpenBLAS")
    try:
        after = limit_blas_threads(1)
        assert set(after) == set(before)
        assert all(v == 1 for v in after.values())
        a = np.random.default_rng(0).normal(size=(75, 75))
        np.testing.assert_allclose(a @ np.linalg.inv(a), np.eye(75), atol=1e-8)  # BLAS still works
        again = limit_blas_threads(2)
        assert all(v == 2 for v in again.values())
    finally:
        limit_blas_threads(next(iter(before.values())))  # the pools start at the same size


def test_limit_blas_threads_rejects_zero() -> None:
    with pytest.raises(ValueError, match="n must be >= 1"):
        limit_blas_threads(0)
