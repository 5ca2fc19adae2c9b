"""Shared pytest fixtures.

Real data lives in ``../shared/data`` next to the clone (present in CI, absent in a
user's clone): tests that need it take the ``shared_data`` fixture and are skipped with
a clear reason when it is missing. Override the location with ``SONOPTIC_SHARED_DATA``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    """Location of the shared real-data folder (may not exist)."""
    env = os.environ.get("SONOPTIC_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ``../shared/data``; skips the test when it is absent."""
    d = shared_data_dir()
    if not d.is_dir():
        pytest.skip(f"real data not available: {d} does not exist (set SONOPTIC_SHARED_DATA)")
    return d
