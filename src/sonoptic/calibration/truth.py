"""The exact rig calibration of a simulated dataset (the oracle calibrations are scored against).

:func:`rig_calibration_from_truth` reads the sensor poses and camera intrinsics that
:mod:`sonoptic.sim.dataset` stores with every frame and builds the
:class:`~sonoptic.calibration.model.RigCalibration` a perfect calibration would give.
:func:`rig_name_for` names a rig from its description, so a calibration file can be
matched to the dataset it belongs to.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sonoptic.calibration.model import (
    CalibrationError,
    CameraCalibration,
    CameraIntrinsics,
    Extrinsics,
    RigCalibration,
    SonarCalibration,
)

__all__ = ["extrinsics_from_truth", "load_manifest", "plate_pose_from_truth",
           "rig_calibration_from_truth",
           "rig_name_for"]


def load_manifest(path: str | os.PathLike[str]) -> tuple[dict[str, Any], Path]:
    """``(manifest, folder)`` of a dataset folder or of its ``manifest.json``."""
    p = Path(path)
    mpath = p / "manifest.json" if p.is_dir() else p
    if not mpath.is_file():
        raise CalibrationError(f"{p}: no manifest.json (a dataset folder as `sonoptic "
                               "simulate` writes it is expected)")
    try:
        data = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{mpath}: cannot read the manifest: {exc}") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{mpath}: expected a JSON object, got {type(data).__name__}")
    return data, mpath.parent


def rig_name_for(rig: Mapping[str, Any] | Any) -> str:
    """A stable name for a rig description: ``rig-`` and 8 hex digits of its contents.

    ``rig`` is a :class:`sonoptic.sim.scene.Rig` or its mapping (as in a manifest's
    ``scene.rig``). Two rigs get the same name exactly when every sensor, mount and
    light is the same.
    """
    if not isinstance(rig, Mapping):
        from sonoptic.sim.config import to_mapping

        rig = to_mapping(rig)
    text = json.dumps(rig, sort_keys=True, separators=(",", ":"))
    return "rig-" + hashlib.sha256(text.encode()).hexdigest()[:8]


def extrinsics_from_truth(sensors: Mapping[str, Any], camera: str, sonar: str) -> Extrinsics:
    """Exact camera -> sonar transform from a frame's ``truth.sensors`` mapping."""
    for n in (camera, sonar):
        if n not in sensors:
            raise CalibrationError(f"truth.sensors: no sensor {n!r}; have {sorted(sensors)}")
    rc = np.asarray(sensors[camera]["rotation"], dtype=np.float64)
    tc = np.asarray(sensors[camera]["translation_m"], dtype=np.float64)
    rs = np.asarray(sensors[sonar]["rotation"], dtype=np.float64)
    ts = np.asarray(sensors[sonar]["translation_m"], dtype=np.float64)
    return Extrinsics(rs.T @ rc, rs.T @ (tc - ts))


