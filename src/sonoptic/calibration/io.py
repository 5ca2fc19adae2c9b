"""Calibration files: the rig calibration YAML, ROS ``camera_info`` YAML, OpenCV FileStorage.

Rig calibration YAML (schema ``sonoptic.rig_calibration/1``)
------------------------------------------------------------
One document, every number in SI units named in its key (radians and metres; the
``*_deg`` entries are derived copies for people and are ignored when loading)::

    schema: sonoptic.rig_calibration/1
    rig: rig-3f2a9c1e            # the rig the calibration belongs to
    method: nonlinear            # or "article"
    date: '2026-12-16T18:00:00+00:00'
    software: {name: sonoptic, version: 0.1.0}
    sonar: {name: sonar, vertical_aperture_rad: 0.349, bearing_model: atan2,
            n_beams: 768, fov_rad: 2.269}
    cameras:
      camera1:
        image_width: 1920
        image_height: 1080
        camera_matrix: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
        distortion_model: plumb_bob
        dist_coeffs: [k1, k2, p1, p2, k3]
        intrinsics_sigma: {fx: .., fy: .., cx: .., cy: .., k1: .., ...}
        camera_to_sonar:           # X_sonar = rotation @ X_camera + translation_m
          rotation: [[..], [..], [..]]
          translation_m: [x, y, z]
          covariance: [[6 x 6]]    # roll, pitch, yaw [rad], tx, ty, tz [m]; or null
          rotation_deg: {roll: .., pitch: .., yaw: ..}          # derived
          sigma: {translation_m: [..], rotation_deg: {...}}     # derived
        plane_homographies: {view name: [[3 x 3]]}   # article method (Eq. 8)
    residuals: {...}             # residual statistics of the calibration
    meta: {...}                  # anything else

Loading checks the schema, every key and every value and raises
:class:`~sonoptic.calibration.model.CalibrationError` naming the file and the key; with
``expect_rig`` / ``expect_image_sizes`` it refuses, by name, a file made for another rig
or for another image size.

References
----------
.. [1] ROS ``camera_calibration_parsers``: the ``camera_info`` YAML layout.
.. [2] OpenCV ``cv::FileStorage`` (YAML) as written by the OpenCV calibration samples.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from sonoptic.calibration.model import (
    CalibrationError,
    CameraCalibration,
    CameraIntrinsics,
    Extrinsics,
    RigCalibration,
    SonarCalibration,
)

__all__ = [
    "RIG_CALIBRATION_SCHEMA",
    "load_camera_info",
    "load_intrinsics",
    "load_opencv_yaml",
    "load_rig_calibration",
    "read_text",
    "save_camera_info",
    "save_opencv_yaml",
    "save_rig_calibration",
    "to_plain",
]

#: Value of the ``schema`` key of a rig calibration file.
RIG_CALIBRATION_SCHEMA = "sonoptic.rig_calibration/1"

_DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4",
               "tx", "ty")

PathLike = str | os.PathLike[str]


def to_plain(obj: Any) -> Any:
    """``obj`` with NumPy scalars/arrays turned into Python numbers and lists (for YAML/JSON)."""
    if isinstance(obj, Mapping):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_plain(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    return obj


def _software_version() -> str:
    from sonoptic import __version__

    return __version__


# --------------------------------------------------------------------------- reading helpers
class _Reader:
    """Typed access to a parsed YAML mapping; errors name the file and the key path."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, message: str) -> CalibrationError:
        return CalibrationError(f"{self.source}: key {key!r}: {message}")

    def mapping(self, data: Any, key: str) -> Mapping[str, Any]:
        if not isinstance(data, Mapping):
            raise self.fail(key, f"expected a mapping, got {type(data).__name__} {data!r:.80}")
        return data

    def get(self, data: Mapping[str, Any], name: str, key: str) -> Any:
        if name not in data:
            raise self.fail(f"{key}.{name}" if key else name, "missing")
        return data[name]

    def number(self, value: Any, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"expected a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise self.fail(key, f"expected a finite number, got {value!r}")
        return float(value)

    def integer(self, value: Any, key: str, *, positive: bool = True) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer, got {value!r}")
        if positive and value <= 0:
            raise self.fail(key, f"expected a positive integer, got {value!r}")
        return int(value)

    def string(self, value: Any, key: str) -> str:
        if not isinstance(value, str) or not value:
            raise self.fail(key, f"expected a non-empty string, got {value!r}")
        return value

    def array(self, value: Any, key: str, shape: tuple[int, ...] | None = None
              ) -> NDArray[np.float64]:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise self.fail(key, f"expected numbers, got {value!r:.120}") from None
        if isinstance(value, str) or arr.dtype == object:
            raise self.fail(key, f"expected numbers, got {value!r:.120}")
        if shape is not None and arr.shape != shape:
            raise self.fail(key, f"expected shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise self.fail(key, f"expected finite numbers, got {arr.tolist()!r:.120}")
        return arr


def read_text(path: PathLike, what: str) -> str:
    """A calibration input file's text; a missing or unreadable file is a
    :class:`CalibrationError` naming it and what it was to be (``what``)."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationError(f"{p}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{p}: cannot read {what} file: {exc}") from None


def _load_yaml(path: PathLike, what: str) -> Any:
    p = Path(path)
    text = read_text(p, what)
    if text.startswith("%YAML"):  # OpenCV FileStorage header: YAML 1.0 directive + !!opencv
        return None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationError(f"{p}: not valid YAML: {exc}") from None


# --------------------------------------------------------------------------- rig calibration
def _intrinsics_dict(intr: CameraIntrinsics) -> dict[str, Any]:
    return {
        "image_width": intr.width,
        "image_height": intr.height,
        "camera_matrix": intr.camera_matrix.tolist(),
        "distortion_model": "plumb_bob" if intr.dist_coeffs.size == 5 else "rational_polynomial"
        if intr.dist_coeffs.size == 8 else "opencv",
        "dist_coeffs": intr.dist_coeffs.tolist(),
        "intrinsics_sigma": {k: float(v) for k, v in intr.sigma.items()},
    }


def _extrinsics_dict(ext: Extrinsics) -> dict[str, Any]:
    return {
        "rotation": ext.rotation.tolist(),
        "translation_m": ext.translation_m.tolist(),
        "covariance": None if ext.covariance is None else ext.covariance.tolist(),
        "rotation_deg": ext.rotation_deg(),
        "sigma": ext.sigma(),
    }


def rig_calibration_to_dict(calib: RigCalibration) -> dict[str, Any]:
    """The YAML document of :func:`save_rig_calibration` as a plain mapping."""
    meta = dict(calib.meta)
    date = meta.pop("date", None) or _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    version = meta.pop("software_version", None) or _software_version()
    son = calib.sonar
    cams: dict[str, Any] = {}
    for name, cam in calib.cameras.items():
        entry = _intrinsics_dict(cam.intrinsics)
        entry["camera_to_sonar"] = _extrinsics_dict(cam.camera_to_sonar)
        entry["plane_homographies"] = {str(k): np.asarray(h, dtype=np.float64).tolist()
                                       for k, h in cam.plane_homographies.items()}
        cams[name] = entry
    return to_plain({
        "schema": RIG_CALIBRATION_SCHEMA,
        "rig": calib.rig_name,
        "method": calib.method,
        "date": str(date),
        "software": {"name": "sonoptic", "version": str(version)},
        "sonar": {"name": son.name, "vertical_aperture_rad": son.vertical_aperture_rad,
                  "bearing_model": son.bearing_model, "n_beams": son.n_beams,
                  "fov_rad": son.fov_rad},
        "cameras": cams,
        "residuals": calib.residuals,
        "meta": meta,
    })


def save_rig_calibration(path: PathLike, calib: RigCalibration) -> Path:
    """Write ``calib`` as a rig calibration YAML (schema in the module notes).

    Numbers are written with Python's shortest round-trip representation, so
    :func:`load_rig_calibration` gives back the same floats.

    Returns
    -------
    Path
        The file written.
    """
    p = Path(path)
    doc = rig_calibration_to_dict(calib)
    text = ("# sonoptic rig calibration (schema sonoptic.rig_calibration/1; see "
            "docs/calibration.md)\n" + yaml.safe_dump(doc, sort_keys=False,
                                                      default_flow_style=None, width=100))
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text, encoding="utf-8")
    return p


def _parse_camera(rd: _Reader, name: str, data: Any) -> CameraCalibration:
    key = f"cameras.{name}"
    d = rd.mapping(data, key)
    w = rd.integer(rd.get(d, "image_width", key), f"{key}.image_width")
    h = rd.integer(rd.get(d, "image_height", key), f"{key}.image_height")
    k = rd.array(rd.get(d, "camera_matrix", key), f"{key}.camera_matrix", (3, 3))
    dist = rd.array(rd.get(d, "dist_coeffs", key), f"{key}.dist_coeffs").reshape(-1)
    sig_raw = d.get("intrinsics_sigma") or {}
    sig = {str(s): rd.number(v, f"{key}.intrinsics_sigma.{s}")
           for s, v in rd.mapping(sig_raw, f"{key}.intrinsics_sigma").items()}
    try:
        intr = CameraIntrinsics(k, dist, (w, h), sig)
    except CalibrationError as exc:
        raise rd.fail(key, str(exc)) from None
    ekey = f"{key}.camera_to_sonar"
    e = rd.mapping(rd.get(d, "camera_to_sonar", key), ekey)
    rot = rd.array(rd.get(e, "rotation", ekey), f"{ekey}.rotation", (3, 3))
    t = rd.array(rd.get(e, "translation_m", ekey), f"{ekey}.translation_m", (3,))
    cov_raw = e.get("covariance")
    cov = None if cov_raw is None else rd.array(cov_raw, f"{ekey}.covariance", (6, 6))
    try:
        ext = Extrinsics(rot, t, cov)
    except CalibrationError as exc:
        raise rd.fail(ekey, str(exc)) from None
    hom_raw = d.get("plane_homographies") or {}
    homs = {str(v): rd.array(m, f"{key}.plane_homographies.{v}", (3, 3))
            for v, m in rd.mapping(hom_raw, f"{key}.plane_homographies").items()}
    return CameraCalibration(name, intr, ext, homs)


def _as_size(value: Any) -> tuple[int, int]:
    w, h = value
    return int(w), int(h)


def load_rig_calibration(
    path: PathLike,
    *,
    expect_rig: str | None = None,
    expect_image_sizes: Mapping[str, tuple[int, int]] | tuple[int, int] | None = None,
) -> RigCalibration:
    """Read a rig calibration YAML written by :func:`save_rig_calibration`.

    Parameters
    ----------
    path : str or path-like
        The file.
    expect_rig : str, optional
        Refuse a file whose ``rig`` is not this one.
    expect_image_sizes : mapping of camera name to (width, height), or (width, height)
        Refuse a file whose camera (each named camera, or every camera for a single
        size) was calibrated at another image size, or lacks a named camera.

    Returns
    -------
    RigCalibration

    Raises
    ------
    CalibrationError
        Missing file, wrong schema, a missing or invalid key (named), or a file for
        another rig or image size.
    """
    src = str(path)
    rd = _Reader(src)
    data = _load_yaml(path, "rig calibration")
    top = rd.mapping(data, "")
    schema = top.get("schema")
    if schema != RIG_CALIBRATION_SCHEMA:
        raise rd.fail("schema", f"expected {RIG_CALIBRATION_SCHEMA!r}, got {schema!r}: not a "
                                "sonoptic rig calibration file")
    rig = rd.string(rd.get(top, "rig", ""), "rig")
    if expect_rig is not None and rig != expect_rig:
        raise CalibrationError(f"{src}: calibrated for rig {rig!r}, not for rig "
                               f"{expect_rig!r}: calibrate this rig or pass its own file")
    method = rd.string(rd.get(top, "method", ""), "method")
    cams_raw = rd.mapping(rd.get(top, "cameras", ""), "cameras")
    if not cams_raw:
        raise rd.fail("cameras", "no camera in the file")
    cameras = {str(n): _parse_camera(rd, str(n), c) for n, c in cams_raw.items()}
    if expect_image_sizes is not None:
        if isinstance(expect_image_sizes, Mapping):
            wanted = {str(n): _as_size(s) for n, s in expect_image_sizes.items()}
        else:
            size = _as_size(expect_image_sizes)
            wanted = {n: size for n in cameras}
        for n, size in wanted.items():
            if n not in cameras:
                raise CalibrationError(f"{src}: has no camera {n!r} (it has "
                                       f"{sorted(cameras)}) for rig {rig!r}")
            got = cameras[n].intrinsics.image_size
            if got != size:
                raise CalibrationError(
                    f"{src}: camera {n!r} was calibrated for {got[0]}x{got[1]} images, "
                    f"these are {size[0]}x{size[1]}: recalibrate at this size")
    s = rd.mapping(rd.get(top, "sonar", ""), "sonar")
    n_beams_raw = s.get("n_beams")
    fov_raw = s.get("fov_rad")
    try:
        sonar = SonarCalibration(
            name=rd.string(s.get("name", "sonar"), "sonar.name"),
            vertical_aperture_rad=rd.number(rd.get(s, "vertical_aperture_rad", "sonar"),
                                            "sonar.vertical_aperture_rad"),
            bearing_model=rd.string(s.get("bearing_model", "atan2"), "sonar.bearing_model"),
            n_beams=None if n_beams_raw is None else rd.integer(n_beams_raw, "sonar.n_beams"),
            fov_rad=None if fov_raw is None else rd.number(fov_raw, "sonar.fov_rad"))
    except CalibrationError as exc:
        raise rd.fail("sonar", str(exc)) from None
    residuals = top.get("residuals") or {}
    meta = dict(rd.mapping(top.get("meta") or {}, "meta"))
    meta["date"] = str(top.get("date", ""))
    soft = top.get("software") or {}
    if isinstance(soft, Mapping) and "version" in soft:
        meta["software_version"] = str(soft["version"])
    return RigCalibration(cameras, sonar, method, rig,
                          dict(rd.mapping(residuals, "residuals")), meta)


# --------------------------------------------------------------------------- ROS camera_info
def _ros_matrix(rows: int, cols: int, values: NDArray[np.float64]) -> dict[str, Any]:
    return {"rows": rows, "cols": cols, "data": [float(v) for v in values.reshape(-1)]}


def save_camera_info(path: PathLike, intrinsics: CameraIntrinsics, *,
                     camera_name: str = "camera") -> Path:
    """Write a ROS ``camera_info`` YAML (``camera_calibration_parsers`` layout).

    ``rectification_matrix`` is the identity and ``projection_matrix`` ``[K | 0]`` (a
    monocular camera).
    """
    k = intrinsics.camera_matrix
    d = intrinsics.dist_coeffs
    proj = np.zeros((3, 4))
    proj[:, :3] = k
    doc = {
        "image_width": intrinsics.width,
        "image_height": intrinsics.height,
        "camera_name": camera_name,
        "camera_matrix": _ros_matrix(3, 3, k),
        "distortion_model": "plumb_bob" if d.size == 5 else "rational_polynomial",
        "distortion_coefficients": _ros_matrix(1, d.size, d),
        "rectification_matrix": _ros_matrix(3, 3, np.eye(3)),
        "projection_matrix": _ros_matrix(3, 4, proj),
    }
    p = Path(path)
    p.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100),
                 encoding="utf-8")
    return p


def _ros_read_matrix(rd: _Reader, top: Mapping[str, Any], name: str,
                     shape: tuple[int, int] | None) -> NDArray[np.float64]:
    m = rd.mapping(rd.get(top, name, ""), name)
    rows = rd.integer(rd.get(m, "rows", name), f"{name}.rows")
    cols = rd.integer(rd.get(m, "cols", name), f"{name}.cols")
    data = rd.array(rd.get(m, "data", name), f"{name}.data").reshape(-1)
    if data.size != rows * cols:
        raise rd.fail(f"{name}.data", f"expected rows x cols = {rows * cols} values, "
                                      f"got {data.size}")
    if shape is not None and (rows, cols) != shape:
        raise rd.fail(name, f"expected {shape[0]} x {shape[1]}, got {rows} x {cols}")
    return data.reshape(rows, cols)


def _parse_camera_info(rd: _Reader, data: Any) -> tuple[CameraIntrinsics, str]:
    top = rd.mapping(data, "")
    w = rd.integer(rd.get(top, "image_width", ""), "image_width")
    h = rd.integer(rd.get(top, "image_height", ""), "image_height")
    k = _ros_read_matrix(rd, top, "camera_matrix", (3, 3))
    d = _ros_read_matrix(rd, top, "distortion_coefficients", None).reshape(-1)
    model = top.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial"):
        raise rd.fail("distortion_model", f"expected 'plumb_bob' or 'rational_polynomial' "
                                          f"(OpenCV's pinhole model), got {model!r}")
    try:
        intr = CameraIntrinsics(k, d, (w, h))
    except CalibrationError as exc:
        raise rd.fail("camera_matrix", str(exc)) from None
    return intr, str(top.get("camera_name", "camera"))


def load_camera_info(path: PathLike) -> tuple[CameraIntrinsics, str]:
    """Read a ROS ``camera_info`` YAML: ``(intrinsics, camera_name)``."""
    rd = _Reader(str(path))
    data = _load_yaml(path, "camera_info")
    return _parse_camera_info(rd, data)


# --------------------------------------------------------------------------- OpenCV YAML
def save_opencv_yaml(path: PathLike, intrinsics: CameraIntrinsics, *,
                     camera_to_sonar: Extrinsics | None = None,
                     camera_name: str | None = None) -> Path:
    """Write an OpenCV FileStorage YAML (``cv::FileStorage``): ``image_width``,
    ``image_height``, ``camera_matrix``, ``distortion_coefficients`` and, when given,
    ``camera_to_sonar_rotation`` / ``camera_to_sonar_translation`` (``X_s = R X_c + t``)."""
    import cv2

    p = Path(path)
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
    try:
        if camera_name is not None:
            fs.write("camera_name", camera_name)
        fs.write("image_width", int(intrinsics.width))
        fs.write("image_height", int(intrinsics.height))
        fs.write("camera_matrix", intrinsics.camera_matrix)
        fs.write("distortion_coefficients", intrinsics.dist_coeffs.reshape(1, -1))
        if camera_to_sonar is not None:
            fs.write("camera_to_sonar_rotation", camera_to_sonar.rotation)
            fs.write("camera_to_sonar_translation", camera_to_sonar.translation_m.reshape(3, 1))
    finally:
        fs.release()
    return p


def load_opencv_yaml(path: PathLike) -> tuple[CameraIntrinsics, Extrinsics | None]:
    """Read an OpenCV FileStorage YAML written by :func:`save_opencv_yaml` (or by OpenCV's
    calibration samples: ``camera_matrix`` and ``distortion_coefficients``).

    Returns ``(intrinsics, camera_to_sonar or None)``.
    """
    import cv2

    src = str(path)
    if not Path(src).is_file():
        raise CalibrationError(f"{src}: no such OpenCV YAML file")
    try:
        fs = cv2.FileStorage(src, cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise CalibrationError(f"{src}: not an OpenCV FileStorage file: {exc}") from None
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{src}: not an OpenCV FileStorage file")

        def node(name: str, *, required: bool = True) -> Any:
            n = fs.getNode(name)
            if n.empty():
                if required:
                    raise CalibrationError(f"{src}: key {name!r}: missing")
                return None
            return n

        def integer(name: str) -> int:
            v = node(name).real()
            if not math.isfinite(v) or v <= 0 or v != int(v):
                raise CalibrationError(f"{src}: key {name!r}: expected a positive integer, "
                                       f"got {v!r}")
            return int(v)

        def matrix(name: str, *, required: bool = True) -> NDArray[np.float64] | None:
            n = node(name, required=required)
            if n is None:
                return None
            m = n.mat()
            if m is None:
                raise CalibrationError(f"{src}: key {name!r}: expected an opencv-matrix")
            return np.asarray(m, dtype=np.float64)

        w, h = integer("image_width"), integer("image_height")
        k = matrix("camera_matrix")
        d = matrix("distortion_coefficients")
        if d is None:
            d = matrix("dist_coeffs")
        assert k is not None and d is not None
        try:
            intr = CameraIntrinsics(k, d.reshape(-1), (w, h))
        except CalibrationError as exc:
            raise CalibrationError(f"{src}: {exc}") from None
        r = matrix("camera_to_sonar_rotation", required=False)
        t = matrix("camera_to_sonar_translation", required=False)
        ext = None
        if r is not None and t is not None:
            try:
                ext = Extrinsics(r, t.reshape(-1))
            except CalibrationError as exc:
                raise CalibrationError(f"{src}: camera_to_sonar: {exc}") from None
        return intr, ext
    finally:
        fs.release()


def load_intrinsics(path: PathLike) -> dict[str, CameraIntrinsics]:
    """Camera intrinsics from any calibration file sonoptic reads.

    A rig calibration YAML gives every camera by name; a ROS ``camera_info`` YAML gives
    one camera under its ``camera_name``; an OpenCV FileStorage YAML gives one camera
    under its ``camera_name`` (``"camera"`` when it has none).
    """
    src = str(path)
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"{src}: no such intrinsics file")
    head = p.read_text(encoding="utf-8", errors="replace")[:64]
    if head.startswith("%YAML"):
        import cv2

        intr, _ = load_opencv_yaml(path)
        fs = cv2.FileStorage(src, cv2.FILE_STORAGE_READ)
        try:
            n = fs.getNode("camera_name")
            name = n.string() if not n.empty() else "camera"
        finally:
            fs.release()
        return {name or "camera": intr}
    data = _load_yaml(path, "intrinsics")
    if isinstance(data, Mapping) and data.get("schema") == RIG_CALIBRATION_SCHEMA:
        rig = load_rig_calibration(path)
        return {n: c.intrinsics for n, c in rig.cameras.items()}
    if isinstance(data, Mapping) and "camera_matrix" in data:
        intr, name = _parse_camera_info(_Reader(src), data)
        return {name: intr}
    raise CalibrationError(f"{src}: not an intrinsics file: expected a sonoptic rig "
                           "calibration, a ROS camera_info YAML or an OpenCV FileStorage YAML")
