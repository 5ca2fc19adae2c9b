"""Camera–sonar calibration against the RGB phantom (article §2.3).

:mod:`~sonoptic.calibration.model` holds the rig calibration that fusion consumes.
"""

from sonoptic.calibration.model import (
    CAMERA_FROM_BODY,
    CalibrationError,
    CameraCalibration,
    CameraIntrinsics,
    Extrinsics,
    RigCalibration,
    SonarCalibration,
    euler_to_matrix,
    matrix_to_euler,
)

__all__ = [
    "CAMERA_FROM_BODY",
    "CalibrationError",
    "CameraCalibration",
    "CameraIntrinsics",
    "Extrinsics",
    "RigCalibration",
    "SonarCalibration",
    "euler_to_matrix",
    "matrix_to_euler",
]
