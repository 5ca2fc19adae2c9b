"""Phantoms the image border cuts (issue #10): labelled from what is inside."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sonoptic.calibration.optical_corners import detect_optical_corners
from sonoptic.sim import PhantomPose, Rig, Scene, simulate_pose
from sonoptic.sim.scene import WATER_PRESETS, Camera, Mount


def _toe_in_turbid() -> Scene:
    """The toe-in rig of the calibration benchmark (cameras tilted 18 deg down) in
    turbid water."""
    cams = (Camera(name="camera1", fx=1300.0, fy=1300.0,
                   mount=Mount((-0.25, 0.0, 0.0), -2.0, -18.0, 0.0)),
            Camera(name="camera2", fx=1310.0, fy=1305.0, cx=955.0, cy=542.0,
                   distortion=(0.08, -0.04, 0.0, 0.0, 0.0),
                   mount=Mount((0.25, 0.0, 0.0), 2.0, -18.0, 0.0)))
    return Scene(water=WATER_PRESETS["turbid"],
                 rig=dataclasses.replace(Rig(), cameras=cams))


@pytest.fixture(scope="module")
def cut_view() -> dict:
    """2.5 m, rotated 30 deg: the frame's lower corner runs off the bottom of the
    image (camera2), 27 of the optical corners visible in it."""
    fr = simulate_pose(_toe_in_turbid(), PhantomPose(depth_m=1.6, distance_m=2.5,
                                                     rotation_deg=30.0),
                       seed=0, n_elevation_samples=4)
    cam = "camera2"
    return {"image": fr.images[cam], "truth": {
        c["id"]: np.asarray(c["cameras"][cam]["uv"]) for c in fr.truth["corners"]
        if c["optical"] and c["cameras"][cam]["visible"]}}


def test_cut_phantom_is_labelled(cut_view):
    """Main gave no outline here (every lit outline reaching the border was refused);
    the cut outline labels it and the visible corners are found with their own ids
    (measured: 26 of 27, 0.19 px RMS, largest 0.34 px)."""
    img, truth = cut_view["image"], cut_view["truth"]
    h, w = img.shape[:2]
    res = detect_optical_corners(img)
    assert res.found
    assert len(res.ids) >= 0.8 * len(truth)
    err = [float(np.hypot(*(uv - truth[c]))) for c, uv in zip(res.ids, res.uv, strict=True)]
    assert all(c in truth for c in res.ids)
    assert max(err) <= 1.5
    assert float(np.sqrt(np.mean(np.square(err)))) <= 0.5
    # the frame's outline runs off the image
    assert res.homography is not None
    outer = np.array([[-0.75, 0.75, 1.0], [0.75, 0.75, 1.0], [0.75, -0.75, 1.0],
                      [-0.75, -0.75, 1.0]]) @ res.homography.T
    q = outer[:, :2] / outer[:, 2:]
    assert ((q[:, 0] < 0) | (q[:, 0] > w - 1) | (q[:, 1] < 0) | (q[:, 1] > h - 1)).any()
