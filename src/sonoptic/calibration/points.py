"""Hand-picked calibration points: a CSV or JSON file of corner observations.

CSV (header required, ``#`` comments and blank lines allowed)::

    frame,sensor,id,u_px,v_px,bearing_deg,range_m
    0,camera1,n11,1012.4,455.1,,
    0,sonar,f0,,,-9.42,4.623

* ``frame``: frame index in the dataset (``frames[].index`` of the manifest);
* ``sensor``: a camera name of the rig (``camera1``) or the sonar's name (``sonar``);
* ``id``: the corner id (``n<r><c>`` plate-grid node, ``f0..f3`` outer corner);
* cameras fill ``u_px, v_px`` (column, row; pixel centres at integers), the sonar
  ``bearing_deg`` (positive to the right) and ``range_m``; optional columns
  ``sigma_px``, ``sigma_bearing_deg``, ``sigma_range_m`` give uncertainties.

JSON: a list of objects with the same keys (or ``{"points": [...]}``).
A bad line raises :class:`~sonoptic.calibration.model.CalibrationError` naming the file
and the line (CSV) or entry (JSON).
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sonoptic.calibration.io import read_text
from sonoptic.calibration.model import CalibrationError

__all__ = ["PickedPoint", "read_points", "write_points"]

_ID = re.compile(r"^(n\d+|f[0-3])$")
COLUMNS = ("frame", "sensor", "id", "u_px", "v_px", "bearing_deg", "range_m")


@dataclass(frozen=True)
class PickedPoint:
    """One observation: a corner seen by a camera (u, v) or by the sonar (bearing, range)."""

    frame: int
    sensor: str
    id: str
    u_px: float | None = None
    v_px: float | None = None
    bearing_deg: float | None = None
    range_m: float | None = None
    sigma_px: float | None = None
    sigma_bearing_deg: float | None = None
    sigma_range_m: float | None = None

    @property
    def is_sonar(self) -> bool:
        return self.bearing_deg is not None


def _num(where: str, key: str, value: Any, *, positive: bool = False) -> float | None:
    if value is None or (isinstance(value, str) and value.strip() == ""):
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: {key} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise CalibrationError(f"{where}: {key} must be finite, got {value!r}")
    if positive and x <= 0:
        raise CalibrationError(f"{where}: {key} must be > 0, got {value!r}")
    return x


def _point(where: str, row: dict[str, Any], sonar_name: str | None) -> PickedPoint:
    for k in ("frame", "sensor", "id"):
        if row.get(k) in (None, ""):
            raise CalibrationError(f"{where}: missing {k!r}")
    try:
        frame = int(str(row["frame"]).strip())
    except ValueError:
        raise CalibrationError(f"{where}: frame must be an integer index, got "
                               f"{row['frame']!r}") from None
    if frame < 0:
        raise CalibrationError(f"{where}: frame must be >= 0, got {frame}")
    sensor = str(row["sensor"]).strip()
    cid = str(row["id"]).strip()
    if not _ID.match(cid):
        raise CalibrationError(f"{where}: id must look like n<r><c> or f0..f3, got {cid!r}")
    u, v = _num(where, "u_px", row.get("u_px")), _num(where, "v_px", row.get("v_px"))
    b = _num(where, "bearing_deg", row.get("bearing_deg"))
    r = _num(where, "range_m", row.get("range_m"), positive=True)
    cam = u is not None or v is not None
    son = b is not None or r is not None
    if cam == son:
        raise CalibrationError(f"{where}: give either u_px and v_px (camera) or bearing_deg "
                               "and range_m (sonar), not both or neither")
    if cam and (u is None or v is None):
        raise CalibrationError(f"{where}: a camera point needs both u_px and v_px")
    if son and (b is None or r is None):
        raise CalibrationError(f"{where}: a sonar point needs both bearing_deg and range_m")
    if son and sonar_name is not None and sensor != sonar_name:
        raise CalibrationError(f"{where}: bearing/range given for sensor {sensor!r}, "
                               f"but the sonar is {sonar_name!r}")
    return PickedPoint(frame, sensor, cid, u, v, b, r,
                       _num(where, "sigma_px", row.get("sigma_px"), positive=True),
                       _num(where, "sigma_bearing_deg", row.get("sigma_bearing_deg"),
                            positive=True),
                       _num(where, "sigma_range_m", row.get("sigma_range_m"), positive=True))


def read_points(path: str | os.PathLike[str], *, sonar_name: str | None = None
                ) -> list[PickedPoint]:
    """Read a hand-picked points file (CSV or JSON, see the module notes)."""
    p = Path(path)
    text = read_text(p, "points")
    out: list[PickedPoint] = []
    if p.suffix.lower() == ".json" or text.lstrip().startswith(("[", "{")):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CalibrationError(f"{p}: line {exc.lineno}: not valid JSON: {exc.msg}") from None
        if isinstance(data, dict):
            data = data.get("points")
        if not isinstance(data, list):
            raise CalibrationError(f"{p}: expected a list of points (or {{'points': [...]}})")
        for k, row in enumerate(data):
            if not isinstance(row, dict):
                raise CalibrationError(f"{p}: entry {k}: expected an object, got {row!r}")
            out.append(_point(f"{p}: entry {k}", row, sonar_name))
    else:
        lines = [(n + 1, ln) for n, ln in enumerate(text.splitlines())
                 if ln.strip() and not ln.lstrip().startswith("#")]
        if not lines:
            raise CalibrationError(f"{p}: no points")
        header_no, header = lines[0]
        names = [h.strip() for h in next(csv.reader([header]))]
        missing = [c for c in ("frame", "sensor", "id") if c not in names]
        if missing:
            raise CalibrationError(f"{p}: line {header_no}: header must name the columns "
                                   f"{list(COLUMNS)}; missing {missing}")
        for n, ln in lines[1:]:
            cells = next(csv.reader([ln]))
            if len(cells) != len(names):
                raise CalibrationError(f"{p}: line {n}: expected {len(names)} columns, got "
                                       f"{len(cells)}: {ln!r}")
            out.append(_point(f"{p}: line {n}", dict(zip(names, cells, strict=True)),
                              sonar_name))
    if not out:
        raise CalibrationError(f"{p}: no points")
    return out


def write_points(path: str | os.PathLike[str], points: list[PickedPoint]) -> Path:
    """Write points as CSV (the format :func:`read_points` reads)."""
    p = Path(path)
    cols = list(COLUMNS) + ["sigma_px", "sigma_bearing_deg", "sigma_range_m"]
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for pt in points:
            w.writerow(["" if getattr(pt, c) is None else getattr(pt, c) for c in cols])
    return p
