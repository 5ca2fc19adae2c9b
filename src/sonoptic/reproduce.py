"""``sonoptic reproduce``: the article's whole experiment on the simulator, scored.

Simulates the 28 poses of the article's Table 3 (both cameras and the sonar), detects
the phantom's corners, calibrates the rig (the nonlinear method and the article's),
enhances every image (optical: the article's reading of Eq. 2-5; sonar: Eq. 6), fuses
the camera colours into the sonar fan and scores everything against the article
(UIQM, UCIQE, CNR, IoU of Eq. 12 in the layout of Table 4, calibration errors).
:func:`reproduce` returns the ``results.json`` object; :mod:`sonoptic.reproduce_report`
writes ``report.html``.

References
----------
.. [1] "Underwater Optical-Sonar Image Fusion Systems", Sensors 22, 2022, §3, Tables 3-4.
"""

from __future__ import annotations

import math
import multiprocessing
import statistics
import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sonoptic.calibration.model import RigCalibration, SonarCalibration
from sonoptic.fusion.geometry import FusionError, ScenePlane
from sonoptic.fusion.iou import fused_phantom_iou, iou_table
from sonoptic.fusion.recording import prefetch
from sonoptic.sim.scene import PhantomPose, Scene
from sonoptic.sonar.frame import SonarFrame

__all__ = ["ARTICLE_IOU", "ARTICLE_RESULTS", "BEST_METHOD", "enhance_for_reproduction", "reproduce"]

#: The article's reported values (mean, SD) before and after enhancement (its §3).
ARTICLE_RESULTS: dict[str, dict[str, tuple[float, float]]] = {
    "uiqm": {"before": (0.56, 0.13), "after": (1.1, 0.17)},
    "uciqe": {"before": (19.96, 1.15), "after": (25.53, 2.35)},
    "cnr": {"before": (0.33, 0.05), "after": (2.03, 0.12)},
}
#: The article's Table 4 summary (IoU of the fused phantom pixels).
ARTICLE_IOU: dict[str, float] = {"5.0": 0.69, "6.0": 0.81, "mean": 0.75}
#: sonoptic's best elevation choice (no scene knowledge needed: two cameras).
BEST_METHOD = "stereo"
#: Metric conventions scored: sonoptic's default and the article's scale.
DEFAULT_CONVENTION = "sonoptic"
ARTICLE_CONVENTION = "xueleichen"


