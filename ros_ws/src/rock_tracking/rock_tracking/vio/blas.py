"""One BLAS thread for the VIO (issue 24).

The filter's products are small (15-21 states, 45-75 with the sliding window, :mod:`.window`): a BLAS pool on
every core makes them no faster and ran them at 4-5x the CPU of one thread.  The VIO node and the benches that
run the VIO in process call :func:`pin_blas_threads` so that they run what the node runs.
"""

from __future__ import annotations

__all__ = ["pin_blas_threads"]


def pin_blas_threads() -> None:
    """Every BLAS already loaded in this process (NumPy's OpenBLAS; SciPy's if loaded) to one thread, whatever
    ``OPENBLAS_NUM_THREADS`` said (threadpoolctl's ``threadpool_limits``; it stays in effect)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
