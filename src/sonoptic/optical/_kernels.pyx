# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True
# cython: initializedcheck=False
"""Compiled row loops of the 8-bit enhancement pipeline (private).

Each function works on the output rows ``[row0, row1)`` and releases the GIL, so the
caller can give the two halves of an image to two threads. They fuse chains of
full-image OpenCV passes into one pass per row, which keeps each row in the cache:

* :func:`clahe_luts`, :func:`clahe_apply_u8`: CLAHE of the 8-bit luma (identical to
  OpenCV's) fused with adding the luma change to the three channels;
* :func:`unsharp_u8`: Eq. 4 with a separable Gaussian, rounded to uint8;
* :func:`weight_u8` and :func:`normalized_weights_u8`: the Laplacian-contrast plus
  saturation weight of a uint8 RGB image, and the first normalized weight of a pair;
* :func:`diff_down_u8`, :func:`blend_up_level`, :func:`fuse_finest_u8`: the two-input
  pyramid fusion on planar float32 levels: the second level of the inputs'
  difference made from the inputs row by row, each level of the collapse one pass
  with the expansion (``cv2.pyrUp``'s, also alone as :func:`pyr_up`, which the tests
  compare with OpenCV) done row by row, and the finest level fused with the final
  rounding to uint8, so no full-size float colour level is ever stored;
* :func:`compensate_u8`, :func:`fuse_naive_u8`: Eq. 2-3 and per-pixel Eq. 5;
* :func:`band_range_u8`, :func:`detail_u8`: the per-channel range of a difference of
  two blurs and the normalized unsharp mask built from it.

The luma is OpenCV's 8-bit ``RGB2GRAY`` (BT.601 in 15-bit fixed point), borders are
mirrored without repeating the edge (OpenCV's ``BORDER_REFLECT_101``) unless said
otherwise, and rounding is to nearest, ties to even, as OpenCV's ``saturate_cast``. The Python callers
(:mod:`sonoptic.optical.contrast`, :mod:`sonoptic.optical.fusion`) validate images and
parameters; these functions check shapes and row ranges.
"""

from libc.stdlib cimport free, malloc
from libc.stdint cimport int32_t, uint8_t, uint32_t


