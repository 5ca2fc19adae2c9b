"""Where the real sample data lives.

A source checkout carries the small licensed samples in ``data/`` at its top (real
underwater photos with paired references, ARIS and Oculus recordings; sources and
licences in ``data/README.md``). ``$SONOPTIC_SHARED_DATA`` points elsewhere; an
installed package without a checkout falls back to ``../shared/data`` of the working
directory.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CHECKOUT_DATA", "sample_data_dir"]

#: ``data/`` of the source checkout this package was imported from (may not exist).
CHECKOUT_DATA: Path = Path(__file__).resolve().parents[2] / "data"


def sample_data_dir() -> Path:
    """The sample-data folder: ``$SONOPTIC_SHARED_DATA``, else the checkout's ``data/``,
    else ``../shared/data`` relative to the working directory (which may not exist)."""
    env = os.environ.get("SONOPTIC_SHARED_DATA")
    if env:
        return Path(env)
    if (CHECKOUT_DATA / "sonar").is_dir():
        return CHECKOUT_DATA
    return Path.cwd().parent / "shared" / "data"
