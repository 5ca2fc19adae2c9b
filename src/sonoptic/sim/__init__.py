"""The tank simulator: the article's experiment (rig, RGB phantom, 28 poses) rendered as
camera and sonar frames with exact ground truth.

Layers: :mod:`~sonoptic.sim.scene` (dataclasses + strict YAML), :mod:`~sonoptic.sim.geometry`
(frames, poses, projections), :mod:`~sonoptic.sim.optical` and :mod:`~sonoptic.sim.sonar`
(renderers), :mod:`~sonoptic.sim.dataset` (ground truth, datasets, manifests, contact
sheets) and :mod:`~sonoptic.sim.live` (a live frame generator). Measured realism is in
``docs/sim-realism.md`` in the repository.
"""

from sonoptic.sim.config import SceneConfigError
from sonoptic.sim.dataset import (
    MANIFEST_SCHEMA,
    SimFrame,
    cnr_rois,
    contact_sheet,
    corner_table,
    ground_truth,
    pose_coverage,
    sheet_tile,
    simulate_dataset,
    simulate_pose,
    validate_poses,
    write_dataset,
)
from sonoptic.sim.geometry import (
    PhantomPlacement,
    Pose,
    bearing_table_rad,
    camera_pose,
    place_phantom,
    project_camera,
    project_sonar,
    range_table_m,
    sonar_pose,
)
from sonoptic.sim.live import LiveFrame, LiveSimulator, default_motion
from sonoptic.sim.optical import CameraRender, camera_rays, render_camera
from sonoptic.sim.scene import (
    ARTICLE_POSES,
    POSE_PLANS,
    SPREAD_POSES,
    WATER_PRESETS,
    Camera,
    Light,
    Mount,
    Phantom,
    PhantomPose,
    PlateMaterial,
    Rig,
    Scene,
    Sonar,
    Surface,
    Tank,
    Water,
    article_poses,
    load_phantom,
    load_poses,
    load_rig,
    load_tank,
    load_water,
)
from sonoptic.sim.sonar import SonarRender, render_sonar

__all__ = [
    "ARTICLE_POSES",
    "MANIFEST_SCHEMA",
    "POSE_PLANS",
    "SPREAD_POSES",
    "WATER_PRESETS",
    "Camera",
    "CameraRender",
    "Light",
    "LiveFrame",
    "LiveSimulator",
    "Mount",
    "Phantom",
    "PhantomPlacement",
    "PhantomPose",
    "PlateMaterial",
    "Pose",
    "Rig",
    "Scene",
    "SceneConfigError",
    "SimFrame",
    "Sonar",
    "SonarRender",
    "Surface",
    "Tank",
    "Water",
    "article_poses",
    "bearing_table_rad",
    "camera_pose",
    "camera_rays",
    "cnr_rois",
    "contact_sheet",
    "sheet_tile",
    "corner_table",
    "default_motion",
    "ground_truth",
    "load_phantom",
    "load_poses",
    "load_rig",
    "load_tank",
    "load_water",
    "place_phantom",
    "pose_coverage",
    "project_camera",
    "project_sonar",
    "range_table_m",
    "render_camera",
    "render_sonar",
    "simulate_dataset",
    "simulate_pose",
    "sonar_pose",
    "validate_poses",
    "write_dataset",
]
