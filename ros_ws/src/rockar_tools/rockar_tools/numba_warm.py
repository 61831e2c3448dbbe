"""``python -m rockar_tools.numba_warm``: run every numba kernel of the live graph once, so numba's on-disk
cache holds them before the first graph start (issue 28: ~20 s of compiling on the first start after an
install; numba's ahead-of-time compiler is deprecated, its cache is the supported way).

``scripts/bootstrap.sh`` runs it after installing the packages.  Each part drives the same public code path
the node's own warm-up uses, on a small synthetic input: the camera model's projection / undistortion kernels,
which the offline tools and the simulator run on large point sets.  No graph node compiles numba kernels any
more (issue 28 §2): the edge tracker's loops are C (``rock_tracking/tracker/_kernels.c``), the overlay
renderer's too (``rock_tracking/overlay/_splat.c``), and the VIO's (``rock_tracking/vio/_native.c``, with numpy
as its reference); the bootstrap's install builds them.  A part that fails is reported and skipped: a cold
cache only costs start-up time.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from rock_geometry.camera import PinholeCamera, warm_kernels

_CAM = PinholeCamera(160, 120, np.array([[120.0, 0.0, 79.5], [0.0, 120.0, 59.5], [0.0, 0.0, 1.0]]), np.zeros(5))


PARTS: dict[str, Callable[[], None]] = {"camera": warm_kernels}


def main() -> int:
    """Run every part; 0 even when a part fails (it is named)."""
    for name, part in PARTS.items():
        t0 = time.perf_counter()
        try:
            part()
        except Exception as exc:  # a cold cache only costs start-up time: say so and go on
            print(f"[numba_warm] {name}: skipped ({exc!r}); its kernels compile at the first graph start")
            continue
        print(f"[numba_warm] {name}: {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
