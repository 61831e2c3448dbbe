"""rock_geometry.camera's numpy twins give the compiled kernels' values bit for bit, and which one runs.

The camera model runs numba kernels (``rock_geometry._camera_kernels``) for large point sets or where the process
has numba loaded anyway, and numpy otherwise, so that a process projecting only a few hundred points (the VIO)
never loads numba and LLVM (issue 28 §2).  Both must give the same pixels, Jacobians and undistorted points.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from rock_geometry import _camera_kernels as compiled
from rock_geometry import camera as C

K = np.array([[525.0, 0.3, 319.5], [0.0, 520.0, 239.5], [0.0, 0.0, 1.0]])
#: strong barrel distortion with tangential terms: points far outside the image do not invert (NaN)
DISTORTIONS = [np.zeros(5), np.array([-0.25, 0.08, 1e-3, -5e-4, -0.01]), np.array([0.05, -0.01, 0.0, 0.0, 0.0])]


def _points(rng: np.random.Generator, n: int) -> np.ndarray:
    P = np.column_stack([rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(-0.5, 4.0, n)])
    P[: n // 10, 2] = 0.0  # on the camera plane: NaN rows
    return P


def _pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    if np.linalg.det(Q) < 0:
        Q[:, 0] *= -1
    return np.ascontiguousarray(Q), rng.normal(0.0, 0.5, 3)


@pytest.mark.parametrize("D", DISTORTIONS, ids=["none", "strong", "mild"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_projection_and_jacobian_twins_match_the_kernels(D: np.ndarray, dtype: type) -> None:
    rng = np.random.default_rng(0)
    for n in (1, 7, 300):
        P = _points(rng, n).astype(dtype)
        R, t = _pose(rng)
        a, b = np.empty((n, 2)), np.empty((n, 2))
        compiled.project_kernel(P, R, t, K, D, 1e-6, a)
        C._project_np(P, R, t, K, D, 1e-6, b)
        np.testing.assert_array_equal(a, b)
        if n == 300:
            assert np.isnan(a).any() and not np.isnan(a).all()
        uv_a, J_a, uv_b, J_b = np.empty((n, 2)), np.empty((n, 2, 3)), np.empty((n, 2)), np.empty((n, 2, 3))
        compiled.project_jac_kernel(P, K, D, 1e-6, uv_a, J_a)
        C._project_jac_np(P, K, D, 1e-6, uv_b, J_b)
        np.testing.assert_array_equal(uv_a, uv_b)
        np.testing.assert_array_equal(J_a, J_b)


@pytest.mark.parametrize("D", DISTORTIONS[1:], ids=["strong", "mild"])
@pytest.mark.parametrize("iterations", [0, 1, 3, 20])
def test_undistortion_twin_matches_the_kernel_point_by_point(D: np.ndarray, iterations: int) -> None:
    """Each point stops where the kernel's loop stops (its own update under tol), so even an unconverged
    iteration count gives the same values; points outside the invertible field are NaN in both."""
    rng = np.random.default_rng(1)
    cam = C.PinholeCamera(640, 480, K, D)
    px = np.column_stack([rng.uniform(-300, 940, 400), rng.uniform(-300, 780, 400)])
    Q = np.ascontiguousarray(cam._from_pixels(px))
    a, b = np.empty_like(Q), np.empty_like(Q)
    compiled.undistort_kernel(Q, D, iterations, 1e-12, a)
    C._undistort_np(Q, D, iterations, 1e-12, b)
    np.testing.assert_array_equal(a, b)
    if iterations == 20:
        ok = ~np.isnan(a[:, 0])
        assert ok.sum() > 100
        np.testing.assert_allclose(cam.distort_normalized(a[ok]), Q[ok], atol=1e-9)


def test_the_public_methods_agree_on_both_sides_of_the_threshold(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(2)
    cam = C.PinholeCamera(640, 480, K, DISTORTIONS[1])
    P = _points(rng, 500)
    px = np.column_stack([rng.uniform(0, 640, 500), rng.uniform(0, 480, 500)])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _pose(rng)
    results = []
    for no_numba in (False, True):
        # "numba" absent from sys.modules: small sets take the numpy twins
        modules = {k: v for k, v in sys.modules.items() if not (no_numba and k == "numba")}
        monkeypatch.setattr(sys, "modules", modules)
        assert (C._compiled(len(P)) is None) == no_numba
        results.append(
            [cam.project(P), cam.project_world(P, T), *cam.project_with_jacobian(P), cam.undistort_points(px)]
        )
    for a, b in zip(*results, strict=True):
        np.testing.assert_array_equal(a, b)
    assert C._compiled(C.COMPILED_MIN_POINTS) is compiled


def _loaded_after(code: str) -> bool:
    probe = f"{code}\nimport json, sys\nprint(json.dumps('numba' in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    return bool(json.loads(out.stdout.strip().splitlines()[-1]))


def test_small_sets_load_no_numba_and_large_ones_do() -> None:
    setup = (
        "import numpy as np\nfrom rock_geometry.camera import PinholeCamera\n"
        "cam = PinholeCamera(640, 480, np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), [-0.1, 0, 0, 0, 0])\n"
        "px = np.random.default_rng(0).uniform(0, 480, (N, 2))\n"
        "xy = cam.undistort_points(px)\n"
        "cam.project(np.column_stack([xy, np.ones(len(xy))]))\n"
    )
    assert not _loaded_after(setup.replace("N, 2", "300, 2"))
    assert _loaded_after(setup.replace("N, 2", "5000, 2"))


def test_a_numpy_only_process_projects_large_sets_without_numba() -> None:
    """``numpy_only()`` (the edge tracker node's): 5000 points on the numpy twins, the kernels' values, no numba."""
    code = (
        "import numpy as np\nfrom rock_geometry import camera as C\n"
        "cam = C.PinholeCamera(640, 480, np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), [-0.1, 0, 0, 0, 0])\n"
        "px = np.random.default_rng(0).uniform(0, 480, (5000, 2))\n"
        "C.numpy_only()\n"
        "xy = cam.undistort_points(px)\n"
        "np.save(OUT, cam.project(np.column_stack([xy, np.ones(len(xy))])))\n"
    )
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "uv.npy")
        assert not _loaded_after(code.replace("OUT", repr(out)))
        uv = np.load(out)
    cam = C.PinholeCamera(640, 480, np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), [-0.1, 0, 0, 0, 0])
    xy = cam.undistort_points(np.random.default_rng(0).uniform(0, 480, (5000, 2)))  # the compiled kernels here
    np.testing.assert_array_equal(uv, cam.project(np.column_stack([xy, np.ones(len(xy))])))