def enhance_for_reproduction(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The optical enhancement the reproduction uses: the article's literal reading.

    The tables are held against the article's, so they use the ``article`` preset (the
    literal reading of Eq. 2-5), not sonoptic's default enhancement.
    """
    from sonoptic.optical import enhance

    return enhance(image, preset="article")


def _stats(vals: Sequence[float]) -> dict[str, float]:
    v = [float(x) for x in vals]
    return {"mean": statistics.fmean(v), "sd": statistics.stdev(v) if len(v) > 1 else 0.0}


def _pair(convention: str | None, before: Sequence[float], after: Sequence[float]
          ) -> dict[str, Any]:
    b, a = _stats(before), _stats(after)
    out: dict[str, Any] = {"before": b, "after": a,
                           "change_pct": (a["mean"] - b["mean"]) / abs(b["mean"]) * 100
                           if b["mean"] else float("nan"),
                           "raised": sum(1 for x, y in zip(before, after, strict=True) if y > x),
                           "n": len(before), "values_before": [float(x) for x in before],
                           "values_after": [float(x) for x in after]}
    if convention is not None:
        out = {"convention": convention, **out}
    return out


@dataclass
class _Pose:
    index: int
    pose: PhantomPose
    images: dict[str, NDArray[np.uint8]]
    enhanced: dict[str, NDArray[np.uint8]]
    masks: dict[str, NDArray[np.bool_]]
    sonar: SonarFrame
    sonar_enh: SonarFrame
    sonar_mask: NDArray[np.bool_]
    truth: dict[str, Any]
    plane_truth: ScenePlane
    extra: dict[str, Any] = field(default_factory=dict)


def _truth_plane(scene: Scene, pose: PhantomPose) -> ScenePlane:
    from sonoptic.sim import place_phantom, sonar_pose

    pl = place_phantom(scene.phantom, pose, scene.rig)
    sp = sonar_pose(scene.rig)
    return ScenePlane.from_point_normal(sp.to_sensor(pl.centre), sp.rotation.T @ pl.n)


def _sonar_calibration(scene: Scene) -> SonarCalibration:
    s = scene.rig.sonar
    return SonarCalibration(name=s.name, vertical_aperture_rad=math.radians(
        s.vertical_aperture_deg), n_beams=s.n_beams, fov_rad=math.radians(s.fov_deg))


def _calibrate(views: list[Any], scene: Scene, sizes: dict[str, tuple[int, int]],
               truth: RigCalibration, rig_name: str
               ) -> tuple[RigCalibration, RigCalibration | None, dict[str, Any]]:
    """Nonlinear and article calibrations from the views (calibration pipeline)."""
    from sonoptic.calibration.pipeline import calibrate_observations

    sonar = _sonar_calibration(scene)
    with warnings.catch_warnings():  # NaN steps inside the solver's numerics
        warnings.simplefilter("ignore", RuntimeWarning)
        return _calibrate_quiet(calibrate_observations, views, scene, sizes, truth, rig_name,
                                sonar)


def _calibrate_quiet(calibrate_observations: Any, views: list[Any], scene: Scene,
                     sizes: dict[str, tuple[int, int]], truth: RigCalibration, rig_name: str,
                     sonar: SonarCalibration
                     ) -> tuple[RigCalibration, RigCalibration | None, dict[str, Any]]:
    nl = calibrate_observations(views, scene.phantom, sizes, method="nonlinear", sonar=sonar,
                                rig_name=rig_name, truth=truth)
    art = calibrate_observations(views, scene.phantom, sizes, method="article", sonar=sonar,
                                 rig_name=rig_name, truth=truth)
    js = nl.to_json()
    js["article_method"] = art.to_json()
    return nl.rig, art.rig, js


def _detect_views(index: int, name: str, truth: Any, images: dict[str, NDArray[np.uint8]],
                  sonar: Any, phantom: Any) -> Any:
    """One pose's automatic corners (both cameras and the sonar) as a calibration view.

    A top-level function of plain arguments so it runs in a worker process.
    """
    from sonoptic.calibration.optical_corners import detect_optical_corners
    from sonoptic.calibration.pipeline import CameraView, SonarView, View
    from sonoptic.calibration.sonar_corners import detect_sonar_corners

    v = View(index, name, truth=truth)
    with warnings.catch_warnings():  # NaN steps inside the corner refinement
        warnings.simplefilter("ignore", RuntimeWarning)
        for cam, img in images.items():
            res = detect_optical_corners(img, phantom)
            v.cameras[cam] = CameraView(res.ids, res.uv, res.sigma_px,
                                        len(res.ids) + len(res.missing))
        sres = detect_sonar_corners(sonar, phantom=phantom)
    if sres.found:  # with the detector's covariance and the ping (footprint refinement)
        v.sonar = SonarView.from_detection(sres, frame=sonar)
    return v


def _homography_key(calib: RigCalibration, camera: str, p: _Pose) -> str | None:
    hs = calib.camera(camera).plane_homographies
    for key in (f"{p.index:04d}_{p.pose.name}", p.pose.name, str(p.index)):
        if key in hs:
            return key
    return None


def reproduce(
    out_dir: str | Path,
    *,
    scene: Scene | None = None,
    seed: int = 0,
    poses: Sequence[PhantomPose] | None = None,
    camera_size: tuple[int, int] | None = None,
    fan_height: int = 1000,
    methods: Sequence[str] = ("stereo", "article", "plane"),
    progress: Callable[[str], None] | None = None,
    bar: bool = True,
    figures: bool = True,
    corners: str = "detected",
) -> dict[str, Any]:
    """Run the experiment, write figures into ``out_dir`` and return ``results.json``.

    Parameters
    ----------
    out_dir : path
        Output folder (``figures/`` inside it; the report is written by the caller or
        :func:`sonoptic.reproduce_report.write_report`).
    scene : Scene, optional
        Tank, water, rig, phantom (default: the article's).
    seed : int
        Simulator seed.
    poses : sequence of PhantomPose, optional
        Default: the article's 28.
    camera_size : (width, height), optional
        Render size of the cameras (default the rig's).
    fan_height : int
        Height of the fused fan images.
    methods : sequence of str
        Fusion methods scored by IoU: ``"stereo"`` (best), ``"article"`` (Eq. 8),
        ``"plane"`` (the phantom's true plane: an oracle, for reference), ``"arc"``.
    progress : callable, optional
        Called with a line per pose.
    bar : bool
        Show a tqdm progress bar on stderr.
    figures : bool
        Write the figures.
    corners : {"detected", "picked"}
        Corners the headline calibration uses: found by the detectors, or the simulator's
        exact corners plus picking noise (0.3 px, 0.1 deg, 1 cm: hand-picked done well).
        The other kind is calibrated too and scored in ``iou_by_calibration``, beside the
        exact calibration (``truth``).

    Returns
    -------
    dict
        With the keys the issue spells out (``uiqm``, ``uciqe``, ``uiqm_article``,
        ``uciqe_article``, ``cnr``, ``iou``, ``iou_article_method``, ``calibration``)
        and more (``per_pose``, ``article``, ``timing_s``, ``figures``, ``notes``).
    """
    from sonoptic.calibration.truth import rig_calibration_from_truth, rig_name_for
    from sonoptic.metrics import cnr, uciqe, uiqm
    from sonoptic.sim import ARTICLE_POSES, cnr_rois, simulate_dataset
    from sonoptic.sonar.enhance import enhance_sonar

    if corners not in ("detected", "picked"):
        raise FusionError(f"corners: expected 'detected' or 'picked', got {corners!r}")
    scene = scene or Scene()
    poses = list(ARTICLE_POSES if poses is None else poses)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rig_name = rig_name_for(scene.rig)
    timing: dict[str, float] = {}
    t_all = time.perf_counter()
    notes: list[str] = []
    pbar: Any = None
    if bar:
        import sys

        from tqdm import tqdm

        pbar = tqdm(total=2 * len(poses) + 1, desc="reproduce", unit="step", file=sys.stderr)

    def step(msg: str) -> None:
        if pbar is not None:
            pbar.set_postfix_str(msg[:40])
            pbar.update(1)
        if progress is not None:
            progress(msg)

    # ---------------------------------------------------------------- pass 1
    vals: dict[str, tuple[list[float], list[float]]] = {
        k: ([], []) for k in ("uiqm", "uciqe", "uiqm_article", "uciqe_article", "cnr")}
    data: list[_Pose] = []
    pending: list[Future[Any]] = []
    detector = ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn"))
    t_sim = t_enh = t_met = 0.0
    it = prefetch(simulate_dataset(scene, poses, seed=seed, camera_size=camera_size))
    for k in range(len(poses)):
        ts = time.perf_counter()
        fr = next(it)
        t_sim += time.perf_counter() - ts  # time waited for the simulator thread
        ts = time.perf_counter()
        enh = {n: enhance_for_reproduction(img) for n, img in fr.images.items()}
        son_enh = enhance_sonar(fr.sonar, preset="article")
        t_enh += time.perf_counter() - ts
        ts = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for n, img in fr.images.items():
                for key, fn, conv in (("uiqm", uiqm, DEFAULT_CONVENTION),
                                      ("uiqm_article", uiqm, ARTICLE_CONVENTION)):
                    vals[key][0].append(fn(img, convention=conv).uiqm)
                    vals[key][1].append(fn(enh[n], convention=conv).uiqm)
                for key, conv in (("uciqe", DEFAULT_CONVENTION),
                                  ("uciqe_article", ARTICLE_CONVENTION)):
                    vals[key][0].append(uciqe(img, convention=conv).uciqe)
                    vals[key][1].append(uciqe(enh[n], convention=conv).uciqe)
        try:
            tgt, bg = cnr_rois(fr.sonar_mask)
        except ValueError as exc:
            raise FusionError(f"poses[{k}] ({fr.pose.name!r}): no sonar CNR ROIs: {exc}"
                              ) from None
        vals["cnr"][0].append(cnr(fr.sonar.intensity, tgt, bg))
        vals["cnr"][1].append(cnr(son_enh.intensity, tgt, bg))
        t_met += time.perf_counter() - ts
        p = _Pose(k, fr.pose, fr.images, enh, fr.camera_masks, fr.sonar, son_enh,
                  fr.sonar_mask, fr.truth, _truth_plane(scene, fr.pose))
        data.append(p)
        # corner detection (mostly the sonar footprint fit) runs in worker processes
        # beside the enhancement and metrics of the next poses
        pending.append(detector.submit(_detect_views, k, fr.pose.name, fr.truth, fr.images,
                                       fr.sonar, scene.phantom))
        step(f"pose {k + 1}/{len(poses)} {fr.pose.name}")
    ts = time.perf_counter()
    try:
        views = [f.result() for f in pending]
    finally:
        detector.shutdown(cancel_futures=True)
    t_det = time.perf_counter() - ts
    timing.update(simulate=t_sim, enhance=t_enh, metrics=t_met, detect_wait=t_det)

    # ---------------------------------------------------------------- calibration
    ts = time.perf_counter()
    truth = rig_calibration_from_truth(data[0].truth, sonar=_sonar_calibration(scene),
                                       rig_name=rig_name)
    calib_nl: RigCalibration
    calib_art: RigCalibration | None = None
    calib_json: dict[str, Any]
    sizes = {n: (img.shape[1], img.shape[0]) for n, img in data[0].images.items()}
    extra_calibs: dict[str, tuple[RigCalibration, RigCalibration | None]] = {}
    picked = _picked_views(data, seed=seed)
    if corners == "picked":
        views, picked = picked, views
    calib_nl, calib_art, calib_json = _calibrate(views, scene, sizes, truth, rig_name)
    calib_json["corners"] = corners
    try:
        o_nl, o_art, o_js = _calibrate(picked, scene, sizes, truth, rig_name)
        other = "detected" if corners == "picked" else "picked"
        extra_calibs[other] = (o_nl, o_art)
        calib_json[f"with_{other}_corners"] = {
            "camera_to_sonar": o_js.get("camera_to_sonar"), "sonar": o_js.get("sonar"),
            "cameras": {c: {"rms_px": v.get("rms_px")} for c, v in
                        o_js.get("cameras", {}).items()}}
    except Exception as exc:  # noqa: BLE001 - reported, the primary result stands
        notes.append(f"calibration with the other corners failed: {exc}")
    timing["calibrate"] = time.perf_counter() - ts
    step("calibrated")

    # ---------------------------------------------------------------- pass 2: fusion
    ts = time.perf_counter()
    fig_poses = _figure_poses(data) if figures else set()
    figs: dict[int, dict[str, str]] = {}
    primary = _score(data, calib_nl, calib_art, methods, fan_height, notes, fig_poses,
                     figs, out, step)
    by_calib: dict[str, Any] = {corners: _summary(primary, methods)}
    for name, (c_nl, c_art) in extra_calibs.items():
        sub = _score(data, c_nl, c_art, [m for m in methods if m in ("stereo", "article")],
                     fan_height, notes, set(), {}, out, None)
        by_calib[name] = _summary(sub, methods)
    if "plane" in methods:  # the oracle: exact calibration and the phantom's true plane
        by_calib["truth"] = _summary(_score(data, truth, None, ["plane"], fan_height, [],
                                            set(), {}, out, None), methods)
    timing["fuse_and_score"] = time.perf_counter() - ts
    missing = sorted({n.split(":")[0].removeprefix("pose ") for n in notes
                      if "no article homography" in n})
    if missing:
        notes[:] = [n for n in notes if "no article homography" not in n]
        notes.append(f"the article calibration left {len(missing)} views out (no sonar "
                     f"corners found there), so its method is not scored on them: "
                     f"{', '.join(missing)}")
    if pbar is not None:
        pbar.close()
    rows, per_pose = primary

    def iou_block(method: str) -> dict[str, Any]:
        if not rows.get(method):
            return {"method": method, "mean": None, "rows": [],
                    "note": f"method {method!r} not available in this run"}
        t = iou_table(rows[method])
        return {"method": method, "mean": t["mean"], "rows": t["rows"],
                "by_distance": t["by_distance"], "cameras": t["cameras"],
                "calibration": corners}

    results: dict[str, Any] = {
        "uiqm": _pair(DEFAULT_CONVENTION, *vals["uiqm"]),
        "uciqe": _pair(DEFAULT_CONVENTION, *vals["uciqe"]),
        "uiqm_article": _pair(ARTICLE_CONVENTION, *vals["uiqm_article"]),
        "uciqe_article": _pair(ARTICLE_CONVENTION, *vals["uciqe_article"]),
        "cnr": _pair(None, *vals["cnr"]),
        "iou": iou_block(BEST_METHOD),
        "iou_article_method": iou_block("article"),
        "iou_other_methods": {m: iou_block(m) for m in methods if m not in (BEST_METHOD,
                                                                              "article")},
        "iou_by_calibration": by_calib,
        "calibration": calib_json,
        "article": {**{k: {s: list(v) for s, v in d.items()} for k, d in
                       ARTICLE_RESULTS.items()}, "iou": ARTICLE_IOU},
        "poses": len(poses),
        "images": len(vals["uiqm"][0]),
        "seed": int(seed),
        "rig": rig_name,
        "per_pose": per_pose,
        "notes": notes,
        "figures": {str(k): v for k, v in figs.items()},
    }
    timing["total"] = time.perf_counter() - t_all
    results["timing_s"] = timing
    return results


def _summary(scored: tuple[dict[str, list[dict[str, Any]]], list[dict[str, Any]]],
             methods: Sequence[str]) -> dict[str, Any]:
    rows, _ = scored
    return {m: (iou_table(rows[m])["mean"] if rows.get(m) else None) for m in methods
            if m in rows}


def _score(data: Sequence[_Pose], calib_nl: RigCalibration, calib_art: RigCalibration | None,
           methods: Sequence[str], fan_height: int, notes: list[str], fig_poses: set[int],
           figs: dict[int, dict[str, str]], out: Path, step: Callable[[str], None] | None
           ) -> tuple[dict[str, list[dict[str, Any]]], list[dict[str, Any]]]:
    """Fuse every pose with one calibration and score each method's IoU (Eq. 12)."""
    from sonoptic.fusion.fuser import Fuser
    from sonoptic.fusion.maps import fusion_maps
    from sonoptic.sonar.fan import fan_geometry

    fuser = Fuser(calib_nl, method="stereo", fan_height=fan_height)
    rows: dict[str, list[dict[str, Any]]] = {m: [] for m in methods}
    half = calib_nl.sonar.vertical_aperture_rad / 2

    def one(p: _Pose) -> dict[str, Any]:
        geo = fan_geometry(p.sonar.bearings_rad, p.sonar.ranges_m, height=fan_height)
        rec: dict[str, Any] = {"index": p.index, "pose": p.pose.name,
                               "distance_m": p.pose.distance_m, "depth_m": p.pose.depth_m,
                               "rotation_deg": p.pose.rotation_deg, "iou": {}}
        fit = None
        fig_maps: dict[tuple[str, str], Any] = {}
        if "stereo" in methods:
            try:
                fit = fuser.fit_stereo(p.enhanced, p.sonar)
                cos = float(fit.plane.normal @ p.plane_truth.normal)
                rec["stereo_plane"] = {
                    "normal": fit.plane.normal.tolist(), "offset_m": fit.plane.offset_m,
                    "rms_m": fit.rms_m, "inliers": fit.inliers,
                    "offset_error_m": fit.plane.offset_m - float(np.sign(cos))
                    * p.plane_truth.offset_m,
                    "normal_error_deg": math.degrees(math.acos(min(1.0, abs(cos))))}
            except FusionError as exc:
                notes.append(f"pose {p.pose.name}: stereo failed: {exc}")
        for method in methods:
            rec["iou"][method] = {}
            for cam in p.images:
                calib = calib_art if method == "article" and calib_art is not None else calib_nl
                cc = calib.camera(cam)
                common: dict[str, Any] = {"half_aperture_rad": half,
                                          "bearing_model": calib.sonar.bearing_model}
                if method == "stereo":
                    if fit is None:
                        continue
                    maps = fusion_maps(geo, cc, method="stereo", plane=fit.plane, **common)
                elif method == "plane":
                    maps = fusion_maps(geo, cc, method="plane", plane=p.plane_truth, **common)
                elif method == "arc":
                    maps = fusion_maps(geo, cc, method="arc", **common)
                elif method == "article":
                    hom = _article_homography(calib_art, cam, p)
                    if hom is None:
                        notes.append(f"pose {p.pose.name}: {cam}: no article homography for "
                                     "this view (the article calibration left it out)")
                        continue
                    maps = fusion_maps(geo, cc, method="article", homography=hom, **common)
                else:
                    raise FusionError(f"methods: unknown method {method!r}")
                score = fused_phantom_iou(maps, p.masks[cam], p.sonar_mask)
                rec["iou"][method][cam] = score["iou"]
                if p.index in fig_poses and method in ("stereo", "article"):
                    fig_maps[(method, cam)] = maps
        if p.index in fig_poses:
            from sonoptic.reproduce_report import pose_figures

            figs[p.index] = pose_figures(out / "figures", p, fig_maps, calib_nl,
                                         fit.plane if fit is not None else None)
        return rec

    # two poses at a time (SGBM, remap and the projections release the GIL)
    from concurrent.futures import ThreadPoolExecutor

    per_pose: list[dict[str, Any]] = []
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="sonoptic-fuse") as pool:
        for p, rec in zip(data, pool.map(one, data), strict=True):
            per_pose.append(rec)
            for method, cams in rec["iou"].items():
                for cam, val in cams.items():
                    rows[method].append({"distance_m": p.pose.distance_m, "camera": cam,
                                         "iou": val, "pose": p.pose.name})
            if step is not None:
                step(f"fused {p.pose.name}")
    return rows, per_pose


def _picked_views(data: Sequence[_Pose], *, seed: int, sigma_px: float = 0.3,
                  sigma_bearing_deg: float = 0.1, sigma_range_m: float = 0.01) -> list[Any]:
    """Views from the simulator's exact corners plus picking noise: the article's hand-picked
    corners (36 optical, 8 sonar) done well, for the calibration's best case."""
    from sonoptic.calibration.pipeline import CameraView, SonarView, View

    rng = np.random.default_rng([int(seed), 4242])
    views = []
    for p in data:
        v = View(p.index, p.pose.name, truth=p.truth)
        corners = p.truth["corners"]
        for cam in p.images:
            sel = [c for c in corners if c["optical"] and c["cameras"][cam]["visible"]]
            uv = np.array([c["cameras"][cam]["uv"] for c in sel], float).reshape(-1, 2)
            v.cameras[cam] = CameraView([c["id"] for c in sel],
                                        uv + rng.normal(0.0, sigma_px, uv.shape),
                                        np.full(len(sel), sigma_px), len(sel))
        ss = [c for c in corners if c["sonar"] and c["sonar_polar"]["visible"]]
        if ss:
            b = np.array([c["sonar_polar"]["bearing_rad"] for c in ss])
            r = np.array([c["sonar_polar"]["range_m"] for c in ss])
            sb = math.radians(sigma_bearing_deg)
            v.sonar = SonarView([c["id"] for c in ss], b + rng.normal(0, sb, b.shape),
                                r + rng.normal(0, sigma_range_m, r.shape),
                                np.full(len(ss), sb), np.full(len(ss), sigma_range_m))
        views.append(v)
    return views


def _figure_poses(data: Sequence[_Pose]) -> set[int]:
    """Poses drawn as figures: rotation 0 at 5 m and 6 m (the article's Fig. 11), else the
    first and the last pose."""
    want = [p.index for p in data if p.pose.rotation_deg == 0.0
            and p.pose.distance_m in (5.0, 6.0)]
    return set(want) if want else {data[0].index, data[-1].index}


def _article_homography(calib: RigCalibration | None, camera: str, p: _Pose
                        ) -> NDArray[np.float64] | None:
    """The Eq. 8 homography of the pose's own view (from the article calibration), or,
    without it, one fitted to the simulator's exact corners (the article's method with
    perfectly picked corners)."""
    if calib is not None:
        key = _homography_key(calib, camera, p)
        if key is None:  # the article calibration left this view out
            return None
        return np.asarray(calib.camera(camera).plane_homographies[key], dtype=np.float64)
    import cv2

    uv, xy = [], []
    for c in p.truth["corners"]:
        cam = c["cameras"].get(camera)
        sp = c["sonar_polar"]
        if cam and cam["visible"] and sp["visible"]:
            uv.append(cam["uv"])
            xy.append([sp["range_m"] * math.sin(sp["bearing_rad"]),
                       sp["range_m"] * math.cos(sp["bearing_rad"])])
    if len(uv) < 4:
        return None
    h, _ = cv2.findHomography(np.asarray(uv, float), np.asarray(xy, float), 0)
    return None if h is None else np.asarray(h, dtype=np.float64)
