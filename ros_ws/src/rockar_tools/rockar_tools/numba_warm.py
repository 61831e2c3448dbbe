"""``python -m rockar_tools.numba_warm``: run every numba kernel of the live graph once, so numba's on-disk
cache holds them before the first graph start (issue 28: ~20 s of compiling on the first start after an
install; numba's ahead-of-time compiler is deprecated, its cache is the supported way).

``scripts/bootstrap.sh`` runs it after installing the packages.  Each part drives the same public code path
the node's own warm-up uses, on a small synthetic input: the overlay renderer (chunk culling, splatting with
and without an occluder, blending; the camera projection kernels).  The VIO has no numba kernels
(``rock_tracking/vio/kernels.py`` is numpy) and the edge tracker's are C (``rock_tracking/tracker/_kernels.c``,
built by the bootstrap's install): issue 28 §2, neither process loads numba and LLVM.  A part that fails is
reported and skipped: a cold cache only costs start-up time.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from rock_geometry.camera import PinholeCamera, warm_kernels

_CAM = PinholeCamera(160, 120, np.array([[120.0, 0.0, 79.5], [0.0, 120.0, 59.5], [0.0, 0.0, 1.0]]), np.zeros(5))


def warm_overlay() -> None:
    """Two point layers (so the occluder depth pass runs too), template edges, one frame."""
    from rock_tracking.overlay import OverlayConfig, OverlayRenderer, PoseStatus

    rng = np.random.default_rng(0)
    renderer = OverlayRenderer(_CAM, OverlayConfig(layers=["planar", "template_edges"]))
    for name in ("planar", "joint_sets"):
        xyz = rng.uniform([-1.0, -1.0, 4.0], [1.0, 1.0, 6.0], (2000, 3))
        renderer.set_layer(name, xyz, values=rng.integers(0, 3, 2000) if name == "joint_sets" else rng.random(2000))
    renderer.set_layer("template_edges", np.array([[[-0.5, 0.0, 5.0], [0.5, 0.0, 5.0]]]))
    renderer.render(np.zeros((120, 160, 3), np.uint8), np.eye(4), PoseStatus(source="EDGE"))
    renderer.set_detail(0.5)  # a raster half the image: the 2 x 2 blend
    renderer.render(np.zeros((120, 160, 3), np.uint8), np.eye(4), PoseStatus(source="EDGE"))
    _warm_generic_blend()
    warm_kernels()  # the undistortion, which only a camera with distortion runs


def _warm_generic_blend() -> None:
    """The blend through index maps, which a raster that is neither the image's size nor half of it takes."""
    from rock_tracking.overlay import splat

    out = np.zeros((9, 12, 3), np.uint8)
    ibuf = np.zeros((6, 8), np.int32)
    rows, cols = np.arange(9, dtype=np.int64) * 2 // 3, np.arange(12, dtype=np.int64) * 2 // 3
    splat.blend(out, ibuf, np.zeros((1, 3), np.uint8), np.full(1, 128, np.uint16), rows, cols)


PARTS: dict[str, Callable[[], None]] = {"overlay": warm_overlay}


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
