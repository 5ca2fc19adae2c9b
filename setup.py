"""Build of sonoptic's compiled modules (all other metadata is in pyproject.toml)."""

from Cython.Build import cythonize
from setuptools import Extension, setup

# no fused multiply-adds: the SIMD clones give the same results as the portable code
_FLAGS = ["-O3", "-ffp-contract=off"]
# errno and FP traps are never read: lets clamps, casts and sqrt vectorize (same values)
_OPTICAL_FLAGS = [*_FLAGS, "-fno-math-errno", "-fno-trapping-math"]

setup(
    ext_modules=cythonize(
        [
            Extension("sonoptic._kernels", ["src/sonoptic/_kernels.pyx"],
                      extra_compile_args=_FLAGS),
            Extension("sonoptic.optical._kernels", ["src/sonoptic/optical/_kernels.pyx"],
                      extra_compile_args=_OPTICAL_FLAGS),
            Extension("sonoptic.calibration._kernels",
                      ["src/sonoptic/calibration/_kernels.pyx"], extra_compile_args=_FLAGS),
        ],
        language_level=3,
    )
)
