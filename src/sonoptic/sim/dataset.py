"""Simulated frames with exact ground truth, whole datasets, manifests and contact sheets.

:func:`simulate_pose` renders both cameras and the sonar for one phantom pose and
returns a :class:`SimFrame` with the images, the :class:`~sonoptic.sonar.frame.SonarFrame`,
the ground-truth masks and a JSON-friendly ``truth`` dictionary (phantom pose, every
sensor pose, the 3-D corners and their pixel and (bearing, range) positions with
visibility). :func:`write_dataset` writes a dataset folder; its ``manifest.json``
(schema ``sonoptic.sim/1``) is documented in :data:`MANIFEST_SCHEMA`.

Corners
-------
Ids ``n<r><c>`` are the nodes of the plate grid (``r`` 0..4 top to bottom, ``c`` 0..4
left to right as seen from the front, in a 4 x 4 mosaic) and ``f0..f3`` the outer frame
corners (top-left, top-right, bottom-right, bottom-left). A node is an *optical*
corner when the colours around it (red, green, blue, clear acrylic, frame) do not form
a straight edge, and a *sonar* corner when the materials (aluminium vs acrylic) do not.
The default layout gives 25 grid nodes, of which 24 are optical and 10 are sonar corners
(the article hand-picked 36 and 8 on its own phantom, whose exact layout is not published).
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sonoptic.sim.config import to_mapping
from sonoptic.sim.geometry import (
    PhantomPlacement,
    camera_matrix,
    camera_pose,
    check_pose_in_tank,
    place_phantom,
    project_camera,
    project_sonar,
    sonar_pose,
)
from sonoptic.sim.optical import CameraRender, render_camera
from sonoptic.sim.scene import Camera, PhantomPose, Scene
from sonoptic.sim.sonar import SonarRender, render_sonar
from sonoptic.sonar.frame import SonarFrame

__all__ = [
    "BASE_TIMESTAMP_NS",
    "MANIFEST_SCHEMA",
    "SimFrame",
    "cnr_rois",
    "contact_sheet",
    "corner_table",
    "ground_truth",
    "simulate_dataset",
    "pose_coverage",
    "simulate_pose",
    "validate_poses",
    "write_dataset",
]

#: Time of the first simulated frame: 2021-08-24 09:59:59 KST (the article's image stamp).
BASE_TIMESTAMP_NS = 1_629_766_799_000_000_000

#: Description of ``manifest.json`` written by :func:`write_dataset`.
MANIFEST_SCHEMA: dict[str, str] = {
    "schema": "'sonoptic.sim/1'",
    "world_frame": "text: origin on the water surface at the rig's wall, x along the wall "
                   "(right), y into the tank, z up; metres",
    "scene": "tank, water, rig, phantom exactly as simulated (same keys as the YAML files)",
    "seed": "int: master seed; frame i uses numpy SeedSequence([seed, i])",
    "frames[].index / pose / timestamp_ns": "frame number, PhantomPose fields, stamp",
    "frames[].files": "paths relative to the manifest: camera images (PNG RGB), camera masks "
                      "(PNG 0/255), camera labels (PNG, plate label + 1, 0 = background), "
                      "sonar fan image, sonar polar and fan masks (PNG 0/255)",
    "frames[].truth.phantom": "centre_m, axes (rows u right, v up, n face normal), pose",
    "frames[].truth.sensors": "per sensor: rotation (sensor->world, rows), translation_m, "
                              "OpenCV rvec/tvec_m (X_s = R X_w + t); cameras add K, "
                              "distortion, width, height; sonar adds tilt_deg",
    "frames[].truth.corners[]": "id, kind (grid/outer), row, col, uv (phantom-plane m), "
                                "world_m, optical, sonar (corner flags, bool), "
                                "cameras.<name>.uv (column,row px, centres at integers) and "
                                ".visible, sonar_polar: bearing_rad, range_m, elevation_rad, "
                                "beam (fractional index), bin (fractional), visible",
    "sonar_file": "native NPZ of all sonar frames (sonoptic.io.native) when written",
    "bag": "ROS 2 bag directory (MCAP) when --bag was given",
}


def _corner_flag(cells: NDArray[np.str_], r: int, c: int, classes: dict[str, str]) -> bool:
    tl, tr = classes[cells[r, c]], classes[cells[r, c + 1]]
    bl, br = classes[cells[r + 1, c]], classes[cells[r + 1, c + 1]]
    if tl == tr == bl == br:
        return False
    straight = (tl == tr and bl == br) or (tl == bl and tr == br)
    return not straight


def corner_table(placement: PhantomPlacement) -> list[dict[str, Any]]:
    """The phantom's corners: grid nodes and outer frame corners, with flags."""
    cells = placement.cell_codes()  # (rows + 2, cols + 2), top row first
    optical_cls = {ch: ch for ch in np.unique(cells)}
    sonar_cls = {ch: ("A" if ch != "F" and placement.phantom.material(ch).transmittance > 0.5
                      else "M") for ch in np.unique(cells)}
    nodes = placement.grid_nodes_uv
    out: list[dict[str, Any]] = []
    for r in range(nodes.shape[0]):
        for c in range(nodes.shape[1]):
            out.append({"id": f"n{r}{c}", "kind": "grid", "row": r, "col": c,
                        "uv": nodes[r, c].tolist(),
                        "optical": _corner_flag(cells, r, c, optical_cls),
                        "sonar": _corner_flag(cells, r, c, sonar_cls)})
    for k, uv in enumerate(placement.outer_corners_uv):
        out.append({"id": f"f{k}", "kind": "outer", "row": None, "col": None,
                    "uv": uv.tolist(), "optical": True, "sonar": True})
    return out


