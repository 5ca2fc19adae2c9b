"""Exceptions of the acquisition subpackage (all are :class:`~sonoptic.errors.SonopticError`)."""

from __future__ import annotations

from sonoptic.errors import SonopticError

__all__ = ["AcquisitionError", "DeviceError", "RecorderError", "RigConfigError"]


class AcquisitionError(SonopticError, ValueError):
    """A live source, synchronizer or replay failed in a way the caller must know about."""


class RigConfigError(AcquisitionError):
    """A rig YAML file (or mapping) is invalid.

    Parameters
    ----------
    key : str
        Dotted key path of the offending value (``"sources[1].url"``).
    message : str
        What is wrong and what was expected.
    source : str, optional
        File the value came from.

    Examples
    --------
    >>> str(RigConfigError("sources[0].type", "unknown source type 'lidar'", source="rig.yaml"))
    "rig.yaml: sources[0].type: unknown source type 'lidar'"
    """

    def __init__(self, key: str, message: str, *, source: str | None = None) -> None:
        self.key = key
        self.reason = message
        self.source = source
        prefix = f"{source}: " if source else ""
        super().__init__(f"{prefix}{key}: {message}" if key else f"{prefix}{message}")


class DeviceError(AcquisitionError):
    """A device (light, tilt servo, servo controller) failed or refused a command.

    Parameters
    ----------
    device : str
        The device or port at fault (``"/dev/ttyACM0"``, ``"tilt_camera1"``).
    message : str
        What went wrong.
    """

    def __init__(self, device: str, message: str) -> None:
        self.device = device
        self.reason = message
        super().__init__(f"{device}: {message}")


class RecorderError(AcquisitionError):
    """Recording could not start or had to stop (unwritable path, full disk, ...)."""
