"""The common interface of sonar file readers."""

from __future__ import annotations

import io
from abc import ABC, abstractmethod
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

from sonoptic.errors import SonarFormatError
from sonoptic.sonar.frame import SonarFrame

__all__ = ["BinaryFileSource", "SonarSource"]


class SonarSource(ABC):
    """A random-access sequence of :class:`SonarFrame` read from one file.

    Subclasses decode lazily: opening validates the container (headers, sizes) and
    ``source[i]`` decodes frame ``i``. Use as a context manager to close the file.

    Attributes
    ----------
    path : pathlib.Path
        The file being read.
    format : str
        Short format name (``"aris"``, ``"oculus"``, ``"ros2bag"``, ``"npz"``).
    """

    format: str = "unknown"

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @abstractmethod
    def __len__(self) -> int:
        """Number of frames."""

    @abstractmethod
    def _read(self, index: int) -> SonarFrame:
        """Decode frame ``index`` (already bounds-checked, non-negative)."""

    def __getitem__(self, index: int) -> SonarFrame:
        n = len(self)
        if not isinstance(index, int):
            raise TypeError(f"frame index must be an int, got {type(index).__name__}")
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"{self.path}: frame {index} out of range (file has {n} frames)")
        return self._read(index)

    def __iter__(self) -> Iterator[SonarFrame]:
        for i in range(len(self)):
            yield self._read(i)

    def info(self) -> dict[str, Any]:
        """Format, frame count and the geometry of the first frame, JSON-friendly."""
        out: dict[str, Any] = {"file": str(self.path), "format": self.format, "kind": "sonar",
                               "frames": len(self)}
        if len(self):
            out.update(self._read(0).summary())
        return out

    def close(self) -> None:  # noqa: B027 - optional hook, not abstract
        """Release the file (readers holding no handle do nothing)."""

    def __enter__(self) -> SonarSource:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class BinaryFileSource(SonarSource):
    """A :class:`SonarSource` reading one binary file through an open handle.

    Opens ``path`` for reading, then calls :meth:`_open` (subclasses parse and
    validate the container there); if that raises, the handle is closed before the
    error propagates. :meth:`close` releases the handle.
    """

    def __init__(self, path: str | Path) -> None:
        super().__init__(path)
        self._fh: io.BufferedReader | None = open(self.path, "rb")  # noqa: SIM115
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    @abstractmethod
    def _open(self) -> None:
        """Parse the container (headers, index) from ``self._fh``."""

    def _read_at(self, offset: int, size: int) -> bytes:
        """Exactly ``size`` bytes at ``offset``; a short read is a SonarFormatError."""
        if self._fh is None:
            raise ValueError(f"{self.path}: I/O on a closed {type(self).__name__}")
        self._fh.seek(offset)
        data = self._fh.read(size)
        if len(data) != size:
            raise SonarFormatError(self.path, f"expected {size} bytes, file ends after "
                                   f"{len(data)}", offset=offset)
        return data

    def close(self) -> None:
        """Close the file handle."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