cdef extern from *:
    """
    #include <float.h>
    #include <math.h>
    #include <stdint.h>
    #include <string.h>
    #include <Python.h>

    /* x86-64 Linux builds get AVX2 and AVX-512 clones picked at load time (same
       arithmetic: the module is built with -ffp-contract=off, so no fused
       multiply-adds); elsewhere the portable version is used. */
    #if defined(__GNUC__) && __GNUC__ >= 12 && defined(__x86_64__) && defined(__linux__) \
        && !defined(__clang__)
    #define SONOPTIC_CLONES \
        __attribute__((target_clones("arch=x86-64-v4", "avx2", "default")))
    #elif defined(__GNUC__) && defined(__x86_64__) && defined(__linux__) && !defined(__clang__)
    #define SONOPTIC_CLONES __attribute__((target_clones("avx2", "default")))
    #else
    #define SONOPTIC_CLONES
    #endif

    /* index i mirrored into [0, n) without repeating the edge (BORDER_REFLECT_101) */
    static Py_ssize_t sonoptic_reflect(Py_ssize_t i, Py_ssize_t n) {
        if (n == 1) return 0;
        while (i < 0 || i >= n) {
            if (i < 0) i = -i;
            if (i >= n) i = 2 * n - 2 - i;
        }
        return i;
    }

    /* v in [0, 255] rounded to nearest, ties to even (adding 2^23 leaves no fraction
       bits under the default rounding mode) */
    static inline uint8_t sonoptic_round_u8(float v) {
        v = v > 0.0f ? v : 0.0f;
        v = v < 255.0f ? v : 255.0f;
    #if defined(FLT_EVAL_METHOD) && FLT_EVAL_METHOD != 0
        return (uint8_t)(int32_t)nearbyintf(v);   /* excess precision (x87): no trick */
    #else
        return (uint8_t)(int32_t)((v + 8388608.0f) - 8388608.0f);
    #endif
    }

    /* OpenCV's 8-bit RGB2GRAY */
    static inline int sonoptic_luma(int r, int g, int b) {
        return (r * 9798 + g * 19235 + b * 3735 + 16384) >> 15;
    }

    /* out[j] = c[0] x[0][j] + sum_k c[k] (x[-k][j] + x[k][j]), k = 1..r: the taps
       four at a time, so out is read and written once per four taps */
    static inline void sonoptic_symmetric_taps(const float **x, const float *c,
                                               Py_ssize_t r, Py_ssize_t n, float *out) {
        const float *mid = x[0];
        const float c0 = c[0];
        Py_ssize_t k = 1;
        for (Py_ssize_t j = 0; j < n; j++) out[j] = c0 * mid[j];
        for (; k + 3 <= r; k += 4) {
            const float *a1 = x[-k], *b1 = x[k], *a2 = x[-k - 1], *b2 = x[k + 1];
            const float *a3 = x[-k - 2], *b3 = x[k + 2], *a4 = x[-k - 3], *b4 = x[k + 3];
            const float c1 = c[k], c2 = c[k + 1], c3 = c[k + 2], c4 = c[k + 3];
            for (Py_ssize_t j = 0; j < n; j++)
                out[j] = out[j] + ((c1 * (a1[j] + b1[j]) + c2 * (a2[j] + b2[j]))
                                   + (c3 * (a3[j] + b3[j]) + c4 * (a4[j] + b4[j])));
        }
        for (; k <= r; k++) {
            const float *a = x[-k], *b = x[k];
            const float ck = c[k];
            for (Py_ssize_t j = 0; j < n; j++) out[j] = out[j] + ck * (a[j] + b[j]);
        }
    }

    /* Eq. 4 on rows [row0, row1) of an (h, w, ch) uint8 image:
       out = round(clip((1 + gamma) x - gamma G*x)), G the separable kernel
       c[0] + sum_k c[k] (x[-k] + x[+k]), k = 1..r, mirrored borders.
       work: slots * n + (n + 2 r ch) + n floats, n = w * ch, slots = min(2r + 1, h);
       tags: slots; ptrs: 2 (2r + 1) pointers. */
    SONOPTIC_CLONES
    static void sonoptic_unsharp_rows(
            const uint8_t *src, uint8_t *dst, Py_ssize_t h, Py_ssize_t w, Py_ssize_t ch,
            const float *c, Py_ssize_t r, float gamma, Py_ssize_t row0, Py_ssize_t row1,
            float *work, Py_ssize_t *tags, const float **ptrs) {
        Py_ssize_t n = w * ch, slots = 2 * r + 1 < h ? 2 * r + 1 : h, rc = r * ch;
        float *ring = work;
        float *pad = ring + slots * n;      /* vertical result with mirrored margins */
        float *v = pad + rc;
        float *acc = pad + n + 2 * rc;
        const float **rows = ptrs, **shifted = ptrs + 2 * r + 1;
        const float gain = 1.0f + gamma;
        for (Py_ssize_t k = 0; k < slots; k++) tags[k] = -1;
        for (Py_ssize_t y = row0; y < row1; y++) {
            for (Py_ssize_t k = -r; k <= r; k++) {
                /* distinct rows of one window never share a slot: they span at
                   most min(2r + 1, h) consecutive indices */
                Py_ssize_t idx = sonoptic_reflect(y + k, h), slot = idx % slots;
                float *row = ring + slot * n;
                if (tags[slot] != idx) {
                    const uint8_t *s = src + idx * n;
                    for (Py_ssize_t j = 0; j < n; j++) row[j] = (float)s[j];
                    tags[slot] = idx;
                }
                rows[k + r] = row;
            }
            sonoptic_symmetric_taps(rows + r, c, r, n, v);
            for (Py_ssize_t k = 1; k <= r; k++) {
                Py_ssize_t left = sonoptic_reflect(-k, w), right = sonoptic_reflect(w - 1 + k, w);
                for (Py_ssize_t q = 0; q < ch; q++) {
                    v[-k * ch + q] = v[left * ch + q];
                    v[(w - 1 + k) * ch + q] = v[right * ch + q];
                }
            }
            for (Py_ssize_t k = -r; k <= r; k++) shifted[k + r] = v + k * ch;
            sonoptic_symmetric_taps(shifted + r, c, r, n, acc);
            const uint8_t *s = src + y * n;
            uint8_t *o = dst + y * n;
            for (Py_ssize_t j = 0; j < n; j++)
                o[j] = sonoptic_round_u8(gain * (float)s[j] - gamma * acc[j]);
        }
    }

    /* fusion weight of row y of an RGB image with 8-bit luma planes y8:
       |Laplacian(Y)| / 255 + sqrt(((R - Y)^2 + (G - Y)^2 + (B - Y)^2) / 3) / 255,
       the 4-neighbour Laplacian with mirrored borders. yb: w + 2 ints */
    SONOPTIC_CLONES
    static void sonoptic_weight_row(const uint8_t *src, const uint8_t *y8, Py_ssize_t h,
                                    Py_ssize_t w, Py_ssize_t y, int32_t *yb, float *out) {
        const uint8_t *ya = y8 + sonoptic_reflect(y - 1, h) * w;
        const uint8_t *yc = y8 + y * w;
        const uint8_t *yd = y8 + sonoptic_reflect(y + 1, h) * w;
        const float lap_scale = 1.0f / 255.0f;
        const float sat_scale = 1.0f / (3.0f * 255.0f * 255.0f);
        /* the row's luma with mirrored margins, so the loop below has no branches */
        for (Py_ssize_t x = 0; x < w; x++) yb[x + 1] = yc[x];
        yb[0] = yc[sonoptic_reflect(-1, w)];
        yb[w + 1] = yc[sonoptic_reflect(w, w)];
        const uint8_t *p = src + y * w * 3;
        for (Py_ssize_t x = 0; x < w; x++) {
            int32_t c = yb[x + 1];
            int32_t lap = (int32_t)ya[x] + (int32_t)yd[x] + yb[x] + yb[x + 2] - 4 * c;
            lap = lap < 0 ? -lap : lap;
            int32_t dr = p[3 * x] - c, dg = p[3 * x + 1] - c, db = p[3 * x + 2] - c;
            float sq = (float)(dr * dr + dg * dg + db * db);
            out[x] = (float)lap * lap_scale + sqrtf(sq * sat_scale);
        }
    }

    /* (a + d) / (a + b + 2 d) of the two weights; with d = 0, 1/2 where both are 0 */
    SONOPTIC_CLONES
    static void sonoptic_normalize_row(const float *a, const float *b, float d,
                                       Py_ssize_t w, float *out) {
        if (d != 0.0f) {
            for (Py_ssize_t x = 0; x < w; x++)
                out[x] = (a[x] + d) / ((a[x] + b[x]) + 2.0f * d);
        } else {
            for (Py_ssize_t x = 0; x < w; x++) {
                float t = a[x] + b[x];
                out[x] = t > 0.0f ? a[x] / t : 0.5f;
            }
        }
    }

    /* ---- pyramid expansion, as cv2.pyrUp: kernel [1 4 6 4 1] / 8 per axis, the
       start mirrored without repeating the edge, the end repeated ---- */

    /* one source row src[0..m) expanded along x into out[0..W), W = 2m or 2m - 1,
       not yet divided by 64. vp: m + 2 floats */
    SONOPTIC_CLONES
    static void sonoptic_up_row(const float *src, Py_ssize_t m, Py_ssize_t W, float *vp,
                                float *out) {
        for (Py_ssize_t j = 0; j < m; j++) vp[j + 1] = src[j];
        vp[0] = m > 1 ? src[1] : src[0];
        vp[m + 1] = src[m - 1];
        Py_ssize_t pairs = W / 2;
        for (Py_ssize_t j = 0; j < pairs; j++) {
            out[2 * j] = (vp[j] + vp[j + 1] * 6.0f) + vp[j + 2];
            out[2 * j + 1] = (vp[j + 1] + vp[j + 2]) * 4.0f;
        }
        if (W & 1) out[W - 1] = (vp[pairs] + vp[pairs + 1] * 6.0f) + vp[pairs + 2];
    }

    /* expansion of one plane (h2 x m) to rows of width W: a cache of three expanded
       source rows */
    typedef struct {
        const float *plane;
        Py_ssize_t h2, m, W;
        float *rows;          /* 3 * W */
        float *vp;            /* m + 2 */
        Py_ssize_t tags[3];
    } sonoptic_upper;

    static void sonoptic_upper_init(sonoptic_upper *u, const float *plane, Py_ssize_t h2,
                                    Py_ssize_t m, Py_ssize_t W, float *mem) {
        u->plane = plane;
        u->h2 = h2;
        u->m = m;
        u->W = W;
        u->rows = mem;
        u->vp = mem + 3 * W;
        u->tags[0] = u->tags[1] = u->tags[2] = -1;
    }

    /* floats of memory one sonoptic_upper needs */
    static Py_ssize_t sonoptic_upper_size(Py_ssize_t m, Py_ssize_t W) {
        return 3 * W + m + 2;
    }

    static const float *sonoptic_upper_src(sonoptic_upper *u, Py_ssize_t i) {
        Py_ssize_t slot = i % 3;
        float *r = u->rows + slot * u->W;
        if (u->tags[slot] != i) {
            sonoptic_up_row(u->plane + i * u->m, u->m, u->W, u->vp, r);
            u->tags[slot] = i;
        }
        return r;
    }

    /* output row y of the expanded plane into out[0..W) */
    SONOPTIC_CLONES
    static void sonoptic_upper_row(sonoptic_upper *u, Py_ssize_t y, float *out) {
        const float scale = 1.0f / 64.0f;
        Py_ssize_t i = y / 2, h2 = u->h2, W = u->W;
        Py_ssize_t next = i + 1 < h2 ? i + 1 : h2 - 1;
        const float *r1 = sonoptic_upper_src(u, i);
        const float *r2 = sonoptic_upper_src(u, next);
        if (y % 2 == 0) {
            Py_ssize_t prev = i > 0 ? i - 1 : (h2 > 1 ? 1 : 0);
            const float *r0 = sonoptic_upper_src(u, prev);
            for (Py_ssize_t x = 0; x < W; x++)
                out[x] = ((r0[x] + r1[x] * 6.0f) + r2[x]) * scale;
        } else {
            for (Py_ssize_t x = 0; x < W; x++) out[x] = ((r1[x] + r2[x]) * 4.0f) * scale;
        }
    }

    /* rows [row0, row1) of every plane of up(src) (ch x h2 x m) into dst (ch x H x W).
       mem: ch * upper_size floats */
    static void sonoptic_pyr_up_rows(const float *src, Py_ssize_t ch, Py_ssize_t h2,
                                     Py_ssize_t m, float *dst, Py_ssize_t H, Py_ssize_t W,
                                     Py_ssize_t row0, Py_ssize_t row1, float *mem) {
        Py_ssize_t us = sonoptic_upper_size(m, W);
        for (Py_ssize_t c = 0; c < ch; c++) {
            sonoptic_upper u;
            sonoptic_upper_init(&u, src + c * h2 * m, h2, m, W, mem + c * us);
            for (Py_ssize_t y = row0; y < row1; y++)
                sonoptic_upper_row(&u, y, dst + (c * H + y) * W);
        }
    }

    /* one level of the collapse of a blended pyramid, planar, rows [row0, row1):
       out = (g - up(g_next)) wt + up(acc_next) for each of the ch planes.
       mem: 2 ch upper_size + 2 W floats */
    SONOPTIC_CLONES
    static void sonoptic_blend_up_rows(
            const float *g, const float *wt, const float *g_next, const float *acc_next,
            float *out, Py_ssize_t ch, Py_ssize_t H, Py_ssize_t W, Py_ssize_t h2,
            Py_ssize_t m, Py_ssize_t row0, Py_ssize_t row1, float *mem) {
        Py_ssize_t us = sonoptic_upper_size(m, W);
        float *ug = mem + 2 * ch * us, *ua = ug + W;
        for (Py_ssize_t c = 0; c < ch; c++) {
            sonoptic_upper up_g, up_a;
            sonoptic_upper_init(&up_g, g_next + c * h2 * m, h2, m, W, mem + 2 * c * us);
            sonoptic_upper_init(&up_a, acc_next + c * h2 * m, h2, m, W, mem + (2 * c + 1) * us);
            for (Py_ssize_t y = row0; y < row1; y++) {
                sonoptic_upper_row(&up_g, y, ug);
                sonoptic_upper_row(&up_a, y, ua);
                const float *gy = g + (c * H + y) * W, *wy = wt + y * W;
                float *o = out + (c * H + y) * W;
                for (Py_ssize_t x = 0; x < W; x++) o[x] = (gy[x] - ug[x]) * wy[x] + ua[x];
            }
        }
    }

    /* the finest level and the final rounding, rows [row0, row1) of (H, W, 3) uint8:
       out = round(clip(i2 + 255 ((D - up(g1)) wt + up(acc1)))), D = i1 / 255 - i2 / 255,
       g1 and acc1 planar (3 x h2 x m).
       mem: 6 upper_size + 5 W floats (expanded rows, the result planes) */
    SONOPTIC_CLONES
    static void sonoptic_fuse_finest_rows(
            const uint8_t *i1, const uint8_t *i2, const float *wt, const float *g1,
            const float *acc1, uint8_t *dst, Py_ssize_t H, Py_ssize_t W, Py_ssize_t h2,
            Py_ssize_t m, Py_ssize_t row0, Py_ssize_t row1, float *mem) {
        const float s = 1.0f / 255.0f;
        Py_ssize_t us = sonoptic_upper_size(m, W);
        sonoptic_upper up_g[3], up_a[3];
        float *ug = mem + 6 * us, *ua = ug + W, *res = ua + W;   /* res: 3 W */
        for (Py_ssize_t c = 0; c < 3; c++) {
            sonoptic_upper_init(&up_g[c], g1 + c * h2 * m, h2, m, W, mem + 2 * c * us);
            sonoptic_upper_init(&up_a[c], acc1 + c * h2 * m, h2, m, W, mem + (2 * c + 1) * us);
        }
        for (Py_ssize_t y = row0; y < row1; y++) {
            const uint8_t *a = i1 + y * W * 3, *b = i2 + y * W * 3;
            const float *wy = wt + y * W;
            for (Py_ssize_t c = 0; c < 3; c++) {
                float *r = res + c * W;
                sonoptic_upper_row(&up_g[c], y, ug);
                sonoptic_upper_row(&up_a[c], y, ua);
                for (Py_ssize_t x = 0; x < W; x++) {
                    float bb = (float)b[3 * x + c];
                    float d = (float)a[3 * x + c] * s - bb * s;
                    r[x] = ((d - ug[x]) * wy[x] + ua[x]) * 255.0f + bb;
                }
            }
            uint8_t *o = dst + y * W * 3;
            const float *r0 = res, *r1 = res + W, *r2 = res + 2 * W;
            for (Py_ssize_t x = 0; x < W; x++) {
                o[3 * x] = sonoptic_round_u8(r0[x]);
                o[3 * x + 1] = sonoptic_round_u8(r1[x]);
                o[3 * x + 2] = sonoptic_round_u8(r2[x]);
            }
        }
    }

    /* ---- CLAHE of 8-bit luma (Zuiderveld 1994, in OpenCV's conventions) ----
       The image is seen as padded on the right and bottom (mirrored, without repeating
       the edge) to tiles of tw x th pixels (see _tile_size). */

    /* histograms of the tiles in tile rows [ty0, ty1):
       hist[((ty - ty0) * tx_n + tx) * 256 + v];
       work: 4 * 256 uint32 per tile column */
    SONOPTIC_CLONES
    static void sonoptic_clahe_hist(const uint8_t *y8, Py_ssize_t h, Py_ssize_t w,
                                    Py_ssize_t tw, Py_ssize_t th, Py_ssize_t tx_n,
                                    Py_ssize_t ty0, Py_ssize_t ty1, uint32_t *hist,
                                    uint32_t *work) {
        for (Py_ssize_t ty = ty0; ty < ty1; ty++) {
            memset(work, 0, (size_t)tx_n * 4 * 256 * sizeof(uint32_t));
            for (Py_ssize_t yy = ty * th; yy < (ty + 1) * th; yy++) {
                const uint8_t *row = y8 + sonoptic_reflect(yy, h) * w;
                for (Py_ssize_t tx = 0; tx < tx_n; tx++) {
                    /* four partial histograms, so that runs of equal values do not
                       wait on each other's increments */
                    uint32_t *hw = work + tx * 4 * 256;
                    Py_ssize_t x0 = tx * tw, x1 = x0 + tw, x = x0;
                    Py_ssize_t xe = x1 < w ? x1 : w;
                    for (; x + 4 <= xe; x += 4) {
                        hw[row[x]]++;
                        hw[256 + row[x + 1]]++;
                        hw[512 + row[x + 2]]++;
                        hw[768 + row[x + 3]]++;
                    }
                    for (; x < xe; x++) hw[row[x]]++;
                    for (; x < x1; x++) hw[row[sonoptic_reflect(x, w)]]++;
                }
            }
            for (Py_ssize_t tx = 0; tx < tx_n; tx++) {
                uint32_t *hw = work + tx * 4 * 256, *ho = hist + ((ty - ty0) * tx_n + tx) * 256;
                for (int v = 0; v < 256; v++)
                    ho[v] = hw[v] + hw[256 + v] + hw[512 + v] + hw[768 + v];
            }
        }
    }

    /* the mapping of one tile from its histogram (modified in place): the counts are
       clipped at `limit` (0: none), the excess is spread evenly over all bins, the rest
       one count at a time over evenly spaced bins; then the scaled cumulative sum */
    static void sonoptic_clahe_lut(uint32_t *hist, uint32_t limit, Py_ssize_t area,
                                   uint8_t *lut) {
        if (limit > 0) {
            uint32_t excess = 0;
            for (int v = 0; v < 256; v++) {
                if (hist[v] > limit) {
                    excess += hist[v] - limit;
                    hist[v] = limit;
                }
            }
            uint32_t batch = excess / 256, residual = excess - batch * 256;
            for (int v = 0; v < 256; v++) hist[v] += batch;
            if (residual > 0) {
                uint32_t step = 256 / residual;
                if (step < 1) step = 1;
                for (uint32_t v = 0; v < 256 && residual > 0; v += step, residual--) hist[v]++;
            }
        }
        const float scale = 255.0f / (float)area;
        uint32_t sum = 0;
        for (int v = 0; v < 256; v++) {
            sum += hist[v];
            lut[v] = sonoptic_round_u8((float)sum * scale);
        }
    }

    /* sat(s + d) per channel for the RGB pixels of one row, d = nl - l, and the luma of
       the result */
    static inline void sonoptic_add_change_row(
            const uint8_t *restrict s, const uint8_t *restrict l,
            const uint8_t *restrict nl, uint8_t *restrict o, uint8_t *restrict ol,
            Py_ssize_t w) {
        for (Py_ssize_t x = 0; x < w; x++) {
            int32_t d = (int32_t)nl[x] - (int32_t)l[x];
            int32_t r = s[3 * x] + d, g = s[3 * x + 1] + d, b = s[3 * x + 2] + d;
            r = r < 0 ? 0 : (r > 255 ? 255 : r);
            g = g < 0 ? 0 : (g > 255 ? 255 : g);
            b = b < 0 ? 0 : (b > 255 ? 255 : b);
            o[3 * x] = (uint8_t)r;
            o[3 * x + 1] = (uint8_t)g;
            o[3 * x + 2] = (uint8_t)b;
            ol[x] = (uint8_t)sonoptic_luma(r, g, b);
        }
    }

    /* one row of the interpolated mapping (restrict: lets the lookups vectorize) */
    static inline void sonoptic_clahe_row(
            const uint8_t *restrict yr, const int32_t *restrict c1,
            const int32_t *restrict c2, const float *restrict xw,
            const float *restrict lr1, const float *restrict lr2, float ya, float ya1,
            uint8_t *restrict yrow, Py_ssize_t w) {
        for (Py_ssize_t x = 0; x < w; x++) {
            int32_t v = yr[x];
            int32_t i1 = c1[x] + v, i2 = c2[x] + v;
            float xa = xw[x], xa1 = 1.0f - xa;
            float res = (lr1[i1] * xa1 + lr1[i2] * xa) * ya1
                      + (lr2[i1] * xa1 + lr2[i2] * xa) * ya;
            yrow[x] = sonoptic_round_u8(res);
        }
    }

    /* rows [row0, row1): the equalized luma, interpolated bilinearly between the four
       nearest tiles' mappings (flut: the mappings as floats, (ty_n * tx_n) x 256), its
       change added to the three channels of src with saturation, and the luma of the
       result. cols: 2 * w ints; xw: w floats; yrow: w bytes */
    SONOPTIC_CLONES
    static void sonoptic_clahe_apply_rows(
            const uint8_t *src, const uint8_t *y8, const float *flut, uint8_t *dst,
            uint8_t *dst_luma, Py_ssize_t w, Py_ssize_t tw, Py_ssize_t th,
            Py_ssize_t tx_n, Py_ssize_t ty_n, Py_ssize_t row0, Py_ssize_t row1,
            int32_t *cols, float *xw, uint8_t *yrow) {
        const float inv_tw = 1.0f / (float)tw, inv_th = 1.0f / (float)th;
        int32_t *c1 = cols, *c2 = cols + w;
        for (Py_ssize_t x = 0; x < w; x++) {
            float txf = (float)x * inv_tw - 0.5f;
            int32_t t1 = (int32_t)floorf(txf);
            float xa = txf - (float)t1;
            int32_t t2 = t1 + 1;
            c1[x] = (t1 > 0 ? t1 : 0) * 256;
            c2[x] = (t2 < tx_n - 1 ? t2 : (int32_t)tx_n - 1) * 256;
            xw[x] = xa;
        }
        for (Py_ssize_t y = row0; y < row1; y++) {
            float tyf = (float)y * inv_th - 0.5f;
            int32_t t1 = (int32_t)floorf(tyf);
            float ya = tyf - (float)t1, ya1 = 1.0f - ya;
            int32_t t2 = t1 + 1;
            t1 = t1 > 0 ? t1 : 0;
            t2 = t2 < ty_n - 1 ? t2 : (int32_t)ty_n - 1;
            const uint8_t *yr = y8 + y * w;
            sonoptic_clahe_row(yr, c1, c2, xw, flut + t1 * tx_n * 256, flut + t2 * tx_n * 256,
                               ya, ya1, yrow, w);
            sonoptic_add_change_row(src + y * w * 3, yr, yrow, dst + y * w * 3,
                                    dst_luma + y * w, w);
        }
    }

    /* ---- pyramid reduction of the inputs' difference, as cv2.pyrDown of
       D = i1 / 255 - i2 / 255: kernel [1 4 6 4 1] / 16 per axis, mirrored borders ---- */

    /* row y of the three planes of D (y already in range) into d (3 rows of W) */
    static inline void sonoptic_diff_row(const uint8_t *restrict a,
                                         const uint8_t *restrict b, Py_ssize_t W,
                                         float *restrict d) {
        const float s = 1.0f / 255.0f;
        float *d0 = d, *d1 = d + W, *d2 = d + 2 * W;
        for (Py_ssize_t x = 0; x < W; x++) {
            d0[x] = (float)a[3 * x] * s - (float)b[3 * x] * s;
            d1[x] = (float)a[3 * x + 1] * s - (float)b[3 * x + 1] * s;
            d2[x] = (float)a[3 * x + 2] * s - (float)b[3 * x + 2] * s;
        }
    }

    /* one row v[0..W) reduced along x into out[0..m), m = (W + 1) / 2, divided by 256;
       vp: W + 4 floats */
    static inline void sonoptic_down_row(const float *restrict v, Py_ssize_t W,
                                         Py_ssize_t m, float *restrict vp,
                                         float *restrict out) {
        const float scale = 1.0f / 256.0f;
        for (Py_ssize_t x = 0; x < W; x++) vp[x + 2] = v[x];
        vp[1] = v[sonoptic_reflect(-1, W)];
        vp[0] = v[sonoptic_reflect(-2, W)];
        vp[W + 2] = v[sonoptic_reflect(W, W)];
        vp[W + 3] = v[sonoptic_reflect(W + 1, W)];
        for (Py_ssize_t j = 0; j < m; j++)
            out[j] = (((vp[2 * j] + vp[2 * j + 4]) + (vp[2 * j + 1] + vp[2 * j + 3]) * 4.0f)
                      + vp[2 * j + 2] * 6.0f) * scale;
    }

    /* rows [row0, row1) of the three planes (3 x h2 x m) of pyrDown(D), from the
       (H, W, 3) uint8 inputs. mem: 5 * 3W (cached rows of D) + W + (W + 4) floats */
    SONOPTIC_CLONES
    static void sonoptic_diff_down_rows(const uint8_t *i1, const uint8_t *i2, float *out,
                                        Py_ssize_t H, Py_ssize_t W, Py_ssize_t h2,
                                        Py_ssize_t m, Py_ssize_t row0, Py_ssize_t row1,
                                        float *mem) {
        float *ring = mem, *v = mem + 15 * W, *vp = v + W;
        Py_ssize_t tags[5] = {-1, -1, -1, -1, -1};
        const float *rows[5];
        for (Py_ssize_t i = row0; i < row1; i++) {
            for (Py_ssize_t k = 0; k < 5; k++) {
                Py_ssize_t idx = sonoptic_reflect(2 * i + k - 2, H), slot = idx % 5;
                float *r = ring + slot * 3 * W;
                if (tags[slot] != idx) {
                    sonoptic_diff_row(i1 + idx * W * 3, i2 + idx * W * 3, W, r);
                    tags[slot] = idx;
                }
                rows[k] = r;
            }
            for (Py_ssize_t c = 0; c < 3; c++) {
                const float *r0 = rows[0] + c * W, *r1 = rows[1] + c * W, *r2 = rows[2] + c * W;
                const float *r3 = rows[3] + c * W, *r4 = rows[4] + c * W;
                for (Py_ssize_t x = 0; x < W; x++)
                    v[x] = ((r0[x] + r4[x]) + (r1[x] + r3[x]) * 4.0f) + r2[x] * 6.0f;
                sonoptic_down_row(v, W, m, vp, out + (c * h2 + i) * m);
            }
        }
    }

    /* ---- Eq. 2-3 on uint8: c' = round(clip(c + k_c G (255 - c) / 255)) for R and B ---- */
    SONOPTIC_CLONES
    static void sonoptic_compensate_rows(const uint8_t *restrict src, uint8_t *restrict dst,
                                         Py_ssize_t W, float k_r, float k_b,
                                         Py_ssize_t row0, Py_ssize_t row1) {
        const float s = 1.0f / 255.0f;
        const float kr = k_r * s, kb = k_b * s;
        for (Py_ssize_t y = row0; y < row1; y++) {
            const uint8_t *p = src + y * W * 3;
            uint8_t *o = dst + y * W * 3;
            for (Py_ssize_t x = 0; x < W; x++) {
                float r = (float)p[3 * x], g = (float)p[3 * x + 1], b = (float)p[3 * x + 2];
                o[3 * x] = sonoptic_round_u8(r + kr * g * (255.0f - r));
                o[3 * x + 1] = p[3 * x + 1];
                o[3 * x + 2] = sonoptic_round_u8(b + kb * g * (255.0f - b));
            }
        }
    }

    /* per-pixel Eq. 5 of two uint8 inputs whose weights sum to 1, rows [row0, row1):
       out = round(clip(i2 + 255 (D wt))), D = i1 / 255 - i2 / 255 */
    SONOPTIC_CLONES
    static void sonoptic_fuse_naive_rows(const uint8_t *restrict i1,
                                         const uint8_t *restrict i2,
                                         const float *restrict wt, uint8_t *restrict dst,
                                         Py_ssize_t W, Py_ssize_t row0, Py_ssize_t row1) {
        const float s = 1.0f / 255.0f;
        for (Py_ssize_t y = row0; y < row1; y++) {
            const uint8_t *a = i1 + y * W * 3, *b = i2 + y * W * 3;
            const float *wy = wt + y * W;
            uint8_t *o = dst + y * W * 3;
            for (Py_ssize_t x = 0; x < W; x++) {
                for (Py_ssize_t c = 0; c < 3; c++) {
                    float bb = (float)b[3 * x + c];
                    float d = (float)a[3 * x + c] * s - bb * s;
                    o[3 * x + c] = sonoptic_round_u8((d * wy[x]) * 255.0f + bb);
                }
            }
        }
    }

    /* per-channel min and max of near - far over rows [row0, row1) of (H, W, 3) */
    SONOPTIC_CLONES
    static void sonoptic_band_range_rows(const uint8_t *restrict near,
                                         const uint8_t *restrict far, Py_ssize_t W,
                                         Py_ssize_t row0, Py_ssize_t row1,
                                         int32_t *restrict lo, int32_t *restrict hi) {
        int32_t l0 = 255, l1 = 255, l2 = 255, h0 = -255, h1 = -255, h2 = -255;
        for (Py_ssize_t y = row0; y < row1; y++) {
            const uint8_t *a = near + y * W * 3, *b = far + y * W * 3;
            for (Py_ssize_t x = 0; x < W; x++) {
                int32_t d0 = (int32_t)a[3 * x] - b[3 * x];
                int32_t d1 = (int32_t)a[3 * x + 1] - b[3 * x + 1];
                int32_t d2 = (int32_t)a[3 * x + 2] - b[3 * x + 2];
                l0 = d0 < l0 ? d0 : l0; h0 = d0 > h0 ? d0 : h0;
                l1 = d1 < l1 ? d1 : l1; h1 = d1 > h1 ? d1 : h1;
                l2 = d2 < l2 ? d2 : l2; h2 = d2 > h2 ? d2 : h2;
            }
        }
        lo[0] = l0; lo[1] = l1; lo[2] = l2; hi[0] = h0; hi[1] = h1; hi[2] = h2;
    }

    /* dst = round(clip(0.5 x + a_c (near - far) + b_c)) over rows [row0, row1) */
    SONOPTIC_CLONES
    static void sonoptic_detail_rows(const uint8_t *restrict src,
                                     const uint8_t *restrict near,
                                     const uint8_t *restrict far, const float *restrict a,
                                     const float *restrict b, uint8_t *restrict dst,
                                     Py_ssize_t W, Py_ssize_t row0, Py_ssize_t row1) {
        const float a0 = a[0], a1 = a[1], a2 = a[2], b0 = b[0], b1 = b[1], b2 = b[2];
        for (Py_ssize_t y = row0; y < row1; y++) {
            const Py_ssize_t o = y * W * 3;
            const uint8_t *s = src + o, *n = near + o, *f = far + o;
            uint8_t *d = dst + o;
            for (Py_ssize_t x = 0; x < W; x++) {
                float v0 = 0.5f * (float)s[3 * x] + a0 * (float)((int32_t)n[3 * x] - f[3 * x]);
                float v1 = 0.5f * (float)s[3 * x + 1]
                           + a1 * (float)((int32_t)n[3 * x + 1] - f[3 * x + 1]);
                float v2 = 0.5f * (float)s[3 * x + 2]
                           + a2 * (float)((int32_t)n[3 * x + 2] - f[3 * x + 2]);
                d[3 * x] = sonoptic_round_u8(v0 + b0);
                d[3 * x + 1] = sonoptic_round_u8(v1 + b1);
                d[3 * x + 2] = sonoptic_round_u8(v2 + b2);
            }
        }
    }
    """
    Py_ssize_t sonoptic_reflect(Py_ssize_t i, Py_ssize_t n) nogil
    void sonoptic_unsharp_rows(
        const uint8_t *src, uint8_t *dst, Py_ssize_t h, Py_ssize_t w, Py_ssize_t ch,
        const float *c, Py_ssize_t r, float gamma, Py_ssize_t row0, Py_ssize_t row1,
        float *work, Py_ssize_t *tags, const float **ptrs) nogil
    void sonoptic_weight_row(const uint8_t *src, const uint8_t *y8, Py_ssize_t h,
                             Py_ssize_t w, Py_ssize_t y, int32_t *yb, float *out) nogil
    void sonoptic_normalize_row(const float *a, const float *b, float d, Py_ssize_t w,
                                float *out) nogil
    Py_ssize_t sonoptic_upper_size(Py_ssize_t m, Py_ssize_t W) nogil
    void sonoptic_pyr_up_rows(const float *src, Py_ssize_t ch, Py_ssize_t h2, Py_ssize_t m,
                              float *dst, Py_ssize_t H, Py_ssize_t W, Py_ssize_t row0,
                              Py_ssize_t row1, float *mem) nogil
    void sonoptic_blend_up_rows(
        const float *g, const float *wt, const float *g_next, const float *acc_next,
        float *out, Py_ssize_t ch, Py_ssize_t H, Py_ssize_t W, Py_ssize_t h2,
        Py_ssize_t m, Py_ssize_t row0, Py_ssize_t row1, float *mem) nogil
    void sonoptic_fuse_finest_rows(
        const uint8_t *i1, const uint8_t *i2, const float *wt, const float *g1,
        const float *acc1, uint8_t *dst, Py_ssize_t H, Py_ssize_t W, Py_ssize_t h2,
        Py_ssize_t m, Py_ssize_t row0, Py_ssize_t row1, float *mem) nogil
    void sonoptic_clahe_hist(const uint8_t *y8, Py_ssize_t h, Py_ssize_t w, Py_ssize_t tw,
                             Py_ssize_t th, Py_ssize_t tx_n, Py_ssize_t ty0, Py_ssize_t ty1,
                             uint32_t *hist, uint32_t *work) nogil
    void sonoptic_clahe_lut(uint32_t *hist, uint32_t limit, Py_ssize_t area,
                            uint8_t *lut) nogil
    void sonoptic_clahe_apply_rows(
        const uint8_t *src, const uint8_t *y8, const float *flut, uint8_t *dst,
        uint8_t *dst_luma, Py_ssize_t w, Py_ssize_t tw, Py_ssize_t th, Py_ssize_t tx_n,
        Py_ssize_t ty_n, Py_ssize_t row0, Py_ssize_t row1, int32_t *cols, float *xw,
        uint8_t *yrow) nogil
    void sonoptic_diff_down_rows(const uint8_t *i1, const uint8_t *i2, float *out,
                                 Py_ssize_t H, Py_ssize_t W, Py_ssize_t h2, Py_ssize_t m,
                                 Py_ssize_t row0, Py_ssize_t row1, float *mem) nogil
    void sonoptic_compensate_rows(const uint8_t *src, uint8_t *dst, Py_ssize_t W,
                                  float k_r, float k_b, Py_ssize_t row0,
                                  Py_ssize_t row1) nogil
    void sonoptic_fuse_naive_rows(const uint8_t *i1, const uint8_t *i2, const float *wt,
                                  uint8_t *dst, Py_ssize_t W, Py_ssize_t row0,
                                  Py_ssize_t row1) nogil
    void sonoptic_band_range_rows(const uint8_t *near, const uint8_t *far, Py_ssize_t W,
                                  Py_ssize_t row0, Py_ssize_t row1, int32_t *lo,
                                  int32_t *hi) nogil
    void sonoptic_detail_rows(const uint8_t *src, const uint8_t *near, const uint8_t *far,
                              const float *a, const float *b, uint8_t *dst, Py_ssize_t W,
                              Py_ssize_t row0, Py_ssize_t row1) nogil


