"""sonoptic's native sonar file format: a NumPy ``.npz`` archive of frames.

An archive written by :func:`write_npz` holds a sequence of
:class:`~sonoptic.sonar.frame.SonarFrame` and reads back bit-exactly (every intensity
dtype of :data:`~sonoptic.sonar.frame.SUPPORTED_DTYPES`, every float64 bearing and
range, the integer timestamp). It is a plain zip of ``.npy`` members, so it opens with
``numpy.load(path)`` alone; nothing in it needs pickle.

Format, version 1
-----------------
Common keys (``n`` is the number of frames):

==========================  =================  ==========================================
key                         dtype, shape       meaning
==========================  =================  ==========================================
``format``                  str, ()            ``"sonoptic-sonar-npz"``
``format_version``          int64, ()          ``1``
``n_frames``                int64, ()          ``n``
``layout``                  str, ()            ``"stack"`` or ``"frames"`` (below)
``timestamp_ns``            int64, (n,)        ping times, ns since the Unix epoch
``sound_speed_mps``         float64, (n,)      NaN where the frame has none
``frequency_hz``            float64, (n,)      NaN where the frame has none
``vertical_aperture_rad``   float64, (n,)      NaN where the frame has none
``metadata_json``           str, ()            JSON list of ``n`` objects
==========================  =================  ==========================================

``layout == "stack"`` (all frames have the same shape ``(R, B)`` and dtype):
``intensity`` (n, R, B), ``bearings_rad`` float64 (n, B), ``ranges_m`` float64 (n, R),
``beam_widths_rad`` float64 (n, B) with all-NaN rows for frames without beam widths.

``layout == "frames"`` (any mix of shapes and dtypes): for frame ``i``,
``intensity_{i}``, ``bearings_rad_{i}``, ``ranges_m_{i}`` and, only when the frame has
them, ``beam_widths_rad_{i}``.

Metadata goes through JSON: tuples come back as lists and NumPy scalars/arrays as
Python numbers/lists (``SonarFrame.equals`` does not compare metadata).
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from sonoptic.errors import FrameValidationError, SonarFormatError
from sonoptic.io.base import SonarSource
from sonoptic.sonar.frame import SonarFrame

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "NpzFile", "open_npz", "write_npz"]

#: Value of the ``format`` key.
FORMAT_NAME = "sonoptic-sonar-npz"
#: Value of the ``format_version`` key written by this version of sonoptic.
FORMAT_VERSION = 1

_SCALARS = ("sound_speed_mps", "frequency_hz", "vertical_aperture_rad")
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serializable")


def _opt(value: float | None) -> float:
    return np.nan if value is None else float(value)


def write_npz(
    path: str | os.PathLike[str],
    frames: Iterable[SonarFrame],
    *,
    layout: Literal["auto", "stack", "frames"] = "auto",
    compress: bool = False,
) -> Path:
    """Write sonar frames to a sonoptic ``.npz`` archive (format in the module notes).

    Parameters
    ----------
    path : str or path-like
        Destination file, written as given (no ``.npz`` is appended).
    frames : iterable of SonarFrame
        Frames in order; they may differ in shape, dtype and geometry.
    layout : {"auto", "stack", "frames"}, optional
        ``"stack"`` stores one 3-D intensity array (needs equal shapes and dtypes),
        ``"frames"`` one array per frame; ``"auto"`` stacks when it can.
    compress : bool, optional
        Deflate the members (``numpy.savez_compressed``). Smaller, slower.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    ValueError
        If ``layout`` is unknown, ``"stack"`` is asked for frames of different shape or
        dtype, a timestamp does not fit int64, or metadata is not JSON-serializable.
    TypeError
        If an item of ``frames`` is not a SonarFrame.
    """
    if layout not in ("auto", "stack", "frames"):
        raise ValueError(f"layout must be 'auto', 'stack' or 'frames', got {layout!r}")
    items = list(frames)
    for i, fr in enumerate(items):
        if not isinstance(fr, SonarFrame):
            raise TypeError(f"frames[{i}] must be a SonarFrame, got {type(fr).__name__}")
        if not _INT64_MIN <= fr.timestamp_ns <= _INT64_MAX:
            raise ValueError(f"frames[{i}].timestamp_ns {fr.timestamp_ns} does not fit int64")
    n = len(items)
    stackable = n > 0 and all(
        f.shape == items[0].shape and f.intensity.dtype == items[0].intensity.dtype
        for f in items
    )
    if layout == "stack" and not stackable:
        raise ValueError(
            "layout='stack' needs frames of one shape and dtype, got "
            f"{sorted({(f.shape, str(f.intensity.dtype)) for f in items})}"
            if n else "layout='stack' needs at least one frame"
        )
    chosen = "stack" if (layout == "stack" or (layout == "auto" and stackable)) else "frames"

    metas = []
    for i, fr in enumerate(items):
        try:
            json.dumps(fr.metadata, default=_json_default, allow_nan=True)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"frames[{i}].metadata is not JSON-serializable: {exc}") from None
        metas.append(fr.metadata)

    arrays: dict[str, NDArray[Any]] = {
        "format": np.array(FORMAT_NAME),
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "n_frames": np.array(n, dtype=np.int64),
        "layout": np.array(chosen),
        "timestamp_ns": np.array([f.timestamp_ns for f in items], dtype=np.int64),
        "metadata_json": np.array(json.dumps(metas, default=_json_default)),
    }
    for name in _SCALARS:
        arrays[name] = np.array([_opt(getattr(f, name)) for f in items], dtype=np.float64)
    if chosen == "stack":
        n_ranges, n_beams = items[0].shape
        arrays["intensity"] = np.stack([f.intensity for f in items])
        arrays["bearings_rad"] = np.stack([f.bearings_rad for f in items])
        arrays["ranges_m"] = np.stack([f.ranges_m for f in items])
        widths = np.full((n, n_beams), np.nan)
        for i, f in enumerate(items):
            if f.beam_widths_rad is not None:
                widths[i] = f.beam_widths_rad
        arrays["beam_widths_rad"] = widths
    else:
        for i, f in enumerate(items):
            arrays[f"intensity_{i}"] = f.intensity
            arrays[f"bearings_rad_{i}"] = f.bearings_rad
            arrays[f"ranges_m_{i}"] = f.ranges_m
            if f.beam_widths_rad is not None:
                arrays[f"beam_widths_rad_{i}"] = f.beam_widths_rad

    p = Path(path)
    save = np.savez_compressed if compress else np.savez
    with open(p, "wb") as fh:
        save(fh, **arrays)  # type: ignore[arg-type]
    return p


class NpzFile(SonarSource):
    """Lazy reader of a sonoptic ``.npz`` archive (see :func:`write_npz`).

    Opening checks the format name and version, the frame count and the per-frame
    keys; ``reader[i]`` loads frame ``i`` only (a ``"stack"`` archive loads its
    intensity stack once, on first access, and keeps it).

    Parameters
    ----------
    path : str or path-like
        The archive.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    SonarFormatError
        If the file is not a zip of ``.npy`` members, is not a sonoptic archive, has an
        unsupported version, or a key is missing or malformed (the error names the
        file and the key in ``field``). Frame data that fails
        :class:`~sonoptic.sonar.frame.SonarFrame` validation is reported the same way
        when the frame is read.
    """

    format = "npz"

    def __init__(self, path: str | os.PathLike[str]) -> None:
        super().__init__(Path(path))
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such file")
        try:
            npz = np.load(self.path, allow_pickle=False)
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
            if isinstance(exc, (FileNotFoundError, IsADirectoryError)):
                raise
            raise SonarFormatError(self.path, f"not a NumPy .npz archive ({exc})") from None
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise SonarFormatError(self.path, "is a single .npy array, not an .npz archive")
        self._npz = npz
        self._stack: NDArray[Any] | None = None
        try:
            self._validate()
        except BaseException:
            npz.close()
            raise

    # ------------------------------------------------------------------ helpers
    def _get(self, key: str) -> NDArray[Any]:
        if key not in self._npz.files:
            raise SonarFormatError(self.path, "missing key", field=key)
        try:
            return self._npz[key]
        except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
            raise SonarFormatError(self.path, f"cannot load member: {exc}", field=key) from None

    def _get_str(self, key: str) -> str:
        arr = self._get(key)
        if arr.shape != () or arr.dtype.kind != "U":
            raise SonarFormatError(
                self.path, f"expected a 0-d string, got dtype {arr.dtype} shape {arr.shape}",
                field=key)
        return str(arr[()])

    def _get_vector(self, key: str, kind: str, length: int) -> NDArray[Any]:
        arr = self._get(key)
        if arr.dtype.kind != kind or arr.shape != (length,):
            want = "int64" if kind == "i" else "float64"
            raise SonarFormatError(
                self.path,
                f"expected {want} of shape ({length},), got {arr.dtype} shape {arr.shape}",
                field=key)
        return arr

    def _validate(self) -> None:
        fmt = self._get_str("format")
        if fmt != FORMAT_NAME:
            raise SonarFormatError(self.path, f"expected {FORMAT_NAME!r}, got {fmt!r}",
                                   field="format")
        version = self._get("format_version")
        if version.shape != () or version.dtype.kind not in "iu":
            raise SonarFormatError(self.path, f"expected an integer, got {version!r}",
                                   field="format_version")
        if int(version) != FORMAT_VERSION:
            raise SonarFormatError(
                self.path, f"unsupported version {int(version)} (this sonoptic reads "
                f"{FORMAT_VERSION})", field="format_version")
        n_arr = self._get("n_frames")
        if n_arr.shape != () or n_arr.dtype.kind not in "iu" or int(n_arr) < 0:
            raise SonarFormatError(self.path, f"expected a non-negative integer, got {n_arr!r}",
                                   field="n_frames")
        n = int(n_arr)
        self._n = n
        self.layout = self._get_str("layout")
        if self.layout not in ("stack", "frames"):
            raise SonarFormatError(
                self.path, f"expected 'stack' or 'frames', got {self.layout!r}", field="layout")
        self._timestamps = self._get_vector("timestamp_ns", "i", n)
        self._scalars = {name: self._get_vector(name, "f", n) for name in _SCALARS}
        text = self._get_str("metadata_json")
        try:
            metas = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SonarFormatError(self.path, f"invalid JSON: {exc}",
                                   field="metadata_json") from None
        if not isinstance(metas, list) or len(metas) != n or not all(
                isinstance(m, dict) for m in metas):
            raise SonarFormatError(self.path, f"expected a JSON list of {n} objects",
                                   field="metadata_json")
        self._metas: list[dict[str, Any]] = metas
        names = set(self._npz.files)
        if self.layout == "stack":
            needed = ["intensity", "bearings_rad", "ranges_m", "beam_widths_rad"]
        else:
            needed = [f"{k}_{i}" for i in range(n) for k in ("intensity", "bearings_rad",
                                                             "ranges_m")]
        for key in needed:
            if key not in names:
                raise SonarFormatError(self.path, "missing key", field=key)
        if self.layout == "stack":
            self._stack_geometry = {k: self._get(k) for k in ("bearings_rad", "ranges_m",
                                                               "beam_widths_rad")}

    def _intensity_stack(self) -> NDArray[Any]:
        if self._stack is None:
            stack = self._get("intensity")
            if stack.ndim != 3 or stack.shape[0] != self._n:
                raise SonarFormatError(
                    self.path, f"expected shape ({self._n}, n_ranges, n_beams), got "
                    f"{stack.shape}", field="intensity")
            self._stack = stack
        return self._stack

    # ------------------------------------------------------------------ SonarSource
    def __len__(self) -> int:
        return self._n

    def _read(self, index: int) -> SonarFrame:
        i = index
        if self.layout == "stack":
            intensity = self._intensity_stack()[i]
            geo = self._stack_geometry
            parts = {k: (geo[k][i] if geo[k].ndim == 2 and geo[k].shape[0] == self._n
                         else None) for k in geo}
            for k, v in parts.items():
                if v is None:
                    raise SonarFormatError(
                        self.path, f"expected shape ({self._n}, ...), got {geo[k].shape}",
                        field=k)
            bearings, ranges = parts["bearings_rad"], parts["ranges_m"]
            widths_row = parts["beam_widths_rad"]
            assert widths_row is not None
            widths = None if np.all(np.isnan(widths_row)) else widths_row
            fields = {"intensity": "intensity", "bearings_rad": "bearings_rad",
                      "ranges_m": "ranges_m", "beam_widths_rad": "beam_widths_rad"}
        else:
            intensity = self._get(f"intensity_{i}")
            bearings = self._get(f"bearings_rad_{i}")
            ranges = self._get(f"ranges_m_{i}")
            wkey = f"beam_widths_rad_{i}"
            widths = self._get(wkey) if wkey in self._npz.files else None
            fields = {k: f"{k}_{i}" for k in ("intensity", "bearings_rad", "ranges_m",
                                              "beam_widths_rad")}
        for key, arr in (("bearings_rad", bearings), ("ranges_m", ranges),
                         ("beam_widths_rad", widths)):
            if arr is not None and arr.dtype != np.float64:
                raise SonarFormatError(self.path, f"frame {i}: expected float64, got "
                                       f"{arr.dtype}", field=fields[key])
        scal = {name: (None if np.isnan(v := float(self._scalars[name][i])) else v)
                for name in _SCALARS}
        try:
            return SonarFrame(
                intensity=np.array(intensity),
                bearings_rad=np.asarray(bearings),
                ranges_m=np.asarray(ranges),
                timestamp_ns=int(self._timestamps[i]),
                beam_widths_rad=widths,
                metadata=self._metas[i],
                **scal,
            )
        except FrameValidationError as exc:
            raise SonarFormatError(self.path, f"frame {i}: {exc}",
                                   field=fields.get(exc.field or "", exc.field)) from None

    def info(self) -> dict[str, Any]:
        out = super().info()
        out["layout"] = self.layout
        return out

    def close(self) -> None:
        """Close the archive."""
        self._npz.close()
        self._stack = None


def open_npz(path: str | os.PathLike[str]) -> NpzFile:
    """Open a sonoptic ``.npz`` archive; same as :class:`NpzFile` ``(path)``."""
    return NpzFile(path)
