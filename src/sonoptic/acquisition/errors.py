"""Exceptions of the acquisition subpackage (all are :class:`~sonoptic.errors.SonopticError`)."""

from __future__ import annotations

from sonoptic.errors import ConfigKeyError, SonopticError

__all__ = ["AcquisitionError", "DeviceError", "RecorderError", "RigConfigError"]


class AcquisitionError(SonopticError, ValueError):
    """A live source, synchronizer or replay failed in a way the caller must know about."""


class RigConfigError(ConfigKeyError, AcquisitionError):
    """A rig YAML file (or mapping) is invalid: key path, message, source file.

    Examples
    --------
    >>> str(RigConfigError("sources[0].type", "unknown source type 'lidar'", source="rig.yaml"))
    "rig.yaml: sources[0].type: unknown source type 'lidar'"
    """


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
