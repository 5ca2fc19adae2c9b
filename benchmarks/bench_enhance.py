"""Benchmarks of optical and sonar enhancement (medians; no assertions).

Targets from the issues: full optical ``enhance()`` (default preset) on a 1920x1080
uint8 image <= 50 ms, the ``article`` preset as fast as before; sonar enhancement of
768x1500 <= 5 ms; peak memory of one
3840x2160 frame <= 1 GiB (measured in a fresh subprocess: growth of the peak RSS, VmHWM
reset just before the call because a fork inherits its parent's, and the
numpy/OpenCV output allocations seen by tracemalloc).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from _util import median_ms, print_table  # noqa: E402
from sonoptic.optical import EnhanceParams, enhance  # noqa: E402
from sonoptic.optical._image import as_float_rgb, luma_u8  # noqa: E402
from sonoptic.optical.color import _balance_lut_u8, _compensate_u8, _stretch_lut  # noqa: E402
from sonoptic.optical.contrast import (  # noqa: E402
    _clahe_u8,
    _gamma_lut,
    _normalized_unsharp_u8,
    _unsharp_u8,
)
from sonoptic.optical.fusion import (  # noqa: E402
    _fuse_two_multiscale_u8,
    _fuse_two_naive_u8,
    _normalized_weight_u8,
    _saliency_weight,
)
from sonoptic.optical.pipeline import _output_limits, _output_tails  # noqa: E402
from sonoptic.sonar.enhance import enhance_sonar  # noqa: E402

_PEAK_SCRIPT = r"""
import json, sys, tracemalloc
import cv2
import numpy as np
from sonoptic.optical import enhance

def status(key):
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024  # kB -> MiB

img = np.empty((2160, 3840, 3), np.uint8)
cv2.randu(img, 0, 256)  # no temporaries, so the RSS baseline is just the image
enhance(img[:64, :64].copy())  # import-time and first-call allocations
base = status("VmRSS")
# reset the peak-RSS mark (Linux); a fork inherits the parent's, so it must be cleared
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")
tracemalloc.start()
out = enhance(img)
_, peak = tracemalloc.get_traced_memory()
tracemalloc.stop()
hwm = status("VmHWM")
print(json.dumps({"rss_growth_mib": hwm - base, "rss_max_mib": hwm,
                  "tracemalloc_peak_mib": peak / 2**20}))
