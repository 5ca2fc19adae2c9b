from typing import Any

from numpy.typing import NDArray

def unsharp_u8(
    src: NDArray[Any], dst: NDArray[Any], half_kernel: NDArray[Any], gamma: float,
    row0: int, row1: int,
) -> None: ...
def weight_u8(
    src: NDArray[Any], luma: NDArray[Any], out: NDArray[Any], row0: int, row1: int
) -> None: ...
def normalized_weights_u8(
    i1: NDArray[Any], y1: NDArray[Any], i2: NDArray[Any], y2: NDArray[Any],
    regularization: float, out: NDArray[Any], row0: int, row1: int,
) -> None: ...
def pyr_up(src: NDArray[Any], dst: NDArray[Any], row0: int, row1: int) -> None: ...
def blend_up_level(
    g: NDArray[Any], weight: NDArray[Any], g_next: NDArray[Any], acc_next: NDArray[Any],
    out: NDArray[Any], row0: int, row1: int,
) -> None: ...
def fuse_finest_u8(
    i1: NDArray[Any], i2: NDArray[Any], weight: NDArray[Any], g1: NDArray[Any],
    acc1: NDArray[Any], dst: NDArray[Any], row0: int, row1: int,
) -> None: ...
def clahe_luts(
    luma: NDArray[Any], tiles_x: int, tiles_y: int, clip_limit: float, luts: NDArray[Any],
    ty0: int, ty1: int,
) -> None: ...
def clahe_apply_u8(
    src: NDArray[Any], luma: NDArray[Any], luts: NDArray[Any], dst: NDArray[Any],
    dst_luma: NDArray[Any], row0: int, row1: int,
) -> None: ...
def diff_down_u8(
    i1: NDArray[Any], i2: NDArray[Any], out: NDArray[Any], row0: int, row1: int
) -> None: ...
def compensate_u8(
    src: NDArray[Any], dst: NDArray[Any], k_r: float, k_b: float, row0: int, row1: int
) -> None: ...
def fuse_naive_u8(
    i1: NDArray[Any], i2: NDArray[Any], weight: NDArray[Any], dst: NDArray[Any],
    row0: int, row1: int,
) -> None: ...
def band_range_u8(
    near: NDArray[Any], far: NDArray[Any], row0: int, row1: int
) -> tuple[tuple[int, int, int], tuple[int, int, int]]: ...
def detail_u8(
    src: NDArray[Any],
    near: NDArray[Any],
    far: NDArray[Any],
    a: NDArray[Any],
    b: NDArray[Any],
    dst: NDArray[Any],
    row0: int,
    row1: int,
) -> None: ...
