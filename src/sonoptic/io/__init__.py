"""Readers and writers.

Sonar: :func:`open_sonar` recognises a file by its content (and name) and returns a
lazy :class:`~sonoptic.io.base.SonarSource`:

========== ===================================================== ==================
format     what                                                  module
========== ===================================================== ==================
``aris``   Sound Metrics ARIS ``.aris`` recordings               :mod:`.aris`
``oculus`` Blueprint Subsea Oculus raw ping-message files        :mod:`.oculus`
``ros2bag``ROS 2 bags of ``marine_acoustic_msgs/ProjectedSonarImage`` (sqlite3, MCAP) :mod:`.rosbag`
``npz``    sonoptic's native NPZ                                 :mod:`.native`
========== ===================================================== ==================

Optical images and videos: :mod:`sonoptic.io.optical` (RGB arrays in, RGB arrays out).
"""

from __future__ import annotations

from pathlib import Path

from sonoptic.errors import SonarFormatError
from sonoptic.io.aris import ARIS_SIGNATURE
from sonoptic.io.base import SonarSource
from sonoptic.io.oculus import OCULUS_ID
from sonoptic.io.optical import IMAGE_EXTENSIONS

__all__ = ["IMAGE_EXTENSIONS", "VIDEO_EXTENSIONS", "SonarSource", "detect_format", "is_optical",
           "open_sonar"]

VIDEO_EXTENSIONS = frozenset({".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mjpeg", ".mjpg"})

_ARIS_MAGIC = ARIS_SIGNATURE.to_bytes(4, "little")
_OCULUS_MAGIC = OCULUS_ID.to_bytes(2, "little")


def is_optical(path: str | Path) -> bool:
    """True when ``path`` names an image or video file by its extension."""
    suffix = Path(path).suffix.lower()
    return suffix in IMAGE_EXTENSIONS or suffix in VIDEO_EXTENSIONS


def detect_format(path: str | Path) -> str:
    """Name the sonar format of ``path`` (``aris``, ``oculus``, ``ros2bag``, ``npz``).

    Raises
    ------
    SonarFormatError
        When the file is not one of them (the message says what was seen).
    FileNotFoundError
        When ``path`` does not exist.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file or directory")
    if p.is_dir():
        if (p / "metadata.yaml").exists() or any(p.glob("*.mcap")) or any(p.glob("*.db3")):
            return "ros2bag"
        raise SonarFormatError(p, "a directory that is not a ROS 2 bag (no metadata.yaml, "
                                  "*.mcap or *.db3)")
    suffix = p.suffix.lower()
    if suffix in (".mcap", ".db3"):
        return "ros2bag"
    with p.open("rb") as fh:
        head = fh.read(8)
    if head.startswith(b"PK"):
        return "npz"
    if head[:4] == _ARIS_MAGIC:
        return "aris"
    if head[:2] == _OCULUS_MAGIC:
        return "oculus"
    if suffix == ".aris":
        return "aris"  # let the ARIS reader name what is wrong with the header
    raise SonarFormatError(
        p, f"unrecognised sonar format (first bytes {head.hex()}); expected ARIS (.aris, "
           "signature 44 44 46 05), Oculus ping messages (53 4f), a ROS 2 bag or a sonoptic .npz",
        offset=0,
    )


def open_sonar(path: str | Path, **options: object) -> SonarSource:
    """Open a sonar recording of any supported format (see the module table).

    ``options`` go to the format's reader (e.g. ``topic=`` for bags).
    """
    fmt = detect_format(path)
    if fmt == "aris":
        from sonoptic.io.aris import ArisFile

        return ArisFile(path, **options)  # type: ignore[arg-type]
    if fmt == "oculus":
        from sonoptic.io.oculus import OculusFile

        return OculusFile(path, **options)  # type: ignore[arg-type]
    if fmt == "ros2bag":
        from sonoptic.io.rosbag import RosbagSonarFile

        return RosbagSonarFile(path, **options)  # type: ignore[arg-type]
    from sonoptic.io.native import NpzFile

    return NpzFile(path, **options)  # type: ignore[arg-type]
