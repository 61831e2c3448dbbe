"""The edge tracker's C kernels (``_kernels.c``); the documented wrappers are in ``fused.py`` and ``robust.py``."""

from typing import Any

from numpy.typing import NDArray

OK: int
NO_CONTRAST: int
THRESHOLD: int
OUTLIER: int
OCCLUDED: int
OUT_OF_IMAGE: int

_A = NDArray[Any]

def sample_sites(
    seg: _A,
    fn: _A,
    R: _A,
    t: _A,
    cam: _A,
    min_depth: float,
    width: int,
    height: int,
    bounds: _A,
    z_near: float,
    step: float,
    margin: float,
    max_per_edge: int,
    rmax2: float,
    use_occ: bool,
    occ: _A,
    occ_start: _A,
    occ_centers: _A,
    stale: _A,
    refresh_fraction: float,
    centroid: _A,
    P: _A,
    Q: _A,
    edge: _A,
    uv: _A,
    normal: _A,
    state: _A,
    /,
) -> int: ...
def search_edges(
    src: _A,
    grad_scale: float,
    n: int,
    uv: _A,
    normal: _A,
    state: _A,
    search_range: int,
    contrast: float,
    cos_t: float,
    nearest_ratio: float,
    line_pair_px: float,
    line_pair_ratio: float,
    dark_only: bool,
    x: _A,
    offset: _A,
    strength: _A,
    pair_log_eps: float,
    flags: _A | None,
    climb: bool,
    cand: _A | None,
    ncand: _A | None,
    cand_ratio: float,
    /,
) -> int: ...
def fit_stage(
    T0: _A,
    n: int,
    P: _A,
    Q: _A,
    x: _A,
    state: _A,
    edge: _A,
    edge_w: _A,
    cam: _A,
    min_depth: float,
    max_iterations: int,
    sigma_min: float,
    lm_lambda: float,
    stop_px: float,
    max_step: float,
    rho_max: float,
    min_fit: int,
    max_disp_px: float,
    last: bool,
    outlier_weight: float,
    inlier_max_px: float,
    min_sites: int,
    work: _A,
    resid: _A,
    weight: _A,
    T_out: _A,
    cov_out: _A,
    cand: _A | None,
    ncand: _A | None,
    normal: _A | None,
    uv: _A | None,
    /,
) -> tuple[int, bool, int, int, float]: ...
def irls(
    T0: _A,
    P: _A,
    Q: _A,
    x: _A,
    prior_w: _A,
    cam: _A,
    max_iterations: int,
    sigma_min: float,
    lm_lambda: float,
    stop_px: float,
    max_step: float,
    rho_max: float,
    xk: _A | None,
    nk: _A | None,
    T_out: _A,
    /,
) -> tuple[int, bool]: ...
def line_residuals(R: _A, t: _A, P: _A, Q: _A, x: _A, cam: _A, r: _A, J: _A, /) -> None: ...