cdef void *_alloc(size_t nbytes) except NULL:
    """``malloc`` that raises MemoryError (never returns NULL; 0 bytes gives 1)."""
    cdef void *mem = malloc(nbytes if nbytes > 0 else 1)
    if mem == NULL:
        raise MemoryError()
    return mem


cdef float *_alloc_floats(Py_ssize_t n) except NULL:
    return <float *> _alloc(n * sizeof(float))


cdef _check_rows(Py_ssize_t row0, Py_ssize_t row1, Py_ssize_t h):
    if not 0 <= row0 <= row1 <= h:
        raise ValueError(f"row range [{row0}, {row1}) must lie within [0, {h}]")


cdef _check_same(tuple a, tuple b, str name):
    if a != b:
        raise ValueError(f"{name} must have shape {a}, got {b}")


def unsharp_u8(const uint8_t[:, :, ::1] src, uint8_t[:, :, ::1] dst,
               const float[::1] half_kernel, float gamma, Py_ssize_t row0,
               Py_ssize_t row1):
    """Rows ``[row0, row1)`` of ``round(clip((1 + gamma) x - gamma G*x))`` into ``dst``.

    ``G`` is the separable symmetric kernel whose taps at offsets ``0, 1, ..., r``
    are ``half_kernel`` (float32, mirrored borders), applied along rows and columns
    of each channel in float32. ``dst`` must not be ``src`` (rows are read after
    others are written).
    """
    cdef Py_ssize_t h = src.shape[0], w = src.shape[1], ch = src.shape[2]
    cdef Py_ssize_t r = half_kernel.shape[0] - 1, n, slots
    cdef float *work = NULL
    cdef Py_ssize_t *tags = NULL
    cdef const float **ptrs = NULL
    _check_same((h, w, ch), (dst.shape[0], dst.shape[1], dst.shape[2]), "dst")
    _check_rows(row0, row1, h)
    if r < 0:
        raise ValueError("half_kernel must have at least one tap, got none")
    if row0 == row1 or w == 0 or ch == 0:
        return
    n = w * ch
    slots = min(2 * r + 1, h)
    try:
        work = _alloc_floats(slots * n + n + 2 * r * ch + n)
        tags = <Py_ssize_t *> _alloc(slots * sizeof(Py_ssize_t))
        ptrs = <const float **> _alloc(2 * (2 * r + 1) * sizeof(float *))
        with nogil:
            sonoptic_unsharp_rows(&src[0, 0, 0], &dst[0, 0, 0], h, w, ch, &half_kernel[0],
                                  r, gamma, row0, row1, work, tags, ptrs)
    finally:
        free(work)
        free(tags)
        free(ptrs)