"""


def _test_image(w: int, h: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    small = rng.integers(0, 256, (h // 8 + 1, w // 8 + 1, 3), dtype=np.uint8)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    noise = rng.integers(-8, 9, img.shape)
    img = np.clip(img.astype(int) * np.array([0.3, 0.9, 0.7]) + noise, 0, 255)
    return img.astype(np.uint8)


def optical_rows(w: int, h: int) -> list[tuple[str, float, str]]:
    """enhance() under both presets and each step of their uint8 paths."""
    img = _test_image(w, h)
    art = EnhanceParams.preset("article")
    p = EnhanceParams()
    x = as_float_rgb(img)
    tag = f"{w}x{h}"
    # article steps
    wa = _compensate_u8(img, art.alpha, art.beta).copy()
    a1 = _clahe_u8(wa, art.clahe_clip_limit, art.clahe_tile_grid).copy()
    a2 = _unsharp_u8(wa, art.unsharp_gamma, art.unsharp_sigma).copy()
    ay1, ay2 = luma_u8(a1, "b.y1").copy(), luma_u8(a2, "b.y2").copy()
    aw = _normalized_weight_u8(a1, ay1, a2, ay2, art.weight_regularization).copy()
    # default steps
    wd = _compensate_u8(img, p.alpha, p.beta).copy()
    lut = _balance_lut_u8(wd, p.stretch_percent, p.gray_world, p.gray_world_max_gain,
                          p.gray_world_strength, p.stretch_max_gain, p.stretch_no_inversion,
                          p.gray_world_contrast_percent if p.gray_world_auto else None)
    assert lut is not None
    wb = cv2.LUT(wd, lut.reshape(256, 1, 3))
    d1 = cv2.LUT(wd, _gamma_lut(p.contrast_gamma)[lut].reshape(256, 1, 3))
    d2 = _normalized_unsharp_u8(wb, p.unsharp_sigma, p.denoise_sigma, p.detail_normalization)
    dy1, dy2 = luma_u8(d1, "b.y1").copy(), luma_u8(d2, "b.y2").copy()
    dw = _normalized_weight_u8(d1, dy1, d2, dy2, p.weight_regularization).copy()
    fused = _fuse_two_multiscale_u8(d1, d2, dw, p.pyramid_levels)
    fused_y = luma_u8(fused, "b.o").copy()
    tailed = fused.copy()  # the tails step is in place; re-running it on its output is
    # the same work (the same ~4 % of pixels are read and written)
    rows = [
        (f"enhance() default {tag} uint8", median_ms(lambda: enhance(img)),
         "target <= 50 ms at 1920x1080"),
        (f"enhance() article {tag} uint8", median_ms(lambda: enhance(img, preset="article")),
         "as fast as before (~35-40 ms)"),
        (f"enhance() article naive {tag} uint8",
         median_ms(lambda: enhance(img, preset="article", fusion="naive")), ""),
        (f"enhance() default +saliency {tag} uint8",
         median_ms(lambda: enhance(img, saliency=True)), ""),
        (f"enhance() default {tag} float32", median_ms(lambda: enhance(x)),
         "float path (no 8-bit intermediates)"),
        (f"  default: compensate Eq.2 {tag}",
         median_ms(lambda: _compensate_u8(img, p.alpha, p.beta)), "alpha 1, no blue"),
        (f"  default: stretch+gray world table {tag}",
         median_ms(lambda: _balance_lut_u8(
             wd, p.stretch_percent, p.gray_world, p.gray_world_max_gain,
             p.gray_world_strength, p.stretch_max_gain, p.stretch_no_inversion,
             p.gray_world_contrast_percent if p.gray_world_auto else None)),
         "3 histograms; no-inversion cap, gray world 1 - contrast"),
        (f"  default: 2 lookups (balanced, gamma) {tag}",
         median_ms(lambda: (cv2.LUT(wd, lut.reshape(256, 1, 3)),
                            cv2.LUT(wd, lut.reshape(256, 1, 3)))), ""),
        (f"  default: normalized detail input {tag}",
         median_ms(lambda: _normalized_unsharp_u8(wb, p.unsharp_sigma, p.denoise_sigma,
                                                  p.detail_normalization)),
         "blur 1 px, blur 5 px at half res, 2 compiled passes"),
        (f"  default: weights {tag}",
         median_ms(lambda: _normalized_weight_u8(d1, dy1, d2, dy2, p.weight_regularization)),
         "one compiled pass"),
        (f"  default: pyramid fusion {tag}",
         median_ms(lambda: _fuse_two_multiscale_u8(d1, d2, dw, p.pyramid_levels)),
         f"{p.pyramid_levels} levels"),
        (f"  default: output stretch {tag}",
         median_ms(lambda: cv2.LUT(fused, _stretch_lut(*_output_limits(
             luma_u8(fused, "b.o"), p.output_stretch_percent)))), "luma histogram + lookup"),
        (f"  default: output tails {tag}",
         median_ms(lambda: _output_tails(tailed, fused_y, p.output_tail_percent)),
         "histogram; reads and writes the ~2 % of pixels in the tails"),
        (f"  article: compensate Eq.2-3 {tag}",
         median_ms(lambda: _compensate_u8(img, art.alpha, art.beta)), "uint8"),
        (f"  article: CLAHE luma {tag}",
         median_ms(lambda: _clahe_u8(wa, art.clahe_clip_limit, art.clahe_tile_grid)),
         "compiled, 2 threads"),
        (f"  article: unsharp Eq.4 {tag}",
         median_ms(lambda: _unsharp_u8(wa, art.unsharp_gamma, art.unsharp_sigma)),
         "float blur of uint8, uint8 out; 2 threads"),
        (f"  article: weights {tag}",
         median_ms(lambda: _normalized_weight_u8(a1, ay1, a2, ay2, art.weight_regularization)),
         "one compiled pass, 2 threads"),
        (f"  article: pyramid fusion {tag}",
         median_ms(lambda: _fuse_two_multiscale_u8(a1, a2, aw, art.pyramid_levels)),
         f"{art.pyramid_levels} levels, uint8 out"),
        (f"  saliency weight x1 {tag}", median_ms(lambda: _saliency_weight(x)), "option"),
        (f"  naive fusion {tag}", median_ms(lambda: _fuse_two_naive_u8(a1, a2, aw)), ""),
    ]
    return rows


def sonar_rows() -> list[tuple[str, float, str]]:
    rng = np.random.default_rng(1)
    polar = rng.integers(0, 256, (1500, 768), dtype=np.uint8)
    polar16 = rng.integers(0, 65536, (1500, 768), dtype=np.uint16)
    polarf = rng.random((1500, 768), dtype=np.float32)
    fan = rng.integers(0, 256, (1000, 1800, 3), dtype=np.uint8)
    return [
        ("sonar 1500x768 uint8 default", median_ms(lambda: enhance_sonar(polar)),
         "median 5, box 7x3, LUT; target <= 5 ms"),
        ("sonar 1500x768 uint8 article", median_ms(lambda: enhance_sonar(polar,
                                                                        preset="article")),
         "Eq. 6: median 5 + LUT"),
        ("sonar 1500x768 uint16", median_ms(lambda: enhance_sonar(polar16)), ""),
        ("sonar 1500x768 float32", median_ms(lambda: enhance_sonar(polarf)), ""),
        ("sonar fan 1800x1000x3 uint8", median_ms(lambda: enhance_sonar(fan)), ""),
    ]


def peak_memory() -> dict[str, float]:
    res = subprocess.run([sys.executable, "-c", _PEAK_SCRIPT], capture_output=True, text=True,
                         check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


if __name__ == "__main__":
    with open("/proc/loadavg") as fh:
        load = fh.read().split()[:3]
    print(f"OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads, load average {load}")
    print_table("optical enhancement (1920x1080)", optical_rows(1920, 1080))
    big = _test_image(3840, 2160)
    sxga = _test_image(1280, 1024)
    print_table("optical enhancement (other sizes)", [
        ("enhance() 1280x1024", median_ms(lambda: enhance(sxga), repeat=10),
         "~800 ms in a public Python version of the method"),
        ("enhance() 3840x2160", median_ms(lambda: enhance(big), repeat=5, warmup=1), ""),
    ])
    print_table("sonar enhancement", sonar_rows())
    mem = peak_memory()
    print(f"\npeak memory, enhance() of one 3840x2160 uint8 frame: "
          f"max-RSS growth {mem['rss_growth_mib']:.0f} MiB (process max RSS "
          f"{mem['rss_max_mib']:.0f} MiB), tracemalloc peak "
          f"{mem['tracemalloc_peak_mib']:.0f} MiB (target <= 1024 MiB)")