def rig_calibration_from_truth(
    source: str | os.PathLike[str] | Mapping[str, Any] | Any,
    *,
    frame: int = 0,
    rig_name: str | None = None,
    sonar: SonarCalibration | None = None,
) -> RigCalibration:
    """The exact calibration of a simulated rig.

    Parameters
    ----------
    source : path, manifest mapping, ``SimFrame`` or a frame's ``truth`` mapping
        A dataset folder (or its ``manifest.json``) as ``sonoptic simulate`` writes it,
        the parsed manifest, a :class:`sonoptic.sim.dataset.SimFrame`, or the ``truth``
        dictionary of one frame.
    frame : int
        Which frame's truth to use (all frames of a dataset share the rig).
    rig_name : str, optional
        Name to record (default: :func:`rig_name_for` of the manifest's rig, else
        ``"rig"``).
    sonar : SonarCalibration, optional
        Sonar description when ``source`` does not carry one (a bare ``truth`` mapping).

    Returns
    -------
    RigCalibration
        ``method="truth"``, exact extrinsics (no covariance) and intrinsics at the
        image size the frames were rendered at.
    """
    truth: Mapping[str, Any]
    sonar_name = None
    if isinstance(source, str | os.PathLike):
        source, _ = load_manifest(source)
    if hasattr(source, "truth") and hasattr(source, "sonar"):  # a SimFrame
        truth = source.truth
        sf = source.sonar
        b = np.asarray(sf.bearings_rad)
        if sonar is None:
            ap = sf.vertical_aperture_rad
            sonar = SonarCalibration(vertical_aperture_rad=float(ap) if ap else math.radians(20),
                                     n_beams=int(b.size),
                                     fov_rad=float(abs(b[-1] - b[0])))
    elif isinstance(source, Mapping) and "frames" in source:
        frames = source["frames"]
        if not frames:
            raise CalibrationError("manifest: 'frames' is empty")
        if not 0 <= frame < len(frames):
            raise CalibrationError(f"frame {frame} out of range: the dataset has "
                                   f"{len(frames)} frames")
        truth = frames[frame]["truth"]
        rig = source.get("scene", {}).get("rig")
        if rig is not None:
            s = rig["sonar"]
            sonar_name = str(s["name"])
            if sonar is None:
                sonar = SonarCalibration(
                    name=sonar_name,
                    vertical_aperture_rad=math.radians(float(s["vertical_aperture_deg"])),
                    n_beams=int(s["n_beams"]), fov_rad=math.radians(float(s["fov_deg"])))
            if rig_name is None:
                rig_name = str(source.get("rig_name") or rig_name_for(rig))
    elif isinstance(source, Mapping) and "sensors" in source:
        truth = source
    else:
        raise CalibrationError("rig_calibration_from_truth: expected a dataset path, a "
                               f"manifest, a SimFrame or a truth mapping, got "
                               f"{type(source).__name__}")
    sonar = sonar or SonarCalibration()
    sensors = truth["sensors"]
    if sonar_name is None:
        sonar_name = sonar.name
    if sonar_name not in sensors:
        cands = [n for n, s in sensors.items() if "K" not in s]
        if len(cands) != 1:
            raise CalibrationError(f"truth.sensors: cannot tell the sonar among "
                                   f"{sorted(sensors)}")
        sonar_name = cands[0]
    if sonar.name != sonar_name:
        sonar = SonarCalibration(sonar_name, sonar.vertical_aperture_rad, sonar.bearing_model,
                                 sonar.n_beams, sonar.fov_rad)
    cams: dict[str, CameraCalibration] = {}
    for name, s in sensors.items():
        if "K" not in s:
            continue
        intr = CameraIntrinsics(np.asarray(s["K"], dtype=np.float64),
                                np.asarray(s["distortion"], dtype=np.float64),
                                (int(s["width"]), int(s["height"])))
        cams[name] = CameraCalibration(name, intr, extrinsics_from_truth(sensors, name,
                                                                         sonar_name))
    if not cams:
        raise CalibrationError("truth.sensors: no camera (no sensor with 'K')")
    return RigCalibration(cams, sonar, "truth", rig_name or "rig",
                          meta={"source": "simulator ground truth"})


def plate_pose_from_truth(truth: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The phantom plate's pose in the sonar frame from one view's simulator truth.

    Parameters
    ----------
    truth : mapping
        A frame's ``truth`` (``sonoptic.sim`` manifest schema ``sonoptic.sim/1``): its
        ``corners``, each with the target-plane ``uv`` (m) and, where the sonar sees it,
        ``sonar_polar`` {``range_m``, ``bearing_rad``, ``elevation_rad``}.

    Returns
    -------
    rot : ndarray (3, 3)
        Target -> sonar rotation (the target plane is ``z = 0``, centred at the origin).
    t_m : ndarray (3,)
        The target origin in the sonar frame (x right, y forward, z up), m.

    Raises
    ------
    ValueError
        Fewer than three corners carry ``sonar_polar``.
    """
    pts, rows = [], []
    for c in truth.get("corners", []):
        sp = c.get("sonar_polar")
        if not sp:
            continue
        r, b, e = sp["range_m"], sp["bearing_rad"], sp["elevation_rad"]
        pts.append([r * math.cos(e) * math.sin(b), r * math.cos(e) * math.cos(b),
                    r * math.sin(e)])
        rows.append([1.0, *c["uv"]])
    if len(pts) < 3:
        raise ValueError(f"truth corners: {len(pts)} carry 'sonar_polar', need at least 3 "
                         "for the plate's pose")
    coef, *_ = np.linalg.lstsq(np.array(rows), np.array(pts), rcond=None)
    a = coef[1] / np.linalg.norm(coef[1])
    b = coef[2] / np.linalg.norm(coef[2])
    return np.c_[a, b, np.cross(a, b)], coef[0]
