"""Cramer-Rao lower bound of the optical corners' positions on a simulated dataset.

    python benchmarks/bound_optical_corners.py DATASET [--frames N] [--stride K] [--out F.json]

For every view (pose x camera) of a dataset written by ``sonoptic simulate`` the scene is
rendered again without noise (:func:`sonoptic.sim.optical.render_camera`, ``noise=False``,
the linear image before encoding), and four more times with the phantom's grid lines moved
in the target plane by ``EPS_M`` (even / odd lines along u, then along v: lines two apart
never overlap in the image, so every pixel's change belongs to one line). That gives the
exact derivative of the expected image with respect to every grid line's position -- the
lighting, the veil, the vignetting and the forward-scatter blur of the renderer included.

Parameters: every grid line gets a shift and a tilt in the target plane (two parameters:
straight lines, as the detector fits them in turbid blur); the frame band's two edges
(outer edge and the first plate edge, 4.5 cm apart) share them (the detector knows the
band's width). A corner is the crossing of its two lines; its image covariance is
``J C J^T`` with ``C`` the lines' covariance at the node and ``J`` the plane -> pixel
Jacobian there. Per-pixel noise is the simulator's: per channel independent Gaussian of
variance ``shot * linear + read**2`` (plus the information in its mean dependence,
``shot**2 / (2 var**2)``), plus 8-bit (and 4096-level) quantisation mapped to linear light.

Bounds per corner (``rms = sqrt(trace(cov))``, the quantity the benchmark's RMS
averages):

``known``
    Everything but the line positions known (colours, lighting, veil, blur), every pixel
    of the image used: the information limit of the frame itself.
``known_win``
    The same in the detector's profile windows only (``+-cap`` across a line, a gap of
    ``margin`` from the crossing lines; ``cap``, ``margin`` as ``detect_optical_corners``
    sets them from the true blur: ``min(max(3 blur, 0.12 plate), 0.4 plate)`` and
    ``min(max(2.5 blur, 0.08 plate), 0.3 plate)``).
``free`` (and variants)
    The detector's windows, and per profile strip (a sixth of a plate along the line, as
    the detector samples) free nuisance parameters as in the detector's lit model: per
    channel a level, a ramp across the line, each edge's amplitude and its lighting-slope
    term ``sigma (z Phi(z) + phi(z))``; and the strip's blur. What an unbiased estimator
    with the detector's model and windows can reach at best. Variants: the strip's blur
    known (``free_blur_known``), no lighting-slope terms (``free_unlit``, the constant
    model), levels and amplitudes only (``free_levels_only``).
``det``
    The detector's model: ``free_unlit`` below its lit model's blur (``_RAMP_ABOVE``,
    12 px, median over the view), ``free`` from it on.
``known_pose``
    ``known`` with the lines tied by the phantom's pose (6 dof; the intrinsics and the
    distortion known, as they are shared by every view of a calibration).

Prints per dataset, over the benchmark's corners "visible in the water" (geometric
visibility and :func:`sonoptic.calibration.optical_lowcontrast.corner_visibility` >=
``--min-visibility``, default ``ROSE_K``, on the stored frame), the fraction of corners
whose bound is <= 0.3 px and <= 0.15 px, the RMS of the bound, and the same per pose
distance and per class (interior / border / frame corners).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent.parent / "src"))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402
from scipy.special import ndtr  # noqa: E402

from sonoptic.calibration.optical_corners import _RAMP_ABOVE  # noqa: E402
from sonoptic.calibration.optical_lowcontrast import ROSE_K, corner_visibility  # noqa: E402
from sonoptic.sim.config import from_mapping  # noqa: E402
from sonoptic.sim.geometry import (  # noqa: E402
    PhantomPlacement,
    camera_pose,
    place_phantom,
    project_camera,
)
from sonoptic.sim.optical import camera_rays, render_camera  # noqa: E402
from sonoptic.sim.scene import Camera, PhantomPose, Scene  # noqa: E402

F64 = NDArray[np.float64]
#: Plane shift of a grid line for the finite difference (m): ~0.1 px at 3 m.
EPS_M = 2e-4
_SQ2PI = np.sqrt(2 * np.pi)
#: The per-strip nuisance sets: all of the detector's lit model free, then with the
#: strip's blur known, then without the lighting-slope terms (the constant-level model).
_FREE = {"free": (), "free_blur_known": ("blur",), "free_unlit": ("lit",),
         "free_levels_only": ("lit", "blur", "ramp")}
_BOUNDS = ("known_pose", "known", "known_win", "det", *_FREE)


def _moved(pl: PhantomPlacement, scene: Scene, axis: int, idx: list[int]) -> PhantomPlacement:
    """The placement with breaks ``idx`` along ``axis`` (0: u, 1: v) moved by EPS_M."""
    out = place_phantom(pl.phantom, pl.pose, scene.rig)
    name = "breaks_u" if axis == 0 else "breaks_v"
    b = getattr(pl, name).copy()
    b[idx] += EPS_M
    out.__dict__[name] = b  # cached_property: the renderer reads the instance dict
    return out


def _plane_coords(cam: Camera, scene: Scene, pl: PhantomPlacement, box: tuple[int, int, int, int]
                  ) -> tuple[F64, F64, F64]:
    """Plane coordinates (u, v) and camera distance of every pixel centre of ``box``."""
    r0, r1, c0, c1 = box
    pose = camera_pose(scene.rig, cam)
    rays = camera_rays(cam)[r0:r1, c0:c1].astype(np.float64)
    dirs = rays @ pose.rotation.T
    o = pose.translation
    n = pl.n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((pl.centre - o) @ n) / (dirs @ n)
    p = o + dirs * t[..., None]
    rel = p - pl.centre
    return rel @ pl.u, rel @ pl.v, t * np.linalg.norm(dirs, axis=-1)


def _jacobian(cam: Camera, scene: Scene, pl: PhantomPlacement, uv: F64) -> F64:
    """d(pixel) / d(plane u, v) at plane point ``uv`` (2 x 2)."""
    pose = camera_pose(scene.rig, cam)
    e = 1e-4
    pts = np.array([uv, uv + [e, 0], uv + [0, e]])
    q, _ = project_camera(pl.to_world(pts), cam, pose)
    return np.stack([(q[1] - q[0]) / e, (q[2] - q[0]) / e], axis=1)


def view_bound(scene: Scene, pose: PhantomPose, cam: Camera) -> dict[str, dict[str, float]]:
    """Per corner id: every bound's RMS (px), the blur (px) and the plate size (px)."""
    pl = place_phantom(scene.phantom, pose, scene.rig)
    water = scene.water
    base = render_camera(cam, scene.rig, scene.tank, water, pl, noise=False, keep_linear=True)
    lin0 = np.asarray(base.linear, dtype=np.float64)
    bu, bv = pl.breaks_u, pl.breaks_v
    nb = bu.size
    plate = scene.phantom.plate_size_m
    # derivative images of the four sets; each changed pixel belongs to its nearest line
    sets = [(0, list(range(0, nb, 2))), (0, list(range(1, nb, 2))),
            (1, list(range(0, nb, 2))), (1, list(range(1, nb, 2)))]
    ders = []
    for axis, idx in sets:
        r = render_camera(cam, scene.rig, scene.tank, water, _moved(pl, scene, axis, idx),
                          noise=False, keep_linear=True)
        ders.append((np.asarray(r.linear, dtype=np.float64) - lin0) / EPS_M)
    changed = np.zeros(lin0.shape[:2], bool)
    for d in ders:
        changed |= np.abs(d).sum(axis=-1) > 0
    if not changed.any():
        return {}
    ys, xs = np.nonzero(changed)
    box = (int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1)
    r0, r1, c0, c1 = box
    pu, pv, dist = _plane_coords(cam, scene, pl, box)
    ders = [d[r0:r1, c0:c1] for d in ders]
    lin = lin0[r0:r1, c0:c1]
    # noise: shot + read in linear light (+ its mean dependence), quantisation mapped back
    var = cam.shot_noise * np.maximum(lin, 0) + cam.read_noise ** 2
    g = cam.gamma
    enc = np.clip(lin, 1e-6, 1) ** (1 / g)
    var_q = (g * enc ** (g - 1)) ** 2 / (12 * 255.0 ** 2) + 1 / (12 * 4095.0 ** 2)
    wgt = 1 / (var + var_q) + 0.5 * cam.shot_noise ** 2 / (var + var_q) ** 2
    sigma_px = cam.fx * water.forward_scatter_mrad_per_m * 1e-3 * dist
    # metres per pixel across u and v
    gu = np.hypot(*np.gradient(pu))
    gv = np.hypot(*np.gradient(pv))
    # groups: the frame bands (two edges with one shift and tilt) and the plate lines
    groups: list[tuple[int, list[int]]] = []
    for axis in (0, 1):
        groups += [(axis, [0, 1])] + [(axis, [k]) for k in range(2, nb - 2)] + [
            (axis, [nb - 2, nb - 1])]
    gid = {(axis, k): gi for gi, (axis, ks) in enumerate(groups) for k in ks}
    ng = len(groups)
    # per group: d(image)/d(shift) (H, W, 3), its pixels
    colv: list[F64] = []
    for axis, ks in groups:
        acc = np.zeros_like(lin)
        for k in ks:
            d = ders[2 * axis + (k % 2)]
            same = sets[2 * axis + (k % 2)][1]
            coord = pu if axis == 0 else pv
            brk = bu if axis == 0 else bv
            near = np.argmin(np.abs(coord[..., None] - brk[same]), axis=-1)
            acc += np.where((np.asarray(same)[near] == k)[..., None], d, 0.0)
        colv.append(acc)
    # ---- known: every pixel, joint Fisher over all groups (shift, tilt)
    fis = np.zeros((2 * ng, 2 * ng))
    for r in range(0, r1 - r0, 64):
        sl = slice(r, r + 64)
        cols = []
        for gi, (axis, _ks) in enumerate(groups):
            t = (pv if axis == 0 else pu)[sl] / plate
            cols += [colv[gi][sl], colv[gi][sl] * t[..., None]]
        a = np.stack([c.ravel() for c in cols], axis=1)
        fis += a.T @ (a * wgt[sl].ravel()[:, None])
    active = np.flatnonzero(np.diag(fis) > 0)
    cov_known = np.full((2 * ng, 2 * ng), np.nan)
    if active.size:
        cov_known[np.ix_(active, active)] = np.linalg.pinv(fis[np.ix_(active, active)])
    # ---- windows of the detector and free nuisance, per strip
    plate_px = plate / np.median(np.concatenate([gu[changed[r0:r1, c0:c1]],
                                                 gv[changed[r0:r1, c0:c1]]]))
    blur_med = float(np.median(sigma_px[changed[r0:r1, c0:c1]]))
    cap0 = float(np.clip(0.12 * plate_px, 4.0, 12.0))
    margin0 = float(np.clip(0.08 * plate_px, 3.0, 9.0))
    cap = min(max(cap0, 3.0 * blur_med), 0.4 * plate_px)
    margin = min(max(margin0, 2.5 * blur_med), 0.3 * plate_px)
    spacing = max(4.0, plate_px / 6)
    info_w = np.zeros((ng, 2, 2))
    info_f = {k: np.zeros((ng, 2, 2)) for k in _FREE}
    for gi, (axis, ks) in enumerate(groups):
        coord, brk, gn = (pu, bu, gu) if axis == 0 else (pv, bv, gv)
        other, obrk, go = (pv, bv, gv) if axis == 0 else (pu, bu, gu)
        nrm = [(coord - brk[k]) / gn for k in ks]              # signed px from each edge
        inwin = np.min(np.abs(np.stack(nrm)), axis=0) <= cap
        # the gap from the crossing plate lines (the frame's outer edges are crossed
        # only at the outer corners)
        dcross = np.min(np.abs(other[..., None] - obrk[1:-1]), axis=-1) / go
        ok = inwin & (dcross >= margin) & (np.abs(colv[gi]).sum(-1) > 0)
        if ok.sum() < 10:
            continue
        tpx = (other / go)[ok]
        strip = np.floor((tpx - tpx.min()) / spacing).astype(np.int64)
        dd = colv[gi][ok]                                       # (P, 3)
        tt = (other[ok] / plate)
        ww = wgt[ok]
        zs = [(n[ok] / sigma_px[ok]) for n in nrm]
        sg = sigma_px[ok]
        for s in np.unique(strip):
            m = strip == s
            if m.sum() < 5:
                continue
            d_s, w_s = dd[m], ww[m]
            npix = int(m.sum())
            # interest columns (rows = pixel x channel)
            x_int = np.stack([d_s.ravel(), (d_s * tt[m][:, None]).ravel()], axis=1)
            # nuisance: per channel level, ramp, and per edge amplitude + lit slope;
            # one blur
            nui, kind = [], []
            ramp = nrm[0][ok][m] / max(cap, 1.0)
            for c in range(3):
                e_c = np.zeros((npix, 3))
                e_c[:, c] = 1.0
                nui += [e_c.ravel(), (e_c * ramp[:, None]).ravel()]
                kind += ["level", "ramp"]
                for z in zs:
                    zz = z[m]
                    phi = np.exp(-0.5 * zz * zz) / _SQ2PI
                    big = ndtr(zz)
                    nui.append((e_c * big[:, None]).ravel())
                    nui.append((e_c * (sg[m] / max(cap, 1.0) * (zz * big + phi))[:, None]
                                ).ravel())
                    kind += ["amplitude", "lit"]
            zsum = sum(z[m] for z in zs) / len(zs)
            nui.append((d_s * zsum[:, None]).ravel())
            kind.append("blur")
            x_nui = np.stack(nui, axis=1)
            wr = w_s.ravel()
            a_ii = x_int.T @ (x_int * wr[:, None])
            info_w[gi] += a_ii
            a_in = x_int.T @ (x_nui * wr[:, None])
            a_nn = x_nui.T @ (x_nui * wr[:, None])
            for name, drop in _FREE.items():
                keep = np.array([k not in drop for k in kind])
                b_in, b_nn = a_in[:, keep], a_nn[np.ix_(keep, keep)]
                info_f[name][gi] += a_ii - b_in @ np.linalg.pinv(b_nn, rcond=1e-10) @ b_in.T
    # ---- known_pose: the grid lines tied by the phantom's pose (6 dof; intrinsics and
    # distortion known, as they are shared by every view of a calibration)
    jl, gc = _pose_jacobians(cam, scene, pl, groups)
    f6 = jl.T @ fis @ jl
    try:
        cov6 = np.linalg.inv(f6)
    except np.linalg.LinAlgError:
        cov6 = np.full((6, 6), np.nan)
    out: dict[str, dict[str, float]] = {}
    ids = _corner_ids(pl)
    for cid, (iu, iv, uv) in ids.items():
        gu_, gv_ = gid[(0, iu)], gid[(1, iv)]
        jac = _jacobian(cam, scene, pl, uv)
        row: dict[str, float] = {"blur_px": float(cam.fx * water.forward_scatter_mrad_per_m
                                                  * 1e-3 * np.linalg.norm(
                                                      camera_pose(scene.rig, cam).to_sensor(
                                                          pl.to_world(uv[None]))[0])),
                                 "plate_px": float(plate_px), "cap_px": cap,
                                 "margin_px": margin}
        # the u offset of the u line at the node's v, the v offset of the v line at its u
        gvec_u = np.array([1.0, uv[1] / plate])
        gvec_v = np.array([1.0, uv[0] / plate])
        sel = [2 * gu_, 2 * gu_ + 1, 2 * gv_, 2 * gv_ + 1]
        cmat = cov_known[np.ix_(sel, sel)]
        gmat = np.zeros((2, 4))
        gmat[0, :2] = gvec_u
        gmat[1, 2:] = gvec_v
        c_uv = gmat @ cmat @ gmat.T
        row["known"] = _rms(jac, c_uv)
        g6 = gc[cid]
        c6 = g6 @ cov6 @ g6.T
        row["known_pose"] = float(np.sqrt(max(np.trace(c6), 0.0))) if np.all(
            np.isfinite(c6)) else float("inf")
        for name, inf in (("known_win", info_w), *info_f.items()):
            c2 = np.full((2, 2), np.inf)
            try:
                cu = gvec_u @ np.linalg.inv(inf[gu_]) @ gvec_u
                cv = gvec_v @ np.linalg.inv(inf[gv_]) @ gvec_v
                if cu > 0 and cv > 0:
                    c2 = np.diag([cu, cv])
            except np.linalg.LinAlgError:
                pass
            row[name] = _rms(jac, c2)
        # the detector's model: constant levels below its lit model's blur, lit above
        row["det"] = row["free_unlit"] if blur_med < _RAMP_ABOVE else row["free"]
        out[cid] = row
    return out


