"""Shared pytest fixtures.

Real data ships in the checkout's ``data/`` (licences and sources in its README), so a
fresh clone runs every test; tests that need it take the ``shared_data`` fixture.
Override the location with ``SONOPTIC_SHARED_DATA``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    """Location of the shared real-data folder (may not exist)."""
    env = os.environ.get("SONOPTIC_SHARED_DATA")
    return Path(env) if env else REPO / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of the sample data; skips only when ``SONOPTIC_SHARED_DATA`` names a missing folder."""
    d = shared_data_dir()
    if not d.is_dir():
        pytest.skip(f"real data not available: {d} does not exist (set SONOPTIC_SHARED_DATA)")
    return d
