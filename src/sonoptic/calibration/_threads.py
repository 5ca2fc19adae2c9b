"""One BLAS thread for the small dense products of the calibration's fits, and one
OpenCV thread for the footprint fit's filters.

Their matrices are ~10-300 wide: BLAS threads only spin on them, and on a loaded machine
(a GUI, a recorder, other fits on the same cores) they make the fits several times slower
and their rounding, hence a capped solve's result, depend on the thread count.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from typing import Any

from threadpoolctl import ThreadpoolController

__all__ = ["one_blas_thread", "one_cv2_thread"]


@functools.cache
def _controller() -> ThreadpoolController:
    return ThreadpoolController()


def one_blas_thread() -> AbstractContextManager[Any]:
    """A context in which BLAS (NumPy's, SciPy's) runs on one thread."""
    return _controller().limit(limits=1, user_api="blas")


_CV2_LOCK = threading.Lock()
_cv2_depth = 0
_cv2_saved = 1


@contextmanager
def one_cv2_thread() -> Iterator[None]:
    """A context in which OpenCV runs on one thread.

    OpenCV's thread count is one setting for the whole process (``cv2.setNumThreads``,
    which must not be called from concurrent threads): the first context to enter saves
    it and sets 1, the last one to leave restores it, under a lock, so overlapping
    contexts in several threads neither leak the setting nor leave the process at one
    thread. While any such context is open, *every* OpenCV call of the process runs on
    one thread.
    """
    import cv2

    global _cv2_depth, _cv2_saved
    with _CV2_LOCK:
        if _cv2_depth == 0:
            _cv2_saved = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _cv2_depth += 1
    try:
        yield
    finally:
        with _CV2_LOCK:
            _cv2_depth -= 1
            if _cv2_depth == 0:
                cv2.setNumThreads(_cv2_saved)
