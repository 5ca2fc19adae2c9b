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


def test_a_shared_setting_is_applied_once_and_restored_by_the_last_context() -> None:
    """The mechanism both contexts use: with two overlapping contexts in two threads the
    setting is applied once, stays while either is open, and is restored once, when the
    last one leaves (the BLAS limit cannot be watched from a worker thread: OpenBLAS
    ignores a thread count set there)."""
    from sonoptic.calibration._threads import _SharedSetting

    state = {"value": 2, "applied": 0, "restored": 0}

    def apply():
        state["applied"] += 1
        old, state["value"] = state["value"], 1
        return lambda: (state.__setitem__("value", old),
                        state.__setitem__("restored", state["restored"] + 1))

    shared = _SharedSetting(apply)
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()
    seen: dict[str, int] = {}

    def first() -> None:
        with shared():
            a_in.set()
            b_in.wait(5)
        a_out.set()

    def second() -> None:
        a_in.wait(5)
        with shared():
            b_in.set()
            a_out.wait(5)
            seen["b_after_a_left"] = state["value"]

    ta, tb = threading.Thread(target=first), threading.Thread(target=second)
    ta.start()
    tb.start()
    ta.join(10)
    tb.join(10)
    assert seen == {"b_after_a_left": 1}
    assert state == {"value": 2, "applied": 1, "restored": 1}
