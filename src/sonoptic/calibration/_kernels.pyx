# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True
# cython: initializedcheck=False
"""Compiled inner loop of the optical corner detector (private).

:func:`band_sse` is the residual of the frame band's profile model at given offsets,
the scan :func:`sonoptic.calibration.optical_corners._fit_band` repeats for every
profile: per offset the five design columns (a constant, two blurred and two
unblurred steps ``sep`` apart) are formed sample by sample inside the profile's window,
their normal equations accumulated and the residual of linear least squares over the
three channels found by a Cholesky factorization (as the NumPy path,
``_lsq_residual``). It releases the GIL; the Python caller checks nothing the kernel
does not, so the shapes are checked here.
"""

from libc.math cimport erf, erfc, fabs, sqrt, M_SQRT1_2, rint


cdef inline double _ndtr(double a) noexcept nogil:
    """The standard normal CDF as scipy.special.ndtr computes it (cephes)."""
    cdef double x = a * M_SQRT1_2
    cdef double z = fabs(x)
    cdef double y
    if z < M_SQRT1_2:
        return 0.5 + 0.5 * erf(x)
    y = 0.5 * erfc(z)
    return 1.0 - y if x > 0 else y


def band_sse(const double[:, ::1] s, const Py_ssize_t[::1] j_lo,
             const Py_ssize_t[::1] j_hi, const double[:, :, ::1] col,
             const double[::1] yy, const double[::1] sep, const double[:, ::1] u,
             double sigma, double sharp, double step, Py_ssize_t near,
             double[:, ::1] out):
    """Residual ``out[n, g]`` of the band model of profile ``n`` at offset ``u[n, g]``.

    ``s`` (N, S): the sample positions (``step`` apart), ``[j_lo[n], j_hi[n])`` the
    window's samples, ``col`` (N, S, 3) the colours, ``yy`` (N,) their weighted sum of
    squares, ``sep`` (N,) the second edge's distance. The unblurred steps are
    ``ndtr(d / sharp)`` within ``near`` samples of the sample nearest their edge (as
    counted from the first sample) and 0 / 1 beyond.
    """
    cdef Py_ssize_t n_p = s.shape[0], n_s = s.shape[1], n_g = u.shape[1]
    if (col.shape[0] != n_p or col.shape[1] != n_s or col.shape[2] != 3
            or j_lo.shape[0] != n_p or j_hi.shape[0] != n_p or yy.shape[0] != n_p
            or sep.shape[0] != n_p or u.shape[0] != n_p or out.shape[0] != n_p
            or out.shape[1] != n_g):
        raise ValueError("band_sse: inconsistent shapes")
    cdef Py_ssize_t n, g, j, i, k, c, a, b, jc1, jc2
    cdef double d, d2, v, r
    cdef double xv[5]
    cdef double ata[5][5]
    cdef double atb[5][3]
    cdef double low[5][5]
    cdef double z[5][3]
    with nogil:
        for n in range(n_p):
            if j_lo[n] < 0 or j_hi[n] > n_s:
                with gil:
                    raise ValueError(f"band_sse: window of profile {n} outside its samples")
            for g in range(n_g):
                for a in range(5):
                    for b in range(5):
                        ata[a][b] = 0.0
                    for c in range(3):
                        atb[a][c] = 0.0
                d = s[n, 0] - u[n, g]
                jc1 = <Py_ssize_t>rint(-d / step)
                jc2 = <Py_ssize_t>rint(-(d - sep[n]) / step)
                for j in range(j_lo[n], j_hi[n]):
                    d = s[n, j] - u[n, g]
                    d2 = d - sep[n]
                    xv[0] = 1.0
                    xv[1] = _ndtr(d / sigma)
                    xv[2] = _ndtr(d2 / sigma)
                    if j - jc1 <= near and jc1 - j <= near:
                        xv[3] = _ndtr(d / sharp)
                    else:
                        xv[3] = 1.0 if d > 0 else 0.0
                    if j - jc2 <= near and jc2 - j <= near:
                        xv[4] = _ndtr(d2 / sharp)
                    else:
                        xv[4] = 1.0 if d2 > 0 else 0.0
                    for a in range(5):
                        for b in range(a + 1):
                            ata[a][b] += xv[a] * xv[b]
                        for c in range(3):
                            atb[a][c] += xv[a] * col[n, j, c]
                # Cholesky of the normal matrix (+1e-7 on the diagonal), then the
                # residual yy - sum_c |L^-1 atb_c|^2
                for a in range(5):
                    v = ata[a][a] + 1e-7
                    for k in range(a):
                        v -= low[a][k] * low[a][k]
                    v = sqrt(v if v > 1e-300 else 1e-300)
                    low[a][a] = v
                    for i in range(a + 1, 5):
                        r = ata[i][a]
                        for k in range(a):
                            r -= low[i][k] * low[a][k]
                        low[i][a] = r / v
                r = yy[n]
                for a in range(5):
                    for c in range(3):
                        v = atb[a][c]
                        for k in range(a):
                            v -= low[a][k] * z[k][c]
                        z[a][c] = v / low[a][a]
                        r -= z[a][c] * z[a][c]
                out[n, g] = r
