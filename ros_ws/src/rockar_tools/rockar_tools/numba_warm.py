"""``python -m rockar_tools.numba_warm``: run every numba kernel of the live graph once, so numba's on-disk
cache holds them before the first graph start (issue 28: ~20 s of compiling on the first start after an
install; numba's ahead-of-time compiler is deprecated, its cache is the supported way).

``scripts/bootstrap.sh`` runs it after installing the packages.  Each part drives the same public code path
the node's own warm-up uses, on a small synthetic input: the camera model's projection / undistortion kernels
and the edge tracker (edge search, IRLS).  The overlay renderer has no numba kernels (its loops are C,
``rock_tracking/overlay/_splat.c``, built by the bootstrap; issue 28 §2: its process no longer loads numba).
The VIO has no numba kernels (``rock_tracking/vio/kernels.py`` is numpy; issue 28 §2: its process no longer
loads numba and LLVM).  A part that fails is reported and skipped: a cold cache only costs start-up time.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from rock_geometry.camera import PinholeCamera, warm_kernels

_CAM = PinholeCamera(160, 120, np.array([[120.0, 0.0, 79.5], [0.0, 120.0, 59.5], [0.0, 0.0, 1.0]]), np.zeros(5))


def warm_tracker() -> None:
    """A few frames of the synthetic block scene's template sketch through the edge tracker."""
    from rock_sim.tracker_scene import block_scene
    from rock_tracking.nodes.edge_tracker import _template_sketch
    from rock_tracking.tracker import EdgeTracker, TrackerModel

    scene = block_scene(0)
    model = TrackerModel.from_template(scene.template(_CAM))
    tracker = EdgeTracker(model, _CAM)
    sketch = _template_sketch(model, _CAM)
    for i in range(4):
        tracker.process(sketch, i)
    sketch.setflags(write=False)  # camera frames arrive as read-only zero-copy views: another signature
    tracker.process(sketch, 4)
    tracker.reset()  # and the first camera frame is an acquisition frame (its coarse levels' hypotheses)
    tracker.process(sketch, 5)


PARTS: dict[str, Callable[[], None]] = {"camera": warm_kernels, "tracker": warm_tracker}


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