def _rigid(pl: PhantomPlacement, uv: F64, d: F64) -> F64:
    """World points of plane points ``uv`` after a small rigid motion ``d`` of the
    phantom (rotation vector about its centre, rad, then translation, m)."""
    x = pl.to_world(uv)
    return x + np.cross(d[:3], x - pl.centre) + d[3:]


def _pose_jacobians(cam: Camera, scene: Scene, pl: PhantomPlacement,
                    groups: list[tuple[int, list[int]]]
                    ) -> tuple[F64, dict[str, F64]]:
    """d(line shift, tilt) / d(pose) for every group (2 ng x 6), and d(corner pixel) /
    d(pose) (2 x 6) for every corner id: the image lines of the moved phantom, expressed
    as in-plane shifts and tilts of the lines of the unmoved one."""
    pose = camera_pose(scene.rig, cam)
    plate = scene.phantom.plate_size_m
    h = scene.phantom.frame_size_m / 2
    steps = np.r_[np.full(3, 1e-4), np.full(3, 1e-4)]
    jl = np.zeros((2 * len(groups), 6))
    t = np.linspace(-h, h, 41)
    for gi, (axis, ks) in enumerate(groups):
        b = (pl.breaks_u if axis == 0 else pl.breaks_v)[ks[0]]
        uv = (np.stack([np.full_like(t, b), t], 1) if axis == 0
              else np.stack([t, np.full_like(t, b)], 1))
        q0, _ = project_camera(_rigid(pl, uv, np.zeros(6)), cam, pose)
        # plane -> pixel Jacobians along the line
        e = 1e-5
        qu, _ = project_camera(_rigid(pl, uv + [e, 0], np.zeros(6)), cam, pose)
        qv, _ = project_camera(_rigid(pl, uv + [0, e], np.zeros(6)), cam, pose)
        a = np.stack([(qu - q0) / e, (qv - q0) / e], axis=2)          # (T, 2, 2)
        design = np.stack([np.ones_like(t), t / plate], axis=1)
        for k in range(6):
            d = np.zeros(6)
            d[k] = steps[k]
            q1, _ = project_camera(_rigid(pl, uv, d), cam, pose)
            duv = np.linalg.solve(a, (q1 - q0)[..., None])[..., 0] / steps[k]
            across = duv[:, axis]
            jl[2 * gi:2 * gi + 2, k] = np.linalg.lstsq(design, across, rcond=None)[0]
    gc = {}
    for cid, (_iu, _iv, uv) in _corner_ids(pl).items():
        q0, _ = project_camera(_rigid(pl, uv[None], np.zeros(6)), cam, pose)
        g = np.zeros((2, 6))
        for k in range(6):
            d = np.zeros(6)
            d[k] = steps[k]
            q1, _ = project_camera(_rigid(pl, uv[None], d), cam, pose)
            g[:, k] = (q1 - q0)[0] / steps[k]
        gc[cid] = g
    return jl, gc


