# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True
# cython: initializedcheck=False
"""Compiled inner loops of the calibration detectors (private).

:func:`band_sse` is the residual of the frame band's profile model at given offsets,
the scan :func:`sonoptic.calibration.optical_corners._fit_band` repeats for every
profile: per offset the five design columns (a constant, two blurred and two
unblurred steps ``sep`` apart) are formed sample by sample inside the profile's window,
their normal equations accumulated and the residual of linear least squares over the
three channels found by a Cholesky factorization (as the NumPy path,
``_lsq_residual``). :func:`band_lattice` is the same residual at offsets a whole
sample apart, computed as ``_band_lattice`` does (every column evaluated once per
profile, the normal matrices from running sums). :func:`band_sse_lit` is
:func:`band_sse` for the lit band model (two more columns: a ramp and a lit-slope term,
``_fit_band(..., ramp=True)`` in turbid blur). They release the GIL and check the shapes
and windows they are given.

:func:`bilinear_add` samples an image at real-valued positions by exact bilinear
interpolation (the sonar footprint model's texture look-up; ``cv2.remap`` rounds the
positions to 1/32 of a pixel, which makes the model piecewise constant in the pose).
"""

from libc.math cimport erf, erfc, exp, fabs, floor, isfinite, sqrt, M_PI, M_SQRT1_2, rint
from libc.stdlib cimport free, malloc


cdef extern from *:
    """
    /* x86-64 Linux builds get an AVX2 clone picked at load time (same arithmetic: the
       module is built with -ffp-contract=off, so no fused multiply-adds) */
    #if defined(__GNUC__) && defined(__x86_64__) && defined(__linux__) && !defined(__clang__)
    #define SONOPTIC_CLONES __attribute__((target_clones("avx2", "default")))
    #else
    #define SONOPTIC_CLONES
    #endif

    /* The lattice's right-hand sides of the columns a = 1..4 (the constant column's do
       not depend on the offset): acc[(a * 3 + c) * n_g + g] += trev[a * n_l + n_s - 1 - j
       + g] * col[j * 3 + c] over the window's samples j, trev holding each column's
       values in reverse order (so the offsets run forwards: one accumulator each). */
    SONOPTIC_CLONES
    static void sonoptic_band_acc(const double *restrict trev, Py_ssize_t n_l,
                                  Py_ssize_t n_s, Py_ssize_t n_g,
                                  const double *restrict col, Py_ssize_t j_lo,
                                  Py_ssize_t j_hi, double *restrict acc) {
        for (Py_ssize_t j = j_lo; j < j_hi; j++) {
            for (int c = 0; c < 3; c++) {
                double wc = col[j * 3 + c];
                for (int a = 1; a < 5; a++) {
                    const double *restrict tp = trev + a * n_l + (n_s - 1 - j);
                    double *restrict ap = acc + (a * 3 + c) * n_g;
                    for (Py_ssize_t g = 0; g < n_g; g++) ap[g] = ap[g] + tp[g] * wc;
                }
            }
        }
    }
    """
    void sonoptic_band_acc(const double *trev, Py_ssize_t n_l, Py_ssize_t n_s,
                           Py_ssize_t n_g, const double *col, Py_ssize_t j_lo,
                           Py_ssize_t j_hi, double *acc) nogil


cdef inline double _chol_residual(double ata[5][5], double atb[5][3], double yy
                                  ) noexcept nogil:
    """``yy - sum_c |L^-1 atb_c|^2`` with ``L L^T = ata`` (lower triangle read; the
    diagonal as given), pivots floored at 1e-300 as ``_lsq_residual``."""
    cdef double low[5][5]
    cdef double z[5][3]
    cdef double v, r
    cdef int a, i, k, c
    for a in range(5):
        v = ata[a][a]
        for k in range(a):
            v -= low[a][k] * low[a][k]
        v = sqrt(v if v > 1e-300 else 1e-300)
        low[a][a] = v
        for i in range(a + 1, 5):
            r = ata[i][a]
            for k in range(a):
                r -= low[i][k] * low[a][k]
            low[i][a] = r / v
    r = yy
    for a in range(5):
        for c in range(3):
            v = atb[a][c]
            for k in range(a):
                v -= low[a][k] * z[k][c]
            z[a][c] = v / low[a][a]
            r -= z[a][c] * z[a][c]
    return r


cdef inline double _ndtr(double a) noexcept nogil:
    """The standard normal CDF as scipy.special.ndtr computes it (cephes)."""
    cdef double x = a * M_SQRT1_2
    cdef double z = fabs(x)
    cdef double y
    if z < M_SQRT1_2:
        return 0.5 + 0.5 * erf(x)
    y = 0.5 * erfc(z)
    return 1.0 - y if x > 0 else y