cdef _check_rgb_luma(const uint8_t[:, :, ::1] rgb, const uint8_t[:, ::1] luma, str name):
    if rgb.shape[2] != 3:
        raise ValueError(f"{name} must have 3 channels, got {rgb.shape[2]}")
    _check_same((rgb.shape[0], rgb.shape[1]), (luma.shape[0], luma.shape[1]),
                f"the luma of {name}")


cdef bint _weight_rows(const uint8_t[:, :, ::1] src, const uint8_t[:, ::1] luma, str name,
                       float[:, ::1] out, Py_ssize_t row0, Py_ssize_t row1) except -1:
    """Checks shared by the weight kernels; false when there is nothing to do."""
    _check_rgb_luma(src, luma, name)
    _check_same((src.shape[0], src.shape[1]), (out.shape[0], out.shape[1]), "out")
    _check_rows(row0, row1, src.shape[0])
    return row0 < row1 and src.shape[1] > 0


def weight_u8(const uint8_t[:, :, ::1] src, const uint8_t[:, ::1] luma, float[:, ::1] out,
              Py_ssize_t row0, Py_ssize_t row1):
    """Rows ``[row0, row1)`` of the fusion weight of an RGB uint8 image into ``out``.

    The weight is ``|Laplacian(Y)| / 255 + sqrt(sum_c (c - Y)^2 / 3) / 255`` with
    ``Y = luma``, the image's 8-bit luma, and the 4-neighbour Laplacian (mirrored
    borders).
    """
    cdef Py_ssize_t h = src.shape[0], w = src.shape[1], y
    cdef int32_t *yb = NULL
    if not _weight_rows(src, luma, "src", out, row0, row1):
        return
    try:
        yb = <int32_t *> _alloc((w + 2) * sizeof(int32_t))
        with nogil:
            for y in range(row0, row1):
                sonoptic_weight_row(&src[0, 0, 0], &luma[0, 0], h, w, y, yb, &out[y, 0])
    finally:
        free(yb)


