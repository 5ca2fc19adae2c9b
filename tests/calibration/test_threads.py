"""The calibration's thread-count contexts."""

from __future__ import annotations

import threading
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Any

import cv2

from sonoptic.calibration._threads import _SharedSetting, one_cv2_thread


def _overlap(context: Callable[[], AbstractContextManager[Any]],
             read: Callable[[], Any]) -> dict[str, Any]:
    """Two threads whose contexts overlap: A enters, B enters, A leaves while B is still
    inside. ``read()`` in A while both are open, and in B after A has left."""
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()
    seen: dict[str, Any] = {}

    def first() -> None:
        with context():
            a_in.set()
            b_in.wait(5)
            seen["a"] = read()
        a_out.set()

    def second() -> None:
        a_in.wait(5)
        with context():
            b_in.set()
            a_out.wait(5)
            seen["b_after_a_left"] = read()

    ta, tb = threading.Thread(target=first), threading.Thread(target=second)
    ta.start()
    tb.start()
    ta.join(10)
    tb.join(10)
    return seen


def test_one_cv2_thread_restores_the_setting_after_overlapping_contexts() -> None:
    """OpenCV runs on one thread while either of two overlapping contexts is open, and
    the process's own setting comes back when the last one leaves (a save/restore per
    context would leave it at 1 for good)."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        assert _overlap(one_cv2_thread, cv2.getNumThreads) == {"a": 1, "b_after_a_left": 1}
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
    state = {"value": 2, "applied": 0, "restored": 0}

    def apply() -> Callable[[], None]:
        state["applied"] += 1
        old, state["value"] = state["value"], 1

        def restore() -> None:
            state["value"] = old
            state["restored"] += 1
        return restore

    shared = _SharedSetting(apply)
    assert _overlap(shared, lambda: state["value"]) == {"a": 1, "b_after_a_left": 1}
    assert state == {"value": 2, "applied": 1, "restored": 1}
