"""Reading and writing optical images and videos.

Everything here returns and accepts **RGB** ``uint8`` arrays of shape ``(H, W, 3)``; the
conversion from and to OpenCV's BGR order happens inside this module and nowhere else.

Pixel conventions of :func:`read_image` (also used by the video reader and by the bag
image reader in :mod:`sonoptic.io.rosbag`):

* grey images are repeated into three equal channels;
* an alpha channel is dropped (not composited);
* 16-bit images are reduced to 8 bits by ``round(v / 257)``, which maps 0 -> 0,
  65535 -> 255 and ``257 * k -> k`` exactly (the inverse of the usual 8 -> 16 bit
  expansion ``v * 257``);
* floating-point images (32-bit TIFF, EXR) are taken to be in [0, 1]: values are
  clipped to that interval, multiplied by 255 and rounded;
* the EXIF orientation tag is **not** applied: pixels come as stored in the file, as
  Pillow and ``skimage.io`` return them.

Files are read and written through Python file objects and ``cv2.imdecode`` /
``cv2.imencode``, so paths with non-ASCII characters work on every platform.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.errors import OpticalFormatError

__all__ = [
    "IMAGE_EXTENSIONS",
    "VideoReader",
    "VideoWriter",
    "image_info",
    "iter_images",
    "read_image",
    "to_rgb8",
    "video_info",
    "write_image",
]

#: File name extensions (lower case, with dot) that :func:`iter_images` picks up in folders.
IMAGE_EXTENSIONS: frozenset[str] = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff",
                                              ".webp"})

_PathLike = str | os.PathLike[str]


# ---------------------------------------------------------------------------- pixels
def to_rgb8(image: NDArray[Any], *, channel_order: str = "bgr", source: str = "<memory>"
            ) -> NDArray[np.uint8]:
    """Convert a decoded image of any common layout to RGB ``uint8`` ``(H, W, 3)``.

    Parameters
    ----------
    image : ndarray, shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4)
        Decoded pixels, ``uint8``, ``uint16`` or floating point (see the module notes).
    channel_order : {"bgr", "rgb"}, optional
        Order of the colour channels of ``image`` (OpenCV decoders give ``"bgr"``).
    source : str, optional
        Name of the file or message the pixels came from, used in error messages.

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
        A new C-contiguous RGB array.

    Raises
    ------
    OpticalFormatError
        If the dtype or the number of channels is not supported.
    """
    if channel_order not in ("bgr", "rgb"):
        raise ValueError(f"channel_order must be 'bgr' or 'rgb', got {channel_order!r}")
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)):
        raise OpticalFormatError(
            f"{source}: unsupported image shape {arr.shape} (expected H x W grey, "
            "H x W x 3 colour or H x W x 4 with alpha)"
        )
    if arr.dtype == np.uint8:
        out8 = arr
    elif arr.dtype == np.uint16:
        # round(v / 257) with integers: (v + 128) // 257 is exact for 0..65535.
        out8 = ((arr.astype(np.uint32) + 128) // 257).astype(np.uint8)
    elif arr.dtype.kind == "f":
        out8 = np.rint(np.clip(np.nan_to_num(arr, nan=0.0), 0.0, 1.0) * 255.0).astype(np.uint8)
    else:
        raise OpticalFormatError(
            f"{source}: unsupported pixel dtype {arr.dtype} (expected uint8, uint16 or float)"
        )
    if out8.ndim == 2:
        return np.ascontiguousarray(np.repeat(out8[:, :, None], 3, axis=2))
    rgb = out8[:, :, :3]
    if channel_order == "bgr":
        rgb = rgb[:, :, ::-1]
    return np.ascontiguousarray(rgb)


def _check_rgb(rgb: NDArray[Any], name: str = "rgb") -> NDArray[np.uint8]:
    """Validate an image given to a writer and return it as RGB uint8 (H, W, 3)."""
    arr = np.asarray(rgb)
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name} must have shape (H, W, 3) or (H, W), got {arr.shape}")
    if arr.dtype == np.uint8:
        return arr
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite (found NaN or inf)")
        return np.rint(np.clip(arr, 0.0, 1.0) * 255.0).astype(np.uint8)
    raise ValueError(f"{name} must be uint8 or float in [0, 1], got dtype {arr.dtype}")


# ---------------------------------------------------------------------------- images
def _imdecode(path: Path) -> NDArray[Any]:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.is_dir():
        raise OpticalFormatError(f"{path}: is a directory, not an image file")
    data = np.fromfile(path, dtype=np.uint8)
    decoded = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if decoded is None:
        raise OpticalFormatError(
            f"{path}: OpenCV cannot decode this file as an image ({data.size} bytes)"
        )
    return decoded


def read_image(path: _PathLike) -> NDArray[np.uint8]:
    """Read an image file as an RGB ``uint8`` array.

    Parameters
    ----------
    path : str or path-like
        Any format OpenCV decodes (JPEG, PNG, BMP, TIFF, ...).

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
        RGB pixels; grey images are repeated into three channels, alpha is dropped and
        16-bit images are reduced by ``round(v / 257)`` (see the module notes).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    OpticalFormatError
        If OpenCV cannot decode the file (``cv2.imread`` would silently return
        ``None``) or its pixel format is unsupported.
    """
    p = Path(path)
    return to_rgb8(_imdecode(p), source=str(p))


def write_image(path: _PathLike, rgb: NDArray[Any], *, quality: int = 95) -> Path:
    """Write an RGB image; the format follows the file name extension.

    Parameters
    ----------
    path : str or path-like
        Destination; ``.jpg``/``.jpeg``, ``.png``, ``.bmp``, ``.tif``/``.tiff`` and the
        other extensions OpenCV encodes.
    rgb : ndarray, shape (H, W, 3) or (H, W)
        RGB ``uint8``, or float in [0, 1] (clipped, scaled by 255 and rounded).
    quality : int, optional
        JPEG/WebP quality 0-100 (ignored by lossless formats).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    ValueError
        If ``rgb`` has a bad shape or dtype, or ``quality`` is out of range.
    OpticalFormatError
        If OpenCV has no encoder for the extension.
    """
    p = Path(path)
    img = _check_rgb(rgb)
    if not 0 <= int(quality) <= 100:
        raise ValueError(f"quality must be in [0, 100], got {quality!r}")
    ext = p.suffix.lower()
    if not ext:
        raise OpticalFormatError(f"{p}: no file name extension to choose the image format from")
    params: list[int] = []
    if ext in (".jpg", ".jpeg"):
        params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    elif ext == ".webp":
        params = [cv2.IMWRITE_WEBP_QUALITY, int(quality)]
    try:
        ok, buf = cv2.imencode(ext, np.ascontiguousarray(img[:, :, ::-1]), params)
    except cv2.error as exc:
        raise OpticalFormatError(f"{p}: OpenCV cannot encode {ext!r} images: {exc}") from None
    if not ok:
        raise OpticalFormatError(f"{p}: OpenCV failed to encode the image as {ext!r}")
    with open(p, "wb") as fh:
        fh.write(buf.tobytes())
    return p


def image_info(path: _PathLike) -> dict[str, Any]:
    """Size and pixel format of an image file, JSON-friendly.

    Returns
    -------
    dict
        ``file``, ``kind`` (``"image"``), ``width``, ``height``, ``channels`` (as
        stored: 1, 3 or 4), ``dtype`` (as stored, e.g. ``"uint16"``), ``frames`` (1) and
        ``fps`` (``None``).

    Raises
    ------
    FileNotFoundError, OpticalFormatError
        As :func:`read_image`.
    """
    p = Path(path)
    img = _imdecode(p)
    return {
        "file": str(p),
        "kind": "image",
        "width": int(img.shape[1]),
        "height": int(img.shape[0]),
        "channels": 1 if img.ndim == 2 else int(img.shape[2]),
        "dtype": str(img.dtype),
        "frames": 1,
        "fps": None,
    }


def _natural_key(path: Path) -> tuple[Any, ...]:
    parts = re.split(r"(\d+)", path.name.lower())
    return tuple((0, int(s)) if s.isdigit() else (1, s) for s in parts if s)


def iter_images(paths: _PathLike | Iterable[_PathLike], *, recursive: bool = False
                ) -> Iterator[Path]:
    """Expand files and folders into a sequence of image file paths.

    Parameters
    ----------
    paths : path or iterable of paths
        Files are yielded as given (whatever their extension), in the given order.
        A folder is replaced by the image files it contains (extensions
        :data:`IMAGE_EXTENSIONS`, case-insensitive), sorted in natural order
        (``img2.png`` before ``img10.png``; ties broken by the exact name).
    recursive : bool, optional
        Also descend into sub-folders (each folder's files, then its sub-folders, all in
        natural order).

    Yields
    ------
    pathlib.Path

    Raises
    ------
    FileNotFoundError
        If a given path does not exist.
    """
    items: Iterable[_PathLike]
    if isinstance(paths, (str, os.PathLike)):
        items = [paths]
    else:
        items = paths
    for item in items:
        p = Path(item)
        if p.is_dir():
            yield from _expand_dir(p, recursive)
        elif p.exists():
            yield p
        else:
            raise FileNotFoundError(f"{p}: no such file or directory")


def _expand_dir(folder: Path, recursive: bool) -> Iterator[Path]:
    entries = sorted(folder.iterdir(), key=lambda q: (_natural_key(q), q.name))
    for q in entries:
        if q.is_file() and q.suffix.lower() in IMAGE_EXTENSIONS:
            yield q
    if recursive:
        for q in entries:
            if q.is_dir():
                yield from _expand_dir(q, recursive)


# ---------------------------------------------------------------------------- video
def _fourcc_text(code: float) -> str | None:
    value = int(code)
    if value <= 0:
        return None
    text = "".join(chr((value >> (8 * i)) & 0xFF) for i in range(4))
    return text if text.isprintable() else None


class VideoReader:
    """Read a video file frame by frame as RGB ``uint8`` arrays.

    Parameters
    ----------
    path : str or path-like
        Any container/codec the installed OpenCV (FFmpeg backend) decodes.

    Attributes
    ----------
    path : pathlib.Path
    fps : float or None
        Frame rate from the container (``None`` when it does not say).
    width, height : int
        Frame size in pixels.

    Notes
    -----
    ``len(reader)`` is the frame count stored in the container
    (``CAP_PROP_FRAME_COUNT``), which some containers only estimate; iteration yields
    the frames actually decoded. Every ``iter()`` starts again from the first frame.

    Examples
    --------
    >>> with VideoReader("dive.mp4") as video:  # doctest: +SKIP
    ...     for rgb in video:
    ...         ...

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    OpticalFormatError
        If OpenCV cannot open the file as a video.
    """

    def __init__(self, path: _PathLike) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such file")
        if self.path.is_dir():
            raise OpticalFormatError(f"{self.path}: is a directory, not a video file")
        self._cap: Any = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            self._cap.release()
            raise OpticalFormatError(f"{self.path}: OpenCV cannot open this file as a video")
        self.width = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(self._cap.get(cv2.CAP_PROP_FPS))
        self.fps: float | None = fps if np.isfinite(fps) and fps > 0 else None
        n = self._cap.get(cv2.CAP_PROP_FRAME_COUNT)
        self._count = int(n) if np.isfinite(n) and n > 0 else 0
        self._fourcc = _fourcc_text(self._cap.get(cv2.CAP_PROP_FOURCC))
        if self.width <= 0 or self.height <= 0:
            self._cap.release()
            raise OpticalFormatError(f"{self.path}: video has no frames of known size")
        self._position = 0

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels (OpenCV order)."""
        return (self.width, self.height)

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[NDArray[np.uint8]]:
        if self._cap is None:
            raise ValueError(f"{self.path}: video reader is closed")
        if self._position != 0:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            self._position = 0
        while True:
            ok, bgr = self._cap.read()
            if not ok or bgr is None:
                return
            self._position += 1
            yield to_rgb8(bgr, source=str(self.path))

    def info(self) -> dict[str, Any]:
        """``file``, ``kind`` (``"video"``), ``width``, ``height``, ``frames``, ``fps``,
        ``fourcc`` and ``duration_s`` (``None`` when the frame rate is unknown)."""
        return {
            "file": str(self.path),
            "kind": "video",
            "width": self.width,
            "height": self.height,
            "frames": self._count,
            "fps": self.fps,
            "fourcc": self._fourcc,
            "duration_s": (self._count / self.fps) if self.fps else None,
        }

    def close(self) -> None:
        """Release the file."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def video_info(path: _PathLike) -> dict[str, Any]:
    """Size, frame count and frame rate of a video file (see :meth:`VideoReader.info`)."""
    with VideoReader(path) as video:
        return video.info()


_DEFAULT_FOURCC = {".avi": "MJPG", ".mp4": "mp4v", ".m4v": "mp4v", ".mov": "mp4v",
                   ".mkv": "MJPG", ".mjpeg": "MJPG", ".mjpg": "MJPG"}


class VideoWriter:
    """Write RGB ``uint8`` frames to a video file.

    Parameters
    ----------
    path : str or path-like
        Destination; the container follows the extension.
    fps : float
        Frame rate stored in the container.
    size : (int, int), optional
        ``(width, height)``. Taken from the first frame when omitted.
    fourcc : str, optional
        Four-character codec code. Defaults by extension: ``.avi``/``.mkv`` ``"MJPG"``,
        ``.mp4``/``.m4v``/``.mov`` ``"mp4v"``. ``"FFV1"`` (``.avi``/``.mkv``) is
        lossless: frames read back bit-exactly with the FFmpeg backend.

    Raises
    ------
    ValueError
        If ``fps`` or ``size`` is invalid, or a frame does not match ``size``.
    OpticalFormatError
        If OpenCV cannot open a writer for this extension and codec.
    """

    def __init__(self, path: _PathLike, *, fps: float, size: tuple[int, int] | None = None,
                 fourcc: str | None = None) -> None:
        self.path = Path(path)
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        self.fps = float(fps)
        ext = self.path.suffix.lower()
        if fourcc is None:
            if ext not in _DEFAULT_FOURCC:
                raise OpticalFormatError(
                    f"{self.path}: no default codec for extension {ext!r}; pass fourcc= "
                    f"(known extensions: {sorted(_DEFAULT_FOURCC)})"
                )
            fourcc = _DEFAULT_FOURCC[ext]
        if len(fourcc) != 4:
            raise ValueError(f"fourcc must have 4 characters, got {fourcc!r}")
        self.fourcc = fourcc
        self.size: tuple[int, int] | None = None
        self._writer: Any = None
        self._closed = False
        self.frames_written = 0
        if size is not None:
            self._open(size)

    def _open(self, size: tuple[int, int]) -> None:
        w, h = (int(size[0]), int(size[1]))
        if w < 1 or h < 1:
            raise ValueError(f"size must be (width, height) with positive values, got {size!r}")
        code = sum(ord(c) << (8 * i) for i, c in enumerate(self.fourcc))  # = VideoWriter_fourcc
        writer = cv2.VideoWriter(str(self.path), code, self.fps, (w, h))
        if not writer.isOpened():
            writer.release()
            raise OpticalFormatError(
                f"{self.path}: OpenCV cannot write codec {self.fourcc!r} into "
                f"{self.path.suffix!r} files"
            )
        self._writer = writer
        self.size = (w, h)

    def write(self, rgb: NDArray[Any]) -> None:
        """Append one frame (RGB ``uint8`` ``(H, W, 3)``, grey, or float in [0, 1])."""
        if self._closed:
            raise ValueError(f"{self.path}: video writer is closed")
        img = _check_rgb(rgb)
        if self._writer is None:
            self._open((img.shape[1], img.shape[0]))
        assert self.size is not None
        if (img.shape[1], img.shape[0]) != self.size:
            raise ValueError(
                f"frame size {img.shape[1]}x{img.shape[0]} differs from the video size "
                f"{self.size[0]}x{self.size[1]} (frame shape {img.shape})"
            )
        self._writer.write(np.ascontiguousarray(img[:, :, ::-1]))
        self.frames_written += 1

    def close(self) -> None:
        """Finish the file."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        self._closed = True

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