def normalized_weights_u8(const uint8_t[:, :, ::1] i1, const uint8_t[:, ::1] y1,
                          const uint8_t[:, :, ::1] i2, const uint8_t[:, ::1] y2,
                          float regularization, float[:, ::1] out, Py_ssize_t row0,
                          Py_ssize_t row1):
    """Rows ``[row0, row1)`` of the first normalized weight ``(a + d) / (a + b + 2 d)``.

    ``a`` and ``b`` are the :func:`weight_u8` maps of ``i1`` and ``i2`` (with lumas
    ``y1`` and ``y2``) and ``d`` the regularization; with ``d = 0`` pixels where both
    weights are 0 get 1/2.
    """
    cdef Py_ssize_t h = i1.shape[0], w = i1.shape[1], y
    cdef int32_t *yb = NULL
    cdef float *ab = NULL
    cdef bint todo
    _check_same((h, w, 3), (i2.shape[0], i2.shape[1], i2.shape[2]), "i2")
    todo = _weight_rows(i1, y1, "i1", out, row0, row1)
    if not _weight_rows(i2, y2, "i2", out, row0, row1) or not todo:
        return
    try:
        yb = <int32_t *> _alloc((w + 2) * sizeof(int32_t))
        ab = _alloc_floats(2 * w)
        with nogil:
            for y in range(row0, row1):
                sonoptic_weight_row(&i1[0, 0, 0], &y1[0, 0], h, w, y, yb, ab)
                sonoptic_weight_row(&i2[0, 0, 0], &y2[0, 0], h, w, y, yb, ab + w)
                sonoptic_normalize_row(ab, ab + w, regularization, w, &out[y, 0])
    finally:
        free(yb)
        free(ab)