def _rms(jac: F64, c_uv: F64) -> float:
    if not np.all(np.isfinite(c_uv)):
        return float("inf")
    c = jac @ c_uv @ jac.T
    return float(np.sqrt(max(np.trace(c), 0.0)))


def _corner_ids(pl: PhantomPlacement) -> dict[str, tuple[int, int, F64]]:
    """Corner id -> (u-line index, v-line index, plane uv) as the simulator names them."""
    from sonoptic.sim.dataset import corner_table

    out = {}
    for c in corner_table(pl):
        if not c.get("optical", True):
            continue
        uv = np.asarray(c["uv"], dtype=np.float64)
        out[c["id"]] = (int(np.argmin(np.abs(pl.breaks_u - uv[0]))),
                        int(np.argmin(np.abs(pl.breaks_v - uv[1]))), uv)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--min-visibility", type=float, default=ROSE_K)
    ap.add_argument("--out", default=None, help="write every corner's figures (JSON)")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args()
    root = Path(a.dataset)
    m = json.loads((root / "manifest.json").read_text())
    scene = from_mapping(Scene, m["scene"])
    rows: list[dict[str, Any]] = []
    for fr in m["frames"][:a.frames][::a.stride]:
        pose = from_mapping(PhantomPose, fr["pose"])
        for cam in scene.rig.cameras:
            t0 = time.time()
            bound = view_bound(scene, pose, cam)
            img = cv2.imread(str(root / fr["files"][cam.name]))[..., ::-1].copy()
            truth = {c["id"]: c for c in fr["truth"]["corners"]}
            wvis = corner_visibility(img, {c["id"]: c["cameras"][cam.name]["uv"]
                                           for c in truth.values() if c["optical"]},
                                     scene.phantom)
            for cid, b in bound.items():
                tc = truth.get(cid)
                if tc is None or not tc["cameras"][cam.name]["visible"]:
                    continue
                rows.append({"frame": fr["index"], "camera": cam.name, "id": cid,
                             "distance_m": float(fr["pose"]["distance_m"]),
                             "cnr": float(wvis.get(cid, 0.0)),
                             "in_water": bool(wvis.get(cid, 0.0) >= a.min_visibility), **b})
            if a.verbose:
                here = [r for r in rows if r["frame"] == fr["index"]
                        and r["camera"] == cam.name and r["in_water"]]
                med = {k: float(np.median([r[k] for r in here])) if here else float("nan")
                       for k in (*_BOUNDS, "blur_px")}
                print(fr["index"], fr["pose"]["name"], cam.name, f"{len(here)} visible",
                      " ".join(f"{k} {v:.3f}" for k, v in med.items()),
                      f"{time.time() - t0:.1f} s", flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps(rows, indent=0))
    summarise(rows)


