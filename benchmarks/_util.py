"""Tiny timing helpers shared by the benchmark scripts (no timed assertions anywhere)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any


def median_ms(fn: Callable[[], Any], *, repeat: int = 30, warmup: int = 3) -> float:
    """Median wall time of ``fn()`` in milliseconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def print_table(title: str, rows: list[tuple[str, float, str]]) -> None:
    """Print ``(name, median_ms, note)`` rows as an aligned table."""
    width = max([len(r[0]) for r in rows] + [10])
    print(f"\n## {title}")
    print(f"{'case':<{width}}  {'median ms':>10}  note")
    print(f"{'-' * width}  {'-' * 10}  ----")
    for name, ms, note in rows:
        print(f"{name:<{width}}  {ms:>10.2f}  {note}")