cdef _check_expansion(tuple small, tuple big, str name):
    # cv2.pyrUp sizes: each side twice the source's, or one less
    if not (small[0] > 0 and small[1] > 0 and 2 * small[0] - 1 <= big[0] <= 2 * small[0]
            and 2 * small[1] - 1 <= big[1] <= 2 * small[1]):
        raise ValueError(f"{name} of shape {small} does not expand to {big}")


def pyr_up(const float[:, :, ::1] src, float[:, :, ::1] dst, Py_ssize_t row0,
           Py_ssize_t row1):
    """Rows ``[row0, row1)`` of ``cv2.pyrUp`` of each plane of ``src`` (planar, float32).

    ``src`` is (C, h, w), ``dst`` (C, H, W) with H in {2h - 1, 2h}, W in {2w - 1, 2w}.
    The kernel is ``[1 4 6 4 1] / 8`` along each axis; the first row and column are
    mirrored without repeating the edge and the last ones repeated, as OpenCV does.
    """
    cdef Py_ssize_t ch = src.shape[0], h2 = src.shape[1], m = src.shape[2]
    cdef Py_ssize_t H = dst.shape[1], W = dst.shape[2]
    cdef float *mem = NULL
    _check_same((ch,), (dst.shape[0],), "dst planes")
    _check_expansion((h2, m), (H, W), "src")
    _check_rows(row0, row1, H)
    if row0 == row1 or ch == 0:
        return
    mem = _alloc_floats(ch * sonoptic_upper_size(m, W))
    try:
        with nogil:
            sonoptic_pyr_up_rows(&src[0, 0, 0], ch, h2, m, &dst[0, 0, 0], H, W, row0, row1,
                                 mem)
    finally:
        free(mem)


