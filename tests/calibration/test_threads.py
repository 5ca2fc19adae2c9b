"""The calibration's thread-count contexts."""

from __future__ import annotations

import threading

import cv2

from sonoptic.calibration._threads import one_cv2_thread


def test_one_cv2_thread_restores_the_setting_after_overlapping_contexts() -> None:
    """Two threads whose contexts overlap: OpenCV runs on one thread while either is open,
    and the process's own setting comes back when the last one leaves (a save/restore per
    context would leave it at 1 for good)."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()
        seen: dict[str, int] = {}

        def first() -> None:
            with one_cv2_thread():
                a_in.set()
                b_in.wait(5)
                seen["a"] = cv2.getNumThreads()
            a_out.set()

        def second() -> None:
            a_in.wait(5)
            with one_cv2_thread():
                b_in.set()
                a_out.wait(5)
                seen["b_after_a_left"] = cv2.getNumThreads()

        ta, tb = threading.Thread(target=first), threading.Thread(target=second)
        ta.start()
        tb.start()
        ta.join(10)
        tb.join(10)
        assert seen == {"a": 1, "b_after_a_left": 1}
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)


def test_one_cv2_thread_restores_on_an_exception() -> None:
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        try:
            with one_cv2_thread():
                assert cv2.getNumThreads() == 1
                raise RuntimeError("boom")
        except RuntimeError:
            pass
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)
