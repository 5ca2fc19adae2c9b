"""One BLAS thread for the small dense products of the calibration's fits, and one
OpenCV thread for the footprint fit's filters.

Their matrices are ~10-300 wide: BLAS threads only spin on them, and on a loaded machine
(a GUI, a recorder, other fits on the same cores) they make the fits several times slower
and their rounding, hence a capped solve's result, depend on the thread count.

Both thread counts are settings of the whole process, not of a thread. The contexts here
are therefore shared: the first of overlapping contexts (several threads calibrating or
detecting at once) applies the setting and the last one to leave restores it, under a
lock. A save/restore per context would, with two overlapping, restore the original while
the other still runs and then leave the process at one thread for good. While any such
context is open, every BLAS (or OpenCV) call of the process runs on one thread.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager

from threadpoolctl import ThreadpoolController

__all__ = ["one_blas_thread", "one_cv2_thread"]


@functools.cache
def _controller() -> ThreadpoolController:
    return ThreadpoolController()


class _SharedSetting:
    """A process-wide setting held while any of its overlapping contexts is open:
    ``apply()`` sets it and returns the function that restores it."""

    def __init__(self, apply: Callable[[], Callable[[], None]]) -> None:
        self._apply = apply
        self._lock = threading.Lock()
        self._depth = 0
        self._restore: Callable[[], None] | None = None

    @contextmanager
    def __call__(self) -> Iterator[None]:
        with self._lock:
            if self._depth == 0:
                self._restore = self._apply()
            self._depth += 1
        try:
            yield
        finally:
            with self._lock:
                self._depth -= 1
                if self._depth == 0 and self._restore is not None:
                    restore, self._restore = self._restore, None
                    restore()


def _blas_one() -> Callable[[], None]:
    return _controller().limit(limits=1, user_api="blas").restore_original_limits


def _cv2_one() -> Callable[[], None]:
    import cv2

    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    return lambda: cv2.setNumThreads(n)


_BLAS = _SharedSetting(_blas_one)
_CV2 = _SharedSetting(_cv2_one)


def one_blas_thread() -> AbstractContextManager[None]:
    """A context in which BLAS (NumPy's, SciPy's) runs on one thread (shared by
    overlapping contexts, see the module notes)."""
    return _BLAS()


def one_cv2_thread() -> AbstractContextManager[None]:
    """A context in which OpenCV runs on one thread (``cv2.setNumThreads``, which must
    not be called from concurrent threads: shared by overlapping contexts under a lock,
    see the module notes)."""
    return _CV2()