cdef inline double _sharp(double d, double sharp) noexcept nogil:
    """``ndtr(d / sharp)``, as 0 / 1 beyond 9 of its sigmas (where it differs from them
    by < 1.2e-19, below the rounding of every sum it enters)."""
    if d >= 9.0 * sharp:
        return 1.0
    if d <= -9.0 * sharp:
        return 0.0
    return _ndtr(d / sharp)


cdef _check_band(str name, const double[:, ::1] s, const Py_ssize_t[::1] j_lo,
                 const Py_ssize_t[::1] j_hi, const double[:, :, ::1] col,
                 const double[::1] yy, const double[::1] sep, bint rest_ok, str rest,
                 double step, double sigma):
    """The band kernels' common argument checks (``rest_ok``/``rest``: the offsets' and
    the output's, which differ), naming the bad value."""
    cdef Py_ssize_t n_p = s.shape[0], n_s = s.shape[1]
    if not (rest_ok and col.shape[0] == n_p and col.shape[1] == n_s and col.shape[2] == 3
            and j_lo.shape[0] == n_p and j_hi.shape[0] == n_p and yy.shape[0] == n_p
            and sep.shape[0] == n_p):
        raise ValueError(
            f"{name}: inconsistent shapes: s {(n_p, n_s)}, "
            f"col {(col.shape[0], col.shape[1], col.shape[2])}, j_lo {j_lo.shape[0]}, "
            f"j_hi {j_hi.shape[0]}, yy {yy.shape[0]}, sep {sep.shape[0]}, {rest}")
    if n_s < 1 or not (isfinite(step) and step > 0 and isfinite(sigma) and sigma > 0):
        raise ValueError(f"{name}: expected >= 1 sample and a finite positive step and "
                         f"sigma, got {n_s} samples, step {step!r}, sigma {sigma!r}")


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
    counted from the first sample) and 0 / 1 beyond (and beyond 9 of their sigmas).
    """
    cdef Py_ssize_t n_p = s.shape[0], n_s = s.shape[1], n_g = u.shape[1]
    _check_band("band_sse", s, j_lo, j_hi, col, yy, sep,
                u.shape[0] == n_p and out.shape[0] == n_p and out.shape[1] == n_g,
                f"u {(u.shape[0], n_g)}, out {(out.shape[0], out.shape[1])}", step, sigma)
    cdef Py_ssize_t n, g, j, c, a, b, jc1, jc2
    cdef double d, d2
    cdef double xv[5]
    cdef double ata[5][5]
    cdef double atb[5][3]
    with nogil:
        for n in range(n_p):
            if j_lo[n] < 0 or j_hi[n] > n_s or j_lo[n] > j_hi[n]:
                with gil:
                    raise ValueError(f"band_sse: window [{j_lo[n]}, {j_hi[n]}) of profile "
                                     f"{n} outside its {n_s} samples")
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
                        xv[3] = _sharp(d, sharp)
                    else:
                        xv[3] = 1.0 if d > 0 else 0.0
                    if j - jc2 <= near and jc2 - j <= near:
                        xv[4] = _sharp(d2, sharp)
                    else:
                        xv[4] = 1.0 if d2 > 0 else 0.0
                    for a in range(5):
                        for b in range(a + 1):
                            ata[a][b] += xv[a] * xv[b]
                        for c in range(3):
                            atb[a][c] += xv[a] * col[n, j, c]
                for a in range(5):
                    ata[a][a] = ata[a][a] + 1e-7
                out[n, g] = _chol_residual(ata, atb, yy[n])


cdef inline double _chol_residual7(double ata[7][7], double atb[7][3], double yy
                                   ) noexcept nogil:
    """:func:`_chol_residual` for the seven columns of the lit band model."""
    cdef double low[7][7]
    cdef double z[7][3]
    cdef double v, r
    cdef int a, i, k, c
    for a in range(7):
        v = ata[a][a]
        for k in range(a):
            v -= low[a][k] * low[a][k]
        v = sqrt(v if v > 1e-300 else 1e-300)
        low[a][a] = v
        for i in range(a + 1, 7):
            r = ata[i][a]
            for k in range(a):
                r -= low[i][k] * low[a][k]
            low[i][a] = r / v
    r = yy
    for a in range(7):
        for c in range(3):
            v = atb[a][c]
            for k in range(a):
                v -= low[a][k] * z[k][c]
            z[a][c] = v / low[a][a]
            r -= z[a][c] * z[a][c]
    return r


def band_sse_lit(const double[:, ::1] s, const Py_ssize_t[::1] j_lo,
                 const Py_ssize_t[::1] j_hi, const double[:, :, ::1] col,
                 const double[::1] yy, const double[::1] sep, const double[:, ::1] u,
                 const double[:, ::1] ramp, double sigma, double sharp, double step,
                 Py_ssize_t near, double[:, ::1] out):
    """:func:`band_sse` for the lit band model (``_fit_band(..., ramp=True)``): two more
    columns, ``ramp[n, j]`` (N, S; the per-channel lighting ramp) and the lit-slope
    term ``z Phi(z) + phi(z)`` with ``z = (s - u - sep / 2) / sigma`` (the band's
    middle), in this order after the five of :func:`band_sse`."""
    cdef Py_ssize_t n_p = s.shape[0], n_s = s.shape[1], n_g = u.shape[1]
    _check_band("band_sse_lit", s, j_lo, j_hi, col, yy, sep,
                u.shape[0] == n_p and out.shape[0] == n_p and out.shape[1] == n_g
                and ramp.shape[0] == n_p and ramp.shape[1] == n_s,
                f"u {(u.shape[0], n_g)}, ramp {(ramp.shape[0], ramp.shape[1])}, "
                f"out {(out.shape[0], out.shape[1])}", step, sigma)
    cdef Py_ssize_t n, g, j, c, a, b, jc1, jc2
    cdef double d, d2, z
    cdef double xv[7]
    cdef double ata[7][7]
    cdef double atb[7][3]
    with nogil:
        for n in range(n_p):
            if j_lo[n] < 0 or j_hi[n] > n_s or j_lo[n] > j_hi[n]:
                with gil:
                    raise ValueError(f"band_sse_lit: window [{j_lo[n]}, {j_hi[n]}) of "
                                     f"profile {n} outside its {n_s} samples")
            for g in range(n_g):
                for a in range(7):
                    for b in range(7):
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
                        xv[3] = _sharp(d, sharp)
                    else:
                        xv[3] = 1.0 if d > 0 else 0.0
                    if j - jc2 <= near and jc2 - j <= near:
                        xv[4] = _sharp(d2, sharp)
                    else:
                        xv[4] = 1.0 if d2 > 0 else 0.0
                    xv[5] = ramp[n, j]
                    z = (d - 0.5 * sep[n]) / sigma
                    xv[6] = z * _ndtr(z) + exp(-0.5 * z * z) / sqrt(2.0 * M_PI)
                    for a in range(7):
                        for b in range(a + 1):
                            ata[a][b] += xv[a] * xv[b]
                        for c in range(3):
                            atb[a][c] += xv[a] * col[n, j, c]
                for a in range(7):
                    ata[a][a] = ata[a][a] + 1e-7
                out[n, g] = _chol_residual7(ata, atb, yy[n])


def band_lattice(const double[:, ::1] s, const Py_ssize_t[::1] j_lo,
                 const Py_ssize_t[::1] j_hi, const double[:, :, ::1] col,
                 const double[::1] yy, const double[::1] sep, const double[::1] u0,
                 double sigma, double sharp, double step, double[:, ::1] out):
    """Residual ``out[n, g]`` of the band model of profile ``n`` at the offsets
    ``u0[n] + g * step``, g < ``out.shape[1]`` (arguments as :func:`band_sse`; the
    unblurred steps evaluated at every sample within 9 of their sigmas)."""
    cdef Py_ssize_t n_p = s.shape[0], n_s = s.shape[1], n_g = out.shape[1]
    _check_band("band_lattice", s, j_lo, j_hi, col, yy, sep,
                u0.shape[0] == n_p and out.shape[0] == n_p and n_g >= 1,
                f"u0 {u0.shape[0]}, out {(out.shape[0], out.shape[1])}", step, sigma)
    cdef Py_ssize_t n_l = n_s + n_g - 1
    cdef Py_ssize_t n, g, j, t, a, b, c, p, lo_t, hi_t
    cdef double d, wc
    cdef double ata[5][5]
    cdef double atb[5][3]
    cdef int pa[15]
    cdef int pb[15]
    p = 0
    for a in range(5):
        for b in range(a, 5):
            pa[p] = <int>a
            pb[p] = <int>b
            p += 1
    cdef double *tab = <double *>malloc(5 * n_l * sizeof(double))
    cdef double *cum = <double *>malloc(15 * (n_l + 1) * sizeof(double))
    cdef double *acc = <double *>malloc(15 * n_g * sizeof(double))
    cdef double *trev = <double *>malloc(5 * n_l * sizeof(double))
    if tab == NULL or cum == NULL or acc == NULL or trev == NULL:
        free(tab)
        free(cum)
        free(acc)
        free(trev)
        raise MemoryError()
    try:
        with nogil:
            for n in range(n_p):
                if j_lo[n] < 0 or j_hi[n] > n_s or j_lo[n] > j_hi[n]:
                    with gil:
                        raise ValueError(
                            f"band_lattice: window [{j_lo[n]}, {j_hi[n]}) of profile {n} "
                            f"outside its {n_s} samples")
                # the columns at every sample of every offset: column value of sample j
                # at offset g is tab[.., j - g + n_g - 1]
                for t in range(n_l):
                    d = (s[n, 0] - u0[n]) + <double>(t - (n_g - 1)) * step
                    tab[t] = 1.0
                    tab[n_l + t] = _ndtr(d / sigma)
                    tab[3 * n_l + t] = _sharp(d, sharp)
                    d = d - sep[n]
                    tab[2 * n_l + t] = _ndtr(d / sigma)
                    tab[4 * n_l + t] = _sharp(d, sharp)
                for p in range(15):
                    cum[p * (n_l + 1)] = 0.0
                    for t in range(n_l):
                        cum[p * (n_l + 1) + t + 1] = (cum[p * (n_l + 1) + t]
                                                      + tab[pa[p] * n_l + t] * tab[pb[p] * n_l + t])
                # the right-hand sides, offsets innermost (one accumulator each); the
                # constant column's once
                for p in range(15 * n_g):
                    acc[p] = 0.0
                for t in range(5 * n_l):
                    trev[t] = tab[(t // n_l) * n_l + n_l - 1 - t % n_l]
                for c in range(3):
                    wc = 0.0
                    for j in range(j_lo[n], j_hi[n]):
                        wc = wc + col[n, j, c]
                    for g in range(n_g):
                        acc[c * n_g + g] = wc
                if j_hi[n] > j_lo[n]:
                    sonoptic_band_acc(trev, n_l, n_s, n_g, &col[n, 0, 0], j_lo[n], j_hi[n],
                                      acc)
                for g in range(n_g):
                    lo_t = j_lo[n] - g + n_g - 1
                    hi_t = j_hi[n] - g + n_g - 1
                    for p in range(15):
                        ata[pb[p]][pa[p]] = (cum[p * (n_l + 1) + hi_t]
                                             - cum[p * (n_l + 1) + lo_t])
                    for a in range(5):
                        ata[a][a] = ata[a][a] + 1e-7
                        for c in range(3):
                            atb[a][c] = acc[(a * 3 + c) * n_g + g]
                    out[n, g] = _chol_residual(ata, atb, yy[n])
    finally:
        free(tab)
        free(cum)
        free(acc)
        free(trev)


def bilinear_add(const float[:, :, ::1] img, const float[:, ::1] mx, const float[:, ::1] my,
                 float[:, :, ::1] out):
    """``out[i, j, c] += img(my[i, j], mx[i, j], c)`` by exact bilinear interpolation
    (positions in pixels, ``(0, 0)`` the centre of the first pixel; neighbours outside the
    image count as 0, as ``cv2.BORDER_CONSTANT``)."""
    cdef Py_ssize_t h = img.shape[0], w = img.shape[1], nc = img.shape[2]
    cdef Py_ssize_t n = mx.shape[0], m = mx.shape[1]
    if (my.shape[0] != n or my.shape[1] != m or out.shape[0] != n or out.shape[1] != m
            or out.shape[2] != nc):
        raise ValueError(f"bilinear_add: inconsistent shapes: img {(h, w, nc)}, mx {(n, m)}, "
                         f"my {(my.shape[0], my.shape[1])}, "
                         f"out {(out.shape[0], out.shape[1], out.shape[2])}")
    cdef Py_ssize_t i, j, c, x0, y0, xi, yi, dx, dy
    cdef double x, y, fx, fy, wgt, w00, w01, w10, w11
    with nogil:
        for i in range(n):
            for j in range(m):
                x = mx[i, j]
                y = my[i, j]
                if not (isfinite(x) and isfinite(y)):
                    continue
                if x <= -1.0 or y <= -1.0 or x >= w or y >= h:
                    continue
                x0 = <Py_ssize_t>floor(x)
                y0 = <Py_ssize_t>floor(y)
                fx = x - x0
                fy = y - y0
                if x0 >= 0 and y0 >= 0 and x0 + 1 < w and y0 + 1 < h:
                    # inside: all four neighbours, no checks
                    w00 = (1.0 - fx) * (1.0 - fy)
                    w01 = fx * (1.0 - fy)
                    w10 = (1.0 - fx) * fy
                    w11 = fx * fy
                    for c in range(nc):
                        out[i, j, c] = out[i, j, c] + <float>(
                            w00 * img[y0, x0, c] + w01 * img[y0, x0 + 1, c]
                            + w10 * img[y0 + 1, x0, c] + w11 * img[y0 + 1, x0 + 1, c])
                    continue
                for dy in range(2):
                    yi = y0 + dy
                    if yi < 0 or yi >= h:
                        continue
                    for dx in range(2):
                        xi = x0 + dx
                        if xi < 0 or xi >= w:
                            continue
                        wgt = (fx if dx else 1.0 - fx) * (fy if dy else 1.0 - fy)
                        for c in range(nc):
                            out[i, j, c] = out[i, j, c] + <float>(wgt * img[yi, xi, c])