def blend_up_level(const float[:, :, ::1] g, const float[:, ::1] weight,
                   const float[:, :, ::1] g_next, const float[:, :, ::1] acc_next,
                   float[:, :, ::1] out, Py_ssize_t row0, Py_ssize_t row1):
    """Rows ``[row0, row1)`` of ``(g - up(g_next)) weight + up(acc_next)``, planar float32.

    One level of the collapse of a blended pyramid: ``g`` (C, H, W) is a Gaussian level,
    ``g_next`` (C, h, w) the next one (so ``g - up(g_next)`` is the band-pass level),
    ``weight`` (H, W) the weight map's Gaussian level and ``acc_next`` (C, h, w) the
    collapse of the coarser blended levels; ``up`` is :func:`pyr_up`. ``out`` is
    (C, H, W) and may be ``g``.
    """
    cdef Py_ssize_t ch = g.shape[0], H = g.shape[1], W = g.shape[2]
    cdef Py_ssize_t h2 = g_next.shape[1], m = g_next.shape[2]
    cdef float *mem = NULL
    _check_same((ch, h2, m), (acc_next.shape[0], acc_next.shape[1], acc_next.shape[2]),
                "acc_next")
    _check_same((ch,), (g_next.shape[0],), "g_next planes")
    _check_same((ch, H, W), (out.shape[0], out.shape[1], out.shape[2]), "out")
    _check_same((H, W), (weight.shape[0], weight.shape[1]), "weight")
    _check_expansion((h2, m), (H, W), "g_next")
    _check_rows(row0, row1, H)
    if row0 == row1 or ch == 0:
        return
    mem = _alloc_floats(2 * ch * sonoptic_upper_size(m, W) + 2 * W)
    try:
        with nogil:
            sonoptic_blend_up_rows(&g[0, 0, 0], &weight[0, 0], &g_next[0, 0, 0],
                                   &acc_next[0, 0, 0], &out[0, 0, 0], ch, H, W, h2, m,
                                   row0, row1, mem)
    finally:
        free(mem)


def fuse_finest_u8(const uint8_t[:, :, ::1] i1, const uint8_t[:, :, ::1] i2,
                   const float[:, ::1] weight, const float[:, :, ::1] g1,
                   const float[:, :, ::1] acc1, uint8_t[:, :, ::1] dst,
                   Py_ssize_t row0, Py_ssize_t row1):
    """Rows ``[row0, row1)`` of ``round(clip(i2 + 255 ((D - up(g1)) weight + up(acc1))))``.

    The finest level of the two-input pyramid fusion and the final rounding to uint8:
    ``i1``, ``i2`` and ``dst`` are (H, W, 3) uint8, ``D = i1 / 255 - i2 / 255``,
    ``g1`` (3, h, w) is the second Gaussian level of ``D`` (planar), ``acc1`` the
    collapse of the blended levels from the second on, ``weight`` (H, W) the first
    input's normalized weight; ``up`` is :func:`pyr_up`.
    """
    cdef Py_ssize_t H = i1.shape[0], W = i1.shape[1]
    cdef Py_ssize_t h2 = g1.shape[1], m = g1.shape[2]
    cdef float *mem = NULL
    cdef tuple shape = (H, W, 3)
    if i1.shape[2] != 3:
        raise ValueError(f"i1 must have 3 channels, got {i1.shape[2]}")
    _check_same(shape, (i2.shape[0], i2.shape[1], i2.shape[2]), "i2")
    _check_same(shape, (dst.shape[0], dst.shape[1], dst.shape[2]), "dst")
    _check_same((H, W), (weight.shape[0], weight.shape[1]), "weight")
    _check_same((3,), (g1.shape[0],), "g1 planes")
    _check_same((3, h2, m), (acc1.shape[0], acc1.shape[1], acc1.shape[2]), "acc1")
    _check_expansion((h2, m), (H, W), "g1")
    _check_rows(row0, row1, H)
    if row0 == row1:
        return
    mem = _alloc_floats(6 * sonoptic_upper_size(m, W) + 5 * W)
    try:
        with nogil:
            sonoptic_fuse_finest_rows(&i1[0, 0, 0], &i2[0, 0, 0], &weight[0, 0], &g1[0, 0, 0],
                                      &acc1[0, 0, 0], &dst[0, 0, 0], H, W, h2, m, row0, row1,
                                      mem)
    finally:
        free(mem)


cdef tuple _tile_size(Py_ssize_t h, Py_ssize_t w, Py_ssize_t tiles_x, Py_ssize_t tiles_y):
    # OpenCV's convention: unless both sides divide evenly, both are padded by
    # tiles - side % tiles (a side that divides evenly gets whole extra pixels per tile)
    if h % tiles_y or w % tiles_x:
        return (w + tiles_x - w % tiles_x) // tiles_x, (h + tiles_y - h % tiles_y) // tiles_y
    return w // tiles_x, h // tiles_y


def clahe_luts(const uint8_t[:, ::1] luma, Py_ssize_t tiles_x, Py_ssize_t tiles_y,
               double clip_limit, uint8_t[:, :, ::1] luts, Py_ssize_t ty0, Py_ssize_t ty1):
    """CLAHE mappings of the tile rows ``[ty0, ty1)`` of an 8-bit image into ``luts``.

    ``luts`` is (tiles_y, tiles_x, 256). Unless both sides are whole numbers of tiles,
    the image is padded on the right and bottom (mirrored, without repeating the edge)
    by ``tiles - side % tiles`` pixels on each side, as OpenCV does; each tile's
    histogram is clipped at ``max(1, int(clip_limit * tile_area / 256))`` counts
    (``clip_limit`` 0: no clipping), the excess spread over the bins, and the mapping is
    the cumulative histogram scaled to 0-255, as OpenCV's ``createCLAHE``.
    """
    cdef Py_ssize_t h = luma.shape[0], w = luma.shape[1], tw, th, t, area
    cdef uint32_t limit = 0
    cdef uint32_t *hist = NULL
    cdef uint32_t *work = NULL
    if tiles_x < 1 or tiles_y < 1:
        raise ValueError(f"tile grid must be at least 1 x 1, got {tiles_x} x {tiles_y}")
    _check_same((tiles_y, tiles_x, 256), (luts.shape[0], luts.shape[1], luts.shape[2]),
                "luts")
    _check_rows(ty0, ty1, tiles_y)
    if h == 0 or w == 0:
        raise ValueError("luma must not be empty")
    if ty0 == ty1:
        return
    tw, th = _tile_size(h, w, tiles_x, tiles_y)
    area = tw * th
    if clip_limit > 0:
        limit = <uint32_t> max(1, <Py_ssize_t> (clip_limit * area / 256))
    try:
        hist = <uint32_t *> _alloc((ty1 - ty0) * tiles_x * 256 * sizeof(uint32_t))
        work = <uint32_t *> _alloc(tiles_x * 4 * 256 * sizeof(uint32_t))
        with nogil:
            sonoptic_clahe_hist(&luma[0, 0], h, w, tw, th, tiles_x, ty0, ty1, hist, work)
            for t in range(ty0 * tiles_x, ty1 * tiles_x):
                sonoptic_clahe_lut(hist + (t - ty0 * tiles_x) * 256, limit, area,
                                   &luts[0, 0, 0] + t * 256)
    finally:
        free(hist)
        free(work)


