"""The OpenBLAS thread pools of this process (issue 24).

The VIO's products are small (15–21 states, 45–75 with the sliding window, :mod:`.window`): OpenBLAS's
thread pool makes them no faster and, with the window on, ran them on every core at 4–5x the CPU of one
thread.  :func:`limit_blas_threads` sets the pool of every OpenBLAS loaded in the process (NumPy's and SciPy's
wheels each bundle one, under prefixed symbol names) at run time, so it works whatever was imported first
(``OPENBLAS_NUM_THREADS`` in the environment only counts before NumPy loads).  A BLAS that is not OpenBLAS
(MKL, Accelerate, the reference BLAS) is left alone.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

__all__ = ["blas_threads", "limit_blas_threads"]

#: symbol prefixes and suffixes of the OpenBLAS builds in use (plain, NumPy's ILP64 ``scipy_…64_``, SciPy's)
_PREFIXES = ("", "scipy_")
_SUFFIXES = ("", "64_")


def _openblas_libs() -> list[str]:
    """Paths of the OpenBLAS shared objects mapped into this process (Linux ``/proc/self/maps``)."""
    import numpy  # noqa: F401  (maps NumPy's OpenBLAS, if it has one)

    maps = Path("/proc/self/maps")
    if not maps.exists():
        return []
    libs: list[str] = []
    for line in maps.read_text().splitlines():
        path = line.split()[-1] if line.split() else ""
        name = Path(path).name.lower()
        if "openblas" in name and ".so" in name and path not in libs:
            libs.append(path)
    return libs


def _call(lib: ctypes.CDLL, stem: str) -> Any:
    for pre in _PREFIXES:
        for suf in _SUFFIXES:
            fn = getattr(lib, f"{pre}{stem}{suf}", None)
            if fn is not None:
                return fn
    return None


def blas_threads() -> dict[str, int]:
    """Each loaded OpenBLAS (its file name) and the size of its thread pool."""
    out: dict[str, int] = {}
    for path in _openblas_libs():
        fn = _call(ctypes.CDLL(path), "openblas_get_num_threads")
        if fn is not None:
            fn.restype = ctypes.c_int
            out[Path(path).name] = int(fn())
    return out


def limit_blas_threads(n: int = 1) -> dict[str, int]:
    """Set every loaded OpenBLAS's thread pool to ``n`` threads; returns :func:`blas_threads` afterwards
    (empty when the process has no OpenBLAS)."""
    if int(n) < 1:
        raise ValueError(f"limit_blas_threads: n must be >= 1, got {n}")
    for path in _openblas_libs():
        fn = _call(ctypes.CDLL(path), "openblas_set_num_threads")
        if fn is not None:
            fn.argtypes = [ctypes.c_int]
            fn.restype = None
            fn(int(n))
    return blas_threads()
