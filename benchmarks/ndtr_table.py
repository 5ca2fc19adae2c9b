"""Print the coefficient tables of the band kernels' piecewise normal CDF.

    python benchmarks/ndtr_table.py > table.txt

``sonoptic.calibration._kernels`` evaluates the standard normal CDF ``Phi`` and the
lit-slope term ``g(z) = z Phi(z) + phi(z)`` (the frame band scans' columns) as
piecewise polynomials on ``z <= 0`` (``z > 0`` by ``Phi(z) = 1 - Phi(-z)``,
``g(z) = z + g(-z)``): :data:`N_INT` intervals :data:`WIDTH` wide from ``-9``, in each a
polynomial of degree :data:`DEGREE` in the interval's coordinate ``t`` in [-1, 1],
fitted by least squares with relative weights on 80 Chebyshev points against
``scipy.special.ndtr`` (three refinement steps on the residual). The kernel's C source
holds this script's output verbatim; ``tests/calibration/test_optical_kernels.py``
checks the result against ``scipy.special.ndtr``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr

WIDTH, DEGREE, Z_MIN = 0.125, 8, -9.0
N_INT = int(round(-Z_MIN / WIDTH))


def _lit(z: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(z * ndtr(z) + np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi))


def table(f: Callable[[NDArray[np.float64]], NDArray[np.float64]]) -> NDArray[np.float64]:
    """Per interval the ``DEGREE + 1`` power-basis coefficients of ``f`` in ``t``."""
    rows = []
    t = np.cos(np.pi * (np.arange(80) + 0.5) / 80)
    v = np.vander(t, DEGREE + 1, increasing=True)
    for i in range(N_INT):
        a = Z_MIN + WIDTH * i
        x = a + 0.5 * WIDTH * (1.0 + t)
        y = np.asarray(f(x))
        w = 1.0 / np.abs(y)
        c = np.linalg.lstsq(v * w[:, None], y * w, rcond=None)[0]
        for _ in range(3):
            c += np.linalg.lstsq(v * w[:, None], (y - v @ c) * w, rcond=None)[0]
        rows.append(c)
    return np.array(rows)


def main() -> None:
    for name, f in (("SONOPTIC_NDTR_TAB", ndtr), ("SONOPTIC_LIT_TAB", _lit)):
        tab = table(f)
        print(f"    static const double {name}[{tab.shape[0]}][{tab.shape[1]}] = {{")
        for r in tab:
            print("        {" + ", ".join(repr(float(v)) for v in r) + "},")
        print("    };")


if __name__ == "__main__":
    main()