def clahe_apply_u8(const uint8_t[:, :, ::1] src, const uint8_t[:, ::1] luma,
                   const uint8_t[:, :, ::1] luts, uint8_t[:, :, ::1] dst,
                   uint8_t[:, ::1] dst_luma, Py_ssize_t row0, Py_ssize_t row1):
    """Rows ``[row0, row1)`` of ``sat(src + (Y' - Y))`` and of the result's luma.

    ``Y`` is ``luma``, the image's 8-bit luma, and ``Y'`` its CLAHE: the mappings
    ``luts`` of :func:`clahe_luts` interpolated bilinearly between the centres of the
    four nearest tiles (rounded to 8 bits, as OpenCV's ``CLAHE.apply``). The same change
    is added to the three channels with saturation to [0, 255].
    """
    cdef Py_ssize_t h = src.shape[0], w = src.shape[1]
    cdef Py_ssize_t ty_n = luts.shape[0], tx_n = luts.shape[1], tw, th
    cdef int32_t *cols = NULL
    cdef float *xw = NULL
    cdef float *flut = NULL
    cdef uint8_t *yrow = NULL
    cdef Py_ssize_t k, nl, t_lo, t_hi
    _check_rgb_luma(src, luma, "src")
    _check_same((h, w, 3), (dst.shape[0], dst.shape[1], dst.shape[2]), "dst")
    _check_same((h, w), (dst_luma.shape[0], dst_luma.shape[1]), "dst_luma")
    if luts.shape[2] != 256 or ty_n < 1 or tx_n < 1:
        raise ValueError(f"luts must be (tiles_y, tiles_x, 256), got {tuple(luts.shape)}")
    _check_rows(row0, row1, h)
    if row0 == row1 or w == 0:
        return
    tw, th = _tile_size(h, w, tx_n, ty_n)
    nl = ty_n * tx_n * 256
    t_lo = max(0, row0 // th - 1)
    t_hi = min(ty_n - 1, (row1 - 1) // th + 1)
    try:
        cols = <int32_t *> _alloc(2 * w * sizeof(int32_t))
        xw = _alloc_floats(w)
        flut = _alloc_floats(nl)
        yrow = <uint8_t *> _alloc(w)
        with nogil:
            # only the tile rows these rows interpolate between (a fine grid has many)
            for k in range(t_lo * tx_n * 256, (t_hi + 1) * tx_n * 256):
                flut[k] = <float> (&luts[0, 0, 0])[k]
            sonoptic_clahe_apply_rows(&src[0, 0, 0], &luma[0, 0], flut, &dst[0, 0, 0],
                                      &dst_luma[0, 0], w, tw, th, tx_n, ty_n, row0, row1,
                                      cols, xw, yrow)
    finally:
        free(cols)
        free(xw)
        free(flut)
        free(yrow)


def diff_down_u8(const uint8_t[:, :, ::1] i1, const uint8_t[:, :, ::1] i2,
                 float[:, :, ::1] out, Py_ssize_t row0, Py_ssize_t row1):
    """Rows ``[row0, row1)`` of ``cv2.pyrDown`` of the planes of ``i1 / 255 - i2 / 255``.

    ``i1``, ``i2`` are (H, W, 3) uint8; ``out`` is (3, (H + 1) // 2, (W + 1) // 2)
    float32. The full-size difference is never stored.
    """
    cdef Py_ssize_t H = i1.shape[0], W = i1.shape[1]
    cdef Py_ssize_t h2 = (H + 1) // 2, m = (W + 1) // 2
    cdef float *mem = NULL
    if i1.shape[2] != 3:
        raise ValueError(f"i1 must have 3 channels, got {i1.shape[2]}")
    _check_same((H, W, 3), (i2.shape[0], i2.shape[1], i2.shape[2]), "i2")
    _check_same((3, h2, m), (out.shape[0], out.shape[1], out.shape[2]), "out")
    _check_rows(row0, row1, h2)
    if row0 == row1:
        return
    mem = _alloc_floats(15 * W + W + W + 4)
    try:
        with nogil:
            sonoptic_diff_down_rows(&i1[0, 0, 0], &i2[0, 0, 0], &out[0, 0, 0], H, W, h2, m,
                                    row0, row1, mem)
    finally:
        free(mem)


def compensate_u8(const uint8_t[:, :, ::1] src, uint8_t[:, :, ::1] dst, float k_r,
                  float k_b, Py_ssize_t row0, Py_ssize_t row1):
    """Rows ``[row0, row1)`` of Eq. 2-3 on an RGB uint8 image, rounded and clipped.

    ``c' = c + k_c G (255 - c) / 255`` for ``c`` = R (gain ``k_r``) and B (``k_b``),
    in float32, rounded to uint8 with saturation; G is copied.
    """
    cdef Py_ssize_t H = src.shape[0], W = src.shape[1]
    if src.shape[2] != 3:
        raise ValueError(f"src must have 3 channels, got {src.shape[2]}")
    _check_same((H, W, 3), (dst.shape[0], dst.shape[1], dst.shape[2]), "dst")
    _check_rows(row0, row1, H)
    if row0 == row1:
        return
    with nogil:
        sonoptic_compensate_rows(&src[0, 0, 0], &dst[0, 0, 0], W, k_r, k_b, row0, row1)


def fuse_naive_u8(const uint8_t[:, :, ::1] i1, const uint8_t[:, :, ::1] i2,
                  const float[:, ::1] weight, uint8_t[:, :, ::1] dst, Py_ssize_t row0,
                  Py_ssize_t row1):
    """Rows ``[row0, row1)`` of ``round(clip(i2 + 255 (i1 / 255 - i2 / 255) weight))``.

    Per-pixel Eq. 5 of two (H, W, 3) uint8 inputs with weights ``weight`` and
    ``1 - weight``.
    """
    cdef Py_ssize_t H = i1.shape[0], W = i1.shape[1]
    if i1.shape[2] != 3:
        raise ValueError(f"i1 must have 3 channels, got {i1.shape[2]}")
    _check_same((H, W, 3), (i2.shape[0], i2.shape[1], i2.shape[2]), "i2")
    _check_same((H, W, 3), (dst.shape[0], dst.shape[1], dst.shape[2]), "dst")
    _check_same((H, W), (weight.shape[0], weight.shape[1]), "weight")
    _check_rows(row0, row1, H)
    if row0 == row1:
        return
    with nogil:
        sonoptic_fuse_naive_rows(&i1[0, 0, 0], &i2[0, 0, 0], &weight[0, 0], &dst[0, 0, 0], W,
                                 row0, row1)


def band_range_u8(const uint8_t[:, :, ::1] near, const uint8_t[:, :, ::1] far,
                  Py_ssize_t row0, Py_ssize_t row1):
    """Per-channel ``(min, max)`` of ``near - far`` (ints) over rows ``[row0, row1)``.

    Returns two tuples of three ints; an empty row range gives ``(255,) * 3`` and
    ``(-255,) * 3``.
    """
    cdef Py_ssize_t H = near.shape[0], W = near.shape[1]
    cdef int32_t lo[3]
    cdef int32_t hi[3]
    if near.shape[2] != 3:
        raise ValueError(f"near must have 3 channels, got {near.shape[2]}")
    _check_same((H, W, 3), (far.shape[0], far.shape[1], far.shape[2]), "far")
    _check_rows(row0, row1, H)
    lo[0] = lo[1] = lo[2] = 255
    hi[0] = hi[1] = hi[2] = -255
    if row0 < row1 and W > 0:
        with nogil:
            sonoptic_band_range_rows(&near[0, 0, 0], &far[0, 0, 0], W, row0, row1, lo, hi)
    return (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])


def detail_u8(const uint8_t[:, :, ::1] src, const uint8_t[:, :, ::1] near,
              const uint8_t[:, :, ::1] far, const float[::1] a, const float[::1] b,
              uint8_t[:, :, ::1] dst, Py_ssize_t row0, Py_ssize_t row1):
    """Rows ``[row0, row1)`` of ``round(clip(0.5 src + a_c (near - far) + b_c))``.

    The normalized unsharp mask ``(I + N{near - far}) / 2`` in 0-255 units, with the
    per-channel stretch ``N`` given as the gains ``a`` and offsets ``b`` (three float32
    each, already halved).
    """
    cdef Py_ssize_t H = src.shape[0], W = src.shape[1]
    if src.shape[2] != 3:
        raise ValueError(f"src must have 3 channels, got {src.shape[2]}")
    _check_same((H, W, 3), (near.shape[0], near.shape[1], near.shape[2]), "near")
    _check_same((H, W, 3), (far.shape[0], far.shape[1], far.shape[2]), "far")
    _check_same((H, W, 3), (dst.shape[0], dst.shape[1], dst.shape[2]), "dst")
    if a.shape[0] != 3 or b.shape[0] != 3:
        raise ValueError(f"a and b must hold 3 values, got {a.shape[0]} and {b.shape[0]}")
    _check_rows(row0, row1, H)
    if row0 == row1 or W == 0:
        return
    with nogil:
        sonoptic_detail_rows(&src[0, 0, 0], &near[0, 0, 0], &far[0, 0, 0], &a[0], &b[0],
                             &dst[0, 0, 0], W, row0, row1)