def _finite(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _camera_info(cam: Camera, pose: Any) -> dict[str, Any]:
    d = pose.as_dict()
    d.update(K=camera_matrix(cam).tolist(), distortion=list(cam.distortion), width=cam.width,
             height=cam.height, tilt_deg=cam.mount.tilt_deg)
    return d


def ground_truth(scene: Scene, placement: PhantomPlacement,
                 cameras: Sequence[Camera] | None = None) -> dict[str, Any]:
    """JSON-friendly ground truth of one pose (see :data:`MANIFEST_SCHEMA`)."""
    cams = list(cameras) if cameras is not None else list(scene.rig.cameras)
    corners = corner_table(placement)
    world = placement.to_world(np.array([c["uv"] for c in corners]))
    cam_poses = {c.name: camera_pose(scene.rig, c) for c in cams}
    proj = {c.name: project_camera(world, c, cam_poses[c.name]) for c in cams}
    spose = sonar_pose(scene.rig)
    sp = project_sonar(world, scene.rig.sonar, spose)
    for i, c in enumerate(corners):
        c["world_m"] = world[i].tolist()
        c["cameras"] = {name: {"uv": uv[i].tolist(), "visible": bool(vis[i])}
                        for name, (uv, vis) in proj.items()}
        c["sonar"] = bool(c["sonar"])
        c["sonar_polar"] = {k: (bool(v[i]) if k == "visible" else _finite(v[i]))
                            for k, v in sp.items()}
    sensors: dict[str, Any] = {c.name: _camera_info(c, cam_poses[c.name]) for c in cams}
    s: dict[str, Any] = spose.as_dict()
    s["tilt_deg"] = scene.rig.sonar.mount.tilt_deg
    sensors[scene.rig.sonar.name] = s
    return {
        "phantom": {"pose": to_mapping(placement.pose), "centre_m": placement.centre.tolist(),
                    "axes": placement.axes.tolist()},
        "sensors": sensors,
        "corners": corners,
    }


@dataclass
class SimFrame:
    """One simulated pose: images, sonar frame, masks and ground truth."""

    index: int
    pose: PhantomPose
    images: dict[str, NDArray[np.uint8]]
    camera_masks: dict[str, NDArray[np.bool_]]
    camera_labels: dict[str, NDArray[np.int8]]
    sonar: SonarFrame
    sonar_mask: NDArray[np.bool_]
    truth: dict[str, Any]
    renders: dict[str, CameraRender | SonarRender] = field(default_factory=dict, repr=False)


def validate_poses(scene: Scene, poses: Sequence[PhantomPose]) -> None:
    """Raise :class:`SceneConfigError` (naming ``poses[i].<key>``) for a pose that puts
    the phantom outside the tank."""
    for i, pose in enumerate(poses):
        check_pose_in_tank(place_phantom(scene.phantom, pose, scene.rig), scene.tank,
                           key=f"poses[{i}]")


def pose_coverage(scene: Scene, poses: Sequence[PhantomPose]) -> list[dict[str, Any]]:
    """What each sensor sees of the phantom at every pose, from the geometry alone.

    Parameters
    ----------
    scene : Scene
    poses : sequence of PhantomPose

    Returns
    -------
    list of dict
        Per pose: ``name``; ``cameras`` (camera name -> the fraction of the phantom's
        corners, grid nodes and outer frame corners, that project into its image);
        ``sonar_corners`` (the fraction of the sonar-visible corners, the ones between
        acoustically different plates, inside the fan, the range window and the
        elevation aperture); ``bearing_deg`` and ``elevation_deg`` of the phantom centre
        in the sonar frame, and ``in_fan`` (the centre within the fan, the range window
        and the elevation aperture).
    """
    validate_poses(scene, poses)
    sonar = scene.rig.sonar
    spose = sonar_pose(scene.rig)
    out: list[dict[str, Any]] = []
    for pose in poses:
        placement = place_phantom(scene.phantom, pose, scene.rig)
        corners = ground_truth(scene, placement)["corners"]
        cams = {c.name: float(np.mean([k["cameras"][c.name]["visible"] for k in corners]))
                for c in scene.rig.cameras}
        sonic = [k["sonar_polar"]["visible"] for k in corners if k["sonar"]]
        centre = project_sonar(placement.centre[None, :], sonar, spose)
        out.append({"name": pose.name, "cameras": cams,
                    "sonar_corners": float(np.mean(sonic)) if sonic else 0.0,
                    "bearing_deg": math.degrees(float(centre["bearing_rad"][0])),
                    "elevation_deg": math.degrees(float(centre["elevation_rad"][0])),
                    "in_fan": bool(centre["visible"][0])})
    return out


def simulate_pose(
    scene: Scene,
    pose: PhantomPose,
    *,
    index: int = 0,
    seed: int = 0,
    camera_size: tuple[int, int] | None = None,
    noise: bool = True,
    timestamp_ns: int | None = None,
    n_elevation_samples: int | None = None,
) -> SimFrame:
    """Render both cameras and the sonar for one pose, with ground truth.

    Parameters
    ----------
    scene : Scene
    pose : PhantomPose
    index : int
        Frame number (selects the random stream and the default timestamp).
    seed : int
        Master seed; the frame uses ``SeedSequence([seed, index])``.
    camera_size : (width, height), optional
        Render the cameras at this size (intrinsics scaled) instead of their own.
    noise : bool
        Camera noise, sonar speckle and sonar noise.
    timestamp_ns : int, optional
        Stamp; default ``BASE_TIMESTAMP_NS + index`` seconds.
    n_elevation_samples : int, optional
        Sonar elevation rays per beam (default: the sonar's).
    """
    if int(seed) < 0 or int(index) < 0:
        raise ValueError(f"seed and index must be >= 0, got seed={seed!r}, index={index!r}")
    placement = place_phantom(scene.phantom, pose, scene.rig)
    check_pose_in_tank(placement, scene.tank, key="pose")
    ss = np.random.SeedSequence([int(seed), int(index)])
    rngs = [np.random.default_rng(s) for s in ss.spawn(len(scene.rig.cameras) + 1)]
    cams = [c if camera_size is None else c.scaled(*camera_size) for c in scene.rig.cameras]
    stamp = BASE_TIMESTAMP_NS + index * 1_000_000_000 if timestamp_ns is None else timestamp_ns
    images: dict[str, NDArray[np.uint8]] = {}
    masks: dict[str, NDArray[np.bool_]] = {}
    labels: dict[str, NDArray[np.int8]] = {}
    renders: dict[str, CameraRender | SonarRender] = {}
    for cam, rng in zip(cams, rngs[:-1], strict=True):
        r = render_camera(cam, scene.rig, scene.tank, scene.water, placement, rng=rng,
                          noise=noise)
        images[cam.name], masks[cam.name], labels[cam.name] = r.image, r.mask, r.labels
        renders[cam.name] = r
    s = render_sonar(scene.rig.sonar, scene.rig, scene.tank, scene.water, placement,
                     rng=rngs[-1], speckle=noise, noise=noise, timestamp_ns=stamp,
                     n_elevation_samples=n_elevation_samples)
    renders[scene.rig.sonar.name] = s
    truth = ground_truth(scene, placement, cams)
    truth["timestamp_ns"] = stamp
    return SimFrame(index, pose, images, masks, labels, s.frame, s.mask, truth, renders)


def simulate_dataset(scene: Scene, poses: Sequence[PhantomPose], *, seed: int = 0,
                     camera_size: tuple[int, int] | None = None, noise: bool = True
                     ) -> Iterator[SimFrame]:
    """Yield :func:`simulate_pose` for every pose (validated first)."""
    validate_poses(scene, poses)
    for i, pose in enumerate(poses):
        yield simulate_pose(scene, pose, index=i, seed=seed, camera_size=camera_size,
                            noise=noise)


def cnr_rois(mask: NDArray[np.bool_], *, gap: int = 10, shrink: tuple[int, int] = (2, 4),
             min_cells: int = 200) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Target and background ROIs of a polar (or fan) image, the article's way.

    The article's CNR (Eq. 11) uses "ROI drawn on the background and on the RGB phantom
    regions of the sonar image". Automatically: the target ROI is the phantom's
    footprint ``mask`` shrunk by ``shrink`` cells (rows, columns: the pulse and beam
    blur, so that the ROI lies on the phantom); the background ROI is the same shape
    shifted sideways (same rows, i.e. the same ranges) by its width plus ``gap``
    columns, to the side where more of it fits, minus the footprint widened by
    ``gap`` columns and ``shrink`` rows (no phantom echo in it).

    Parameters
    ----------
    mask : ndarray of bool, 2-D
        The phantom's footprint (``SimFrame.sonar_mask``, ``SonarRender.mask``).
    gap : int
        Columns between the target's extent and the background.
    shrink : (int, int)
        Erosion of the footprint in rows and columns for the target ROI.
    min_cells : int
        Smallest accepted size of either ROI.

    Returns
    -------
    target, background : ndarray of bool, same shape as ``mask``

    Raises
    ------
    ValueError
        Empty mask, a parameter out of range, or an ROI smaller than ``min_cells`` (the
        phantom too small or too close to the edge of the fan).

    References
    ----------
    .. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, Eq. 11.
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {m.shape}")
    m = m.astype(bool)
    if gap < 0:
        raise ValueError(f"gap must be >= 0, got {gap!r}")
    sr, sc = (int(v) for v in shrink)
    if sr < 0 or sc < 0:
        raise ValueError(f"shrink must be >= 0 in both directions, got {shrink!r}")
    if min_cells < 1:
        raise ValueError(f"min_cells must be >= 1, got {min_cells!r}")
    if not m.any():
        raise ValueError("mask is empty: the phantom is not in the sonar image")
    m8 = m.astype(np.uint8)
    target = cv2.erode(m8, np.ones((2 * sr + 1, 2 * sc + 1), np.uint8),
                       borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    n_t = int(target.sum())
    if n_t < min_cells:
        raise ValueError(f"target ROI has {n_t} cells after shrinking the phantom footprint "
                         f"({int(m.sum())} cells) by {shrink!r} (rows, columns); need at "
                         f"least min_cells={min_cells}")
    widened = cv2.dilate(m8, np.ones((2 * sr + 1, 2 * gap + 1), np.uint8)).astype(bool)
    cols = np.nonzero(target.any(axis=0))[0]
    shift = int(cols[-1] - cols[0] + 1 + gap)
    n_cols = m.shape[1]
    best = np.zeros_like(m)
    for sgn in (1, -1):
        cand = np.zeros_like(m)
        d = sgn * shift
        if abs(d) < n_cols:
            if d > 0:
                cand[:, d:] = target[:, :n_cols - d]
            else:
                cand[:, :n_cols + d] = target[:, -d:]
        cand &= ~widened
        if cand.sum() > best.sum():
            best = cand
    n_b = int(best.sum())
    if n_b < min_cells:
        raise ValueError(f"background ROI has {n_b} cells beside the phantom (target "
                         f"{n_t} cells, shifted {shift} columns either way); need at least "
                         f"min_cells={min_cells}: the phantom is too close to the edge of "
                         "the fan")
    return target, best


def _fan(frame: SonarFrame, height: int) -> NDArray[np.uint8]:
    from sonoptic.sonar.fan import render

    return render(frame, height=height)


def _fan_mask(frame: SonarFrame, mask: NDArray[np.bool_], height: int) -> NDArray[np.uint8]:
    from sonoptic.sonar.fan import fan_geometry

    geo = fan_geometry(frame.bearings_rad, frame.ranges_m, height=height)
    return geo.warp(mask.astype(np.uint8) * np.uint8(255), interpolation="nearest")


def _write_png(path: Path, img: NDArray[Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    arr = img[..., ::-1] if img.ndim == 3 else img
    if not cv2.imwrite(str(path), np.ascontiguousarray(arr), [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"cannot write {path}")


def sheet_tile(img: NDArray[np.uint8], tile_height: int = 180) -> NDArray[np.uint8]:
    """One contact-sheet tile: ``img`` as RGB, ``tile_height`` px tall (aspect kept).

    Shrink frames to tiles as they are produced, so a sheet of many poses never holds
    the full-size frames.
    """
    rgb = img if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2)
    if rgb.shape[0] == tile_height:
        return rgb
    w = max(1, round(rgb.shape[1] * tile_height / rgb.shape[0]))
    return np.asarray(cv2.resize(rgb, (w, tile_height), interpolation=cv2.INTER_AREA),
                      dtype=np.uint8)


def contact_sheet(rows: Sequence[Sequence[NDArray[np.uint8]]], *, tile_height: int = 180,
                  labels: Sequence[str] | None = None) -> NDArray[np.uint8]:
    """Tile RGB images into one sheet: one row per pose (camera 1, camera 2, sonar fan).

    Images are brought to ``tile_height`` with :func:`sheet_tile` (tiles already that
    tall are used as they are).
    """
    out_rows = []
    for i, row in enumerate(rows):
        line = np.concatenate([sheet_tile(img, tile_height) for img in row], axis=1)
        if labels is not None:
            cv2.putText(line, labels[i], (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (255, 255, 255), 1, cv2.LINE_AA)
        out_rows.append(line)
    width = max(r.shape[1] for r in out_rows)
    out_rows = [np.pad(r, ((0, 2), (0, width - r.shape[1]), (0, 0))) for r in out_rows]
    return np.concatenate(out_rows, axis=0)


def _warn_coverage(fr: SimFrame, scene: Scene) -> None:
    """Warn (naming ``poses[i]``) when a sensor does not see the phantom at all."""
    missing = [name for name, m in fr.camera_masks.items() if not m.any()]
    corners = fr.truth["corners"]
    if not fr.sonar_mask.any() or not any(c["sonar_polar"]["visible"] for c in corners):
        missing.append(scene.rig.sonar.name)
    if missing:
        warnings.warn(f"poses[{fr.index}] ({fr.pose.name!r}): the phantom is outside the "
                      f"view of {', '.join(missing)} (no mask pixels / visible corners)",
                      UserWarning, stacklevel=3)


def write_dataset(
    out: str | Path,
    scene: Scene,
    poses: Sequence[PhantomPose],
    *,
    seed: int = 0,
    camera_size: tuple[int, int] | None = None,
    npz: bool = True,
    bag: bool = False,
    sheet: bool = False,
    fan_height: int = 800,
    progress: bool = False,
) -> Path:
    """Simulate every pose and write images, sonar frames, masks and ``manifest.json``.

    Layout of ``out``: ``<camera>/NNNN_<pose>.png``, ``masks/<camera>/NNNN.png``,
    ``labels/<camera>/NNNN.png``, ``sonar/NNNN_fan.png``, ``masks/sonar_polar/NNNN.png``,
    ``masks/sonar_fan/NNNN.png``, ``sonar.npz`` (native format), ``bag/`` (ROS 2, MCAP,
    with ``bag=True``), ``sheet.png`` (with ``sheet=True``) and ``manifest.json``.

    Returns
    -------
    Path
        The manifest.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    validate_poses(scene, poses)
    frames_meta: list[dict[str, Any]] = []
    sonar_frames: list[SonarFrame] = []
    sheet_rows: list[list[NDArray[np.uint8]]] = []
    sheet_labels: list[str] = []
    writer = None
    if bag:
        from sonoptic.io.rosbag import BagWriter

        writer = BagWriter(out / "bag", storage="mcap")
    iterator: Any = simulate_dataset(scene, poses, seed=seed, camera_size=camera_size)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, total=len(poses), desc="simulate", unit="pose")
    try:
        for fr in iterator:
            _warn_coverage(fr, scene)
            tag = f"{fr.index:04d}"
            files: dict[str, str] = {}
            for name, img in fr.images.items():
                rel = f"{name}/{tag}_{fr.pose.name}.png"
                _write_png(out / rel, img)
                files[name] = rel
                _write_png(out / f"masks/{name}/{tag}.png", fr.camera_masks[name].astype(
                    np.uint8) * 255)
                files[f"{name}_mask"] = f"masks/{name}/{tag}.png"
                _write_png(out / f"labels/{name}/{tag}.png",
                           (fr.camera_labels[name].astype(np.int16) + 1).astype(np.uint8))
                files[f"{name}_labels"] = f"labels/{name}/{tag}.png"
                if writer is not None:
                    writer.add_image(f"/{name}/image_raw", img,
                                     timestamp_ns=fr.sonar.timestamp_ns, frame_id=name)
            fan = _fan(fr.sonar, fan_height)
            _write_png(out / f"sonar/{tag}_fan.png", fan)
            files["sonar_fan"] = f"sonar/{tag}_fan.png"
            _write_png(out / f"masks/sonar_polar/{tag}.png", fr.sonar_mask.astype(np.uint8) * 255)
            files["sonar_polar_mask"] = f"masks/sonar_polar/{tag}.png"
            _write_png(out / f"masks/sonar_fan/{tag}.png", _fan_mask(fr.sonar, fr.sonar_mask,
                                                                     fan_height))
            files["sonar_fan_mask"] = f"masks/sonar_fan/{tag}.png"
            if writer is not None:
                writer.add_sonar(f"/{scene.rig.sonar.name}/image", fr.sonar,
                                 frame_id=scene.rig.sonar.name)
            sonar_frames.append(fr.sonar)
            frames_meta.append({"index": fr.index, "pose": to_mapping(fr.pose),
                                "timestamp_ns": fr.sonar.timestamp_ns, "files": files,
                                "truth": fr.truth})
            if sheet:
                sheet_rows.append([sheet_tile(t) for t in (*fr.images.values(), fan)])
                sheet_labels.append(f"{tag} {fr.pose.name}")
    finally:
        if writer is not None:
            writer.close()
    manifest: dict[str, Any] = {
        "schema": "sonoptic.sim/1",
        "world_frame": "origin on the water surface at the rig's wall; x along the wall to "
                       "the right, y into the tank, z up; metres, radians",
        "seed": int(seed),
        "scene": {"tank": to_mapping(scene.tank), "water": to_mapping(scene.water),
                  "rig": to_mapping(scene.rig), "phantom": to_mapping(scene.phantom)},
        "frames": frames_meta,
    }
    if npz:
        from sonoptic.io.native import write_npz

        write_npz(out / "sonar.npz", sonar_frames)
        manifest["sonar_file"] = "sonar.npz"
    if bag:
        manifest["bag"] = "bag"
    if sheet:
        sheet_img = contact_sheet(sheet_rows, labels=sheet_labels)
        _write_png(out / "sheet.png", sheet_img)
        manifest["sheet"] = "sheet.png"
    path = out / "manifest.json"
    path.write_text(json.dumps(manifest, indent=1, allow_nan=False, default=_json_default))
    return path


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
