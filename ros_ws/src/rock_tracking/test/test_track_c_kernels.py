"""The tracker's C kernels (rock_tracking/tracker/_kernels.c) refuse arrays they would misread: a wrong dtype,
a non-contiguous or read-only buffer, a wrong shape, each named in the error; and they accept read-only input
frames (camera frames arrive as read-only zero-copy views)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from rock_tracking.tracker import TrackerConfig
from rock_tracking.tracker.fused import StageBuffers, fit_stage_nb, search_edges_nb
from rock_tracking.tracker.robust import _irls_nb, _line_residuals_nb
from rock_tracking.tracker.tracker import search_mode_args, search_peak_args, search_rule_args


def _search_args(img: np.ndarray, n: int = 4) -> list[object]:
    buf = StageBuffers(n)
    buf.uv[:] = np.c_[np.full(n, 20.0), np.linspace(10.0, 20.0, n)]
    buf.normal[:] = [1.0, 0.0]
    cfg = TrackerConfig()
    cos_t = math.cos(math.radians(cfg.normal_threshold_deg))
    return [
        img,
        0.125,
        n,
        buf.uv,
        buf.normal,
        buf.state,
        6,
        3.0,
        cos_t,
        *search_rule_args(cfg, 0),
        buf.x,
        buf.offset,
        buf.strength,
        *search_mode_args(cfg),
        buf.flags,
        *search_peak_args(cfg),
    ]


def _step_image() -> np.ndarray:
    img = np.full((32, 40), 60, np.uint8)
    img[:, 21:] = 200
    return img


def test_the_search_takes_a_read_only_frame_and_finds_the_step() -> None:
    img = _step_image()
    img.setflags(write=False)
    args = _search_args(img)
    assert search_edges_nb(*args) == 4  # type: ignore[arg-type]
    offset = args[14]
    assert isinstance(offset, np.ndarray)
    np.testing.assert_allclose(offset, 0.5, atol=0.5)  # the step lies between columns 20 and 21


@pytest.mark.parametrize(
    "index, bad, error, match",
    [
        (0, _step_image().astype(np.float32), TypeError, "src must be uint8"),
        (0, np.asfortranarray(np.tile(_step_image(), (1, 1)).T).T[:, ::2], TypeError, "src must be a C-contiguous"),
        (3, np.zeros((4, 3)), ValueError, "uv must have 2 dimension"),
        (5, np.zeros(4, np.int64), TypeError, "state must be int8"),
        (13, np.zeros((4, 2)).T.copy().T, TypeError, "x must be a writable C-contiguous"),
        (6, "six", TypeError, "search_range must be an integer"),
    ],
)
def test_the_search_names_a_bad_argument(index: int, bad: object, error: type[Exception], match: str) -> None:
    args = _search_args(_step_image())
    args[index] = bad
    with pytest.raises(error, match=match):
        search_edges_nb(*args)  # type: ignore[arg-type]


def test_an_output_buffer_must_be_writable() -> None:
    args = _search_args(_step_image())
    state = args[5]
    assert isinstance(state, np.ndarray)
    state.setflags(write=False)
    with pytest.raises(TypeError, match="state must be a writable"):
        search_edges_nb(*args)  # type: ignore[arg-type]


def test_too_few_buffer_rows_for_n_is_an_error() -> None:
    args = _search_args(_step_image())
    args[2] = 5  # n larger than the 4 rows of the buffers
    with pytest.raises(ValueError, match="has 4 rows, needs at least 5"):
        search_edges_nb(*args)  # type: ignore[arg-type]


def test_the_fit_checks_its_pose_buffers_and_edge_indices() -> None:
    n = 8
    buf = StageBuffers(n)
    cam = np.array([300.0, 0.0, 159.5, 300.0, 119.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    T_out, cov = np.empty((4, 4)), np.empty((6, 6))
    args: list[object] = [np.eye(4), n, buf.P, buf.Q, buf.x, buf.state, buf.edge, np.ones(1), cam, 1e-6]
    args += [10, 0.5, 1e-3, 0.01, 0.5, 0.0, 12, 10.0, True, 0.3, 5.0, 20, buf.work, buf.resid, buf.weight]
    tail: list[object] = [T_out, cov]
    _, ok, n_vis, n_ok, _ = fit_stage_nb(*args, *tail)  # type: ignore[arg-type]
    assert not ok and n_vis == n and n_ok == 0  # too few sites: every OK site is an outlier of a failed fit
    buf.state[:] = 0
    buf.edge[0] = 3  # edge_w has one edge
    with pytest.raises(ValueError, match=r"edge\[0\] = 3 is not an index of edge_w"):
        fit_stage_nb(*args, *tail)  # type: ignore[arg-type]
    buf.edge[0] = 0
    with pytest.raises(ValueError, match="T_out must have 2 dimension"):
        fit_stage_nb(*args, np.empty((3, 4)), cov)  # type: ignore[arg-type, call-arg]


def test_the_robust_entry_points_check_their_inputs() -> None:
    rng = np.random.default_rng(0)
    P = rng.uniform(-1.0, 1.0, (10, 3)) + [0.0, 0.0, 4.0]
    Q = P + [0.05, 0.0, 0.0]
    x = rng.uniform(0.0, 300.0, (10, 2))
    cam = np.array([300.0, 0.0, 159.5, 300.0, 119.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    r, J = _line_residuals_nb(np.eye(3), np.zeros(3), P, Q, x, cam)
    assert r.shape == (10,) and J.shape == (10, 6) and np.all(np.isfinite(J))
    with pytest.raises(TypeError, match="P must be float64"):
        _line_residuals_nb(np.eye(3), np.zeros(3), P.astype(np.float32), Q, x, cam)
    with pytest.raises(ValueError, match="cam must have 1 dimension"):
        _irls_nb(np.eye(4), P, Q, x, np.ones(10), cam[:9], 5, 0.5, 1e-3, 0.01, 0.5, 0.0)
    with pytest.raises(ValueError, match="xk and nk go together"):
        _irls_nb(np.eye(4), P, Q, x, np.ones(10), cam, 5, 0.5, 1e-3, 0.01, 0.5, 0.0, np.zeros((10, 2, 2)))


def test_the_kernels_load_no_numba() -> None:
    probe = "import sys\nimport rock_tracking.tracker.fused\nimport rock_tracking.tracker.robust\n"
    probe += "print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False", out.stdout + out.stderr
