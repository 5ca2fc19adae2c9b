"""One BLAS thread for the small dense products of the calibration's fits.

Their matrices are ~10-300 wide: BLAS threads only spin on them, and on a loaded machine
(a GUI, a recorder, other fits on the same cores) they make the fits several times slower
and their rounding, hence a capped solve's result, depend on the thread count.
"""

from __future__ import annotations

import functools
from contextlib import AbstractContextManager
from typing import Any

from threadpoolctl import ThreadpoolController

__all__ = ["one_blas_thread"]


@functools.cache
def _controller() -> ThreadpoolController:
    return ThreadpoolController()


def one_blas_thread() -> AbstractContextManager[Any]:
    """A context in which BLAS (NumPy's, SciPy's) runs on one thread."""
    return _controller().limit(limits=1, user_api="blas")