def _cls(cid: str) -> str:
    if cid.startswith("f"):
        return "frame"
    r, c = int(cid[1]), int(cid[2])
    return "interior" if 1 <= r <= 3 and 1 <= c <= 3 else "border"


def summarise(rows: list[dict[str, Any]]) -> None:
    """Print the fractions within 0.3 / 0.15 px and the RMS per bound."""
    wv = [r for r in rows if r["in_water"]]

    def line(title: str, sub: list[dict[str, Any]]) -> None:
        if not sub:
            return
        parts = [f"{title}: {len(sub)} corners"]
        for k in _BOUNDS:
            v = np.array([r[k] for r in sub])
            fin = v[np.isfinite(v)]
            rms = float(np.sqrt(np.mean(fin ** 2))) if fin.size else float("nan")
            best = np.sort(v)[:int(np.ceil(0.95 * v.size))]
            parts.append(f"{k}: <=0.3 {np.mean(v <= 0.3):.3f} <=0.15 {np.mean(v <= 0.15):.3f}"
                         f" rms {rms:.3f} med {np.median(v):.3f} rms-best-95% "
                         f"{float(np.sqrt(np.mean(best ** 2))):.3f}")
        parts.append(f"blur {np.median([r['blur_px'] for r in sub]):.1f} px, plate "
                     f"{np.median([r['plate_px'] for r in sub]):.0f} px")
        print(" | ".join(parts))

    line(f"VISIBLE-IN-WATER (CNR >= {ROSE_K:g})", wv)
    line("geometric visible", rows)
    for d in sorted({r["distance_m"] for r in rows}):
        line(f"  distance {d:g} m", [r for r in wv if r["distance_m"] == d])
    for k in ("interior", "border", "frame"):
        line(f"  {k}", [r for r in wv if _cls(r["id"]) == k])


if __name__ == "__main__":
    main()
