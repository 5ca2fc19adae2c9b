"""Domain exception classes shared by all sonoptic subpackages."""

from __future__ import annotations

from os import PathLike

__all__ = [
    "ConfigKeyError",
    "FrameValidationError",
    "OpticalFormatError",
    "SonarFormatError",
    "SonopticError",
    "SonopticWarning",
    "TruncatedFileWarning",
    "with_source",
]


class SonopticError(Exception):
    """Base class of every error sonoptic raises on purpose."""


class FrameValidationError(SonopticError, ValueError):
    """A :class:`~sonoptic.sonar.frame.SonarFrame` was given inconsistent data.

    ``field`` names the frame field at fault (``"intensity"``, ``"bearings_rad"``, ...),
    so readers can map it to their own format's field.
    """

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class SonarFormatError(SonopticError, ValueError):
    """A sonar file or message could not be decoded.

    Parameters
    ----------
    path : str or path-like or None
        File being read (``None`` for in-memory data).
    message : str
        What was wrong and what was expected.
    offset : int, optional
        Byte offset in the file where the problem was found.
    field : str, optional
        Name of the header field or message field at fault.

    Examples
    --------
    >>> str(SonarFormatError("a.aris", "expected signature 0x05464444, got 0x0", offset=0,
    ...                      field="Version"))
    'a.aris: byte 0: field Version: expected signature 0x05464444, got 0x0'
    """

    def __init__(
        self,
        path: str | PathLike[str] | None,
        message: str,
        *,
        offset: int | None = None,
        field: str | None = None,
    ) -> None:
        self.path = None if path is None else str(path)
        self.offset = offset
        self.field = field
        self.reason = message
        parts = [self.path if self.path is not None else "<memory>"]
        if offset is not None:
            parts.append(f"byte {offset}")
        if field is not None:
            parts.append(f"field {field}")
        parts.append(message)
        super().__init__(": ".join(parts))


class OpticalFormatError(SonopticError, ValueError):
    """An optical image or video could not be read or written."""


class ConfigKeyError(SonopticError, ValueError):
    """A value or key of a configuration file (scene, rig, ...) is invalid.

    Parameters
    ----------
    key : str
        Dotted key path of the offending value (``"rig.cameras[1].tilt_deg"``).
    message : str
        What is wrong and what was expected.
    source : str, optional
        File the value came from.
    """

    def __init__(self, key: str, message: str, *, source: str | None = None) -> None:
        self.key = key
        self.reason = message
        self.source = source
        prefix = f"{source}: " if source else ""
        super().__init__(f"{prefix}{key}: {message}" if key else f"{prefix}{message}")


def with_source(source: object, exc: BaseException) -> str:
    """``exc``'s message prefixed with ``source`` (a file, or file and frame) unless it
    already names it."""
    text = str(exc)
    return text if str(source) in text else f"{source}: {text}"


class SonopticWarning(UserWarning):
    """Base class of sonoptic's warnings."""


class TruncatedFileWarning(SonopticWarning):
    """A recording ends part-way through a frame or message; the complete ones are kept."""
