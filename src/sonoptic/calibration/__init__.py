"""Camera–sonar calibration against the RGB phantom (article §2.3).

:mod:`~sonoptic.calibration.model` holds the rig calibration that fusion consumes,
:mod:`~sonoptic.calibration.io` its files (rig YAML, ROS ``camera_info``, OpenCV YAML) and
:mod:`~sonoptic.calibration.truth` the exact calibration of a simulated dataset.
"""

from sonoptic.calibration.io import (
    load_camera_info,
    load_intrinsics,
    load_opencv_yaml,
    load_rig_calibration,
    save_camera_info,
    save_opencv_yaml,
    save_rig_calibration,
)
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
from sonoptic.calibration.truth import rig_calibration_from_truth, rig_name_for

__all__ = [
    "CAMERA_FROM_BODY",
    "CalibrationError",
    "CameraCalibration",
    "CameraIntrinsics",
    "Extrinsics",
    "RigCalibration",
    "SonarCalibration",
    "euler_to_matrix",
    "load_camera_info",
    "load_intrinsics",
    "load_opencv_yaml",
    "load_rig_calibration",
    "matrix_to_euler",
    "rig_calibration_from_truth",
    "rig_name_for",
    "save_camera_info",
    "save_opencv_yaml",
    "save_rig_calibration",
]
