"""MATLAB-style bicubic ``imresize`` (Keys cubic, a = -0.5), used by the ``matlab`` UIQM.

MATLAB resizes each dimension separately. For output pixel ``x`` (1-based) and
scale ``s = out / in`` the input coordinate is ``u = x / s + 0.5 (1 - 1 / s)``; the six
input pixels ``floor(u - 2) + 0 .. 5`` get weights ``cubic(u - j)`` normalised to sum
to one, and indices outside the image are mirrored (``1, 2, ..`` before the first pixel,
half-sample symmetric). Only enlargement is needed here (no antialiasing kernel
widening), but reduction is handled the MATLAB way too.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import sparse

__all__ = ["imresize_bicubic", "imresize_bicubic_planes"]


def _cubic(x: NDArray[np.float64]) -> NDArray[np.float64]:
    ax = np.abs(x)
    ax2 = ax * ax
    ax3 = ax2 * ax
    return (1.5 * ax3 - 2.5 * ax2 + 1.0) * (ax <= 1) + (
        -0.5 * ax3 + 2.5 * ax2 - 4.0 * ax + 2.0
    ) * ((ax > 1) & (ax <= 2))


@lru_cache(maxsize=64)
def _contributions(n_in: int, n_out: int) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    scale = n_out / n_in
    width = 4.0
    if scale < 1:
        width = width / scale
    x = np.arange(1, n_out + 1, dtype=np.float64)
    u = x / scale + 0.5 * (1 - 1 / scale)
    left = np.floor(u - width / 2)
    p = int(np.ceil(width)) + 2
    idx = left[:, None] + np.arange(p)[None, :]
    if scale < 1:
        w = scale * _cubic(scale * (u[:, None] - idx))
    else:
        w = _cubic(u[:, None] - idx)
    w = w / w.sum(axis=1, keepdims=True)
    aux = np.concatenate([np.arange(n_in), np.arange(n_in - 1, -1, -1)])
    idx0 = aux[np.mod(idx.astype(np.intp) - 1, 2 * n_in)]
    keep = np.any(w != 0, axis=0)
    return np.ascontiguousarray(idx0[:, keep]), np.ascontiguousarray(w[:, keep])


@lru_cache(maxsize=64)
def _matrix(n_in: int, n_out: int) -> sparse.csr_matrix:
    idx, w = _contributions(n_in, n_out)
    rows = np.repeat(np.arange(n_out), idx.shape[1])
    # duplicate (mirrored) indices are summed, as MATLAB's weight matrix does
    return sparse.csr_matrix((w.ravel(), (rows, idx.ravel())), shape=(n_out, n_in))


def imresize_bicubic(
    a: NDArray[np.float64], shape: tuple[int, int], *, transposed: bool = False
) -> NDArray[np.float64]:
    """Bicubic resize of a 2-D or (H, W, C) float array to ``shape`` = (rows, cols).

    Each dimension is resized by a sparse weight matrix (6 taps per output, the zero
    ones dropped); the result is mathematically MATLAB's and agrees to rounding. With
    ``transposed=True`` the result comes as a contiguous (cols, rows[, C]) array (saves
    a copy when the caller only needs transposition-invariant statistics).
    """
    a = np.asarray(a, dtype=np.float64)
    squeeze = a.ndim == 2
    if squeeze:
        a = a[..., None]
    h, w, c = a.shape
    rows, cols = shape
    y = _matrix(h, rows) @ a.reshape(h, w * c)  # (rows, w * c)
    yt = np.ascontiguousarray(y.reshape(rows, w, c).transpose(1, 0, 2)).reshape(w, rows * c)
    z = (_matrix(w, cols) @ yt).reshape(cols, rows, c)
    if not transposed:
        z = z.transpose(1, 0, 2)
    return z[..., 0] if squeeze else z


@lru_cache(maxsize=16)
def _block_diag(n_in: int, n_out: int, copies: int) -> sparse.csr_matrix:
    return sparse.block_diag([_matrix(n_in, n_out)] * copies, format="csr")


def imresize_bicubic_planes(
    planes: NDArray[np.float64], shape: tuple[int, int]
) -> NDArray[np.float64]:
    """Bicubic resize of ``P`` planes stored as a (rows_in, P, cols_in) float64 array.

    Returns the resized planes *transposed*, as a contiguous (P, cols, rows) array
    (block statistics do not care about the transposition, and the layout lets both
    passes be sparse left-multiplications with a single fast 2-D transpose between
    them: no per-channel strided copies).
    """
    h, p, w = planes.shape
    rows, cols = shape
    y = _matrix(h, rows) @ planes.reshape(h, p * w)  # (rows, P * w)
    yt = cv2.transpose(y)  # (P * w, rows): plane k occupies rows k*w .. (k+1)*w - 1
    z = _block_diag(w, cols, p) @ yt  # (P * cols, rows)
    return z.reshape(p, cols, rows)
