import numpy as np
from numpy.typing import NDArray

def normal_cdf(
    z: NDArray[np.float64], out: NDArray[np.float64], lit: bool = False,
    simd: bool = True,
) -> None: ...
def simd_enabled() -> bool: ...
def band_sse(
    s: NDArray[np.float64], j_lo: NDArray[np.intp], j_hi: NDArray[np.intp],
    col: NDArray[np.float64], yy: NDArray[np.float64], sep: NDArray[np.float64],
    u: NDArray[np.float64], sigma: float, sharp: float, step: float, near: int,
    out: NDArray[np.float64],
) -> None: ...
def band_sse_lit(
    s: NDArray[np.float64], j_lo: NDArray[np.intp], j_hi: NDArray[np.intp],
    col: NDArray[np.float64], yy: NDArray[np.float64], sep: NDArray[np.float64],
    u: NDArray[np.float64], ramp: NDArray[np.float64], sigma: float, sharp: float,
    step: float, near: int, out: NDArray[np.float64],
) -> None: ...
def band_lattice(
    s: NDArray[np.float64], j_lo: NDArray[np.intp], j_hi: NDArray[np.intp],
    col: NDArray[np.float64], yy: NDArray[np.float64], sep: NDArray[np.float64],
    u0: NDArray[np.float64], sigma: float, sharp: float, step: float,
    out: NDArray[np.float64],
) -> None: ...
def bilinear_add(
    img: NDArray[np.float32], mx: NDArray[np.float32], my: NDArray[np.float32],
    out: NDArray[np.float32],
) -> None: ...
def step_fits(
    s: NDArray[np.float64], w: NDArray[np.float64], col: NDArray[np.float64],
    s_ramp: NDArray[np.float64], theta: NDArray[np.float64], cur: NDArray[np.float64],
    hess: NDArray[np.float64], lin: NDArray[np.float64], fit_sigma: bool, ramp: bool,
    iters: int, sharp: float, log_lo: float, log_hi: float, special: bool = True,
) -> None: ...
def profile_points(
    centre: NDArray[np.float64], normal: NDArray[np.float64], s: NDArray[np.float64],
    along: int, out: NDArray[np.float32],
) -> None: ...
def line_means(col: NDArray[np.float32], out: NDArray[np.float64]) -> None: ...
def outline_points(
    base_x: NDArray[np.float64], base_y: NDArray[np.float64], tx: float, ty: float,
    nx: float, ny: float, along: NDArray[np.float64], s: NDArray[np.float64],
    out: NDArray[np.float32],
) -> None: ...
def outline_gradients(
    col: NDArray[np.float32], grad: NDArray[np.float64], clear: NDArray[np.uint8],
) -> None: ...
def lit_fits(
    y: NDArray[np.float64], albedo: NDArray[np.float64], op: NDArray[np.float64],
    tidx: NDArray[np.intp], nt: int, p: NDArray[np.float64], iters: int, max_slope: float,
    rss_out: NDArray[np.float64],
) -> None: ...
def line_inliers(pts: NDArray[np.float64], tol: float, out: NDArray[np.uint8]) -> int: ...
def order_stats_f32(v: NDArray[np.float32], k: int) -> tuple[float, float] | None: ...
def sample_points(
    img: NDArray[np.float32], pts: NDArray[np.float32], fused: bool,
    out: NDArray[np.float32], simd: bool = True,
) -> bool: ...
def profile_colours(
    img: NDArray[np.float32], centre: NDArray[np.float64], normal: NDArray[np.float64],
    s: NDArray[np.float64], along: int, fused: bool, out: NDArray[np.float64],
    simd: bool = True,
) -> bool: ...
def edge_scan(
    sxy: NDArray[np.float64], sx_u: NDArray[np.float64], det_u: NDArray[np.float64],
    h_inv: NDArray[np.intp], sw: NDArray[np.float64], sy: NDArray[np.float64],
    syy: NDArray[np.float64], lim: NDArray[np.float64], s0_grid: NDArray[np.float64],
    sig_b: float, best_sse: NDArray[np.float64], best_off: NDArray[np.float64],
    best_sig: NDArray[np.float64],
) -> None: ...
def outline_edges(
    grad: NDArray[np.float64], clear: NDArray[np.uint8], s: NDArray[np.float64],
    base: NDArray[np.float64], nx: float, ny: float, out: NDArray[np.float64],
) -> int: ...
