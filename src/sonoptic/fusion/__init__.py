"""Optical-sonar fusion (article §3): camera colour on the sonar fan, sonar range on the
camera view, coloured 3-D points, and the IoU of Eq. 12.

* :mod:`~sonoptic.fusion.geometry`: elevation arcs, scene planes, camera projection.
* :mod:`~sonoptic.fusion.maps`: cached optical -> sonar maps and the per-frame blend.
* :mod:`~sonoptic.fusion.stereo`: stereo depth of the two cameras and its dominant plane.
"""

from sonoptic.fusion.geometry import (
    FusionError,
    ScenePlane,
    arc_points,
    plane_elevation,
    point_polar,
    project_to_camera,
)
from sonoptic.fusion.maps import (
    METHODS,
    FusionMaps,
    camera_in_fan,
    clear_fusion_cache,
    fuse_into_fan,
    fusion_maps,
    vertical_pattern,
)
from sonoptic.fusion.stereo import PlaneFit, StereoPoints, fit_plane, stereo_plane, stereo_points

__all__ = [
    "METHODS",
    "FusionError",
    "FusionMaps",
    "PlaneFit",
    "ScenePlane",
    "StereoPoints",
    "arc_points",
    "camera_in_fan",
    "clear_fusion_cache",
    "fit_plane",
    "fuse_into_fan",
    "fusion_maps",
    "plane_elevation",
    "point_polar",
    "project_to_camera",
    "stereo_plane",
    "stereo_points",
    "vertical_pattern",
]
