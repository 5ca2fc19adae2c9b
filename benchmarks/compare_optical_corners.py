"""Dump the automatic optical corners of a dataset, and compare two dumps corner by corner.

    PYTHONPATH=SRC python benchmarks/compare_optical_corners.py dump DATASET OUT.pkl [--step N]
    python benchmarks/compare_optical_corners.py compare A.pkl B.pkl

``dump`` runs ``detect_optical_corners`` of whichever ``sonoptic`` is first on the path
(``PYTHONPATH=/other/worktree/src`` for another branch's code) on every ``--step``-th pose
of a simulated dataset folder (both cameras) and pickles, per frame, the found ids,
``uv``, ``sigma_px``, the missing ids, the wall time and the ground truth of the
manifest. ``compare`` prints, for each dump, the found / visible corners, RMS and largest
error against the truth, how many are > 3 px off, the share of the coordinates within
2 ``sigma_px`` and the median wall time; then the corners only one of them found and the
largest position and ``sigma_px`` differences of the common ones (a speed-up that keeps
the algorithm should show differences at rounding level only).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np


def dump(dataset: Path, out: Path, step: int) -> None:
    from sonoptic.calibration.optical_corners import detect_optical_corners
    from sonoptic.sim.config import from_mapping
    from sonoptic.sim.scene import Phantom

    m = json.loads((dataset / "manifest.json").read_text())
    scene = m.get("scene", {})
    ph = from_mapping(Phantom, scene["phantom"]) if "phantom" in scene else Phantom()
    res: dict[str, dict[str, Any]] = {}
    for fr in m["frames"][::step]:
        for cam, rel in fr["files"].items():
            if cam.endswith(("_mask", "_labels")) or cam.startswith("sonar"):
                continue
            img = cv2.imread(str(dataset / rel))
            if img is None:
                raise SystemExit(f"{dataset / rel}: not an image")
            img = np.ascontiguousarray(img[..., ::-1])
            t0 = time.perf_counter()
            r = detect_optical_corners(img, ph)
            dt = time.perf_counter() - t0
            truth = {c["id"]: c["cameras"][cam] for c in fr["truth"]["corners"]}
            res[rel] = {"ids": list(r.ids), "uv": r.uv, "sig": r.sigma_px,
                        "missing": list(r.missing), "t": dt, "truth": truth}
    out.write_bytes(pickle.dumps(res))
    t = [v["t"] for v in res.values()]
    print(f"{out}: {len(res)} frames, median {1e3 * float(np.median(t)):.1f} ms wall")


def _stats(d: dict[str, dict[str, Any]]) -> str:
    err: list[float] = []
    pulls: list[float] = []
    vis = 0
    for v in d.values():
        tr = v["truth"]
        vis += sum(1 for c in tr.values() if c.get("visible"))
        for i, uv, s in zip(v["ids"], v["uv"], v["sig"], strict=True):
            if not tr[i].get("visible"):
                continue
            e = np.asarray(uv) - np.asarray(tr[i]["uv"])
            err.append(float(np.hypot(*e)))
            pulls += list(np.abs(e) / s)
    e_a = np.asarray(err)
    ms = 1e3 * float(np.median([v["t"] for v in d.values()]))
    if not e_a.size:
        return f"found 0/{vis}, median {ms:.1f} ms"
    return (f"found {e_a.size}/{vis} ({100 * e_a.size / max(vis, 1):.1f} %), RMS "
            f"{float(np.sqrt(np.mean(e_a ** 2))):.4f} px, max {float(e_a.max()):.3f} px, "
            f"> 3 px {int((e_a > 3).sum())}, within 2 sigma "
            f"{100 * float(np.mean(np.asarray(pulls) <= 2)):.1f} %, median {ms:.1f} ms")


def compare(a_path: Path, b_path: Path) -> None:
    a = pickle.loads(a_path.read_bytes())
    b = pickle.loads(b_path.read_bytes())
    print(f"A {a_path}: {_stats(a)}")
    print(f"B {b_path}: {_stats(b)}")
    only_a = only_b = n = 0
    d_uv = d_sig = 0.0
    for k in sorted(set(a) & set(b)):
        da = dict(zip(a[k]["ids"], zip(a[k]["uv"], a[k]["sig"], strict=True), strict=True))
        db = dict(zip(b[k]["ids"], zip(b[k]["uv"], b[k]["sig"], strict=True), strict=True))
        only_a += len(set(da) - set(db))
        only_b += len(set(db) - set(da))
        for i in set(da) & set(db):
            n += 1
            d_uv = max(d_uv, float(np.abs(da[i][0] - db[i][0]).max()))
            d_sig = max(d_sig, abs(float(da[i][1]) - float(db[i][1])))
    print(f"frames {len(set(a) & set(b))} in both; corners in both {n}, only A {only_a}, "
          f"only B {only_b}; largest |uv A - uv B| {d_uv:.2e} px, |sigma_px A - B| "
          f"{d_sig:.2e} px")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("dump")
    p.add_argument("dataset", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--step", type=int, default=1, help="every N-th pose")
    p = sub.add_parser("compare")
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    args = ap.parse_args()
    if args.cmd == "dump":
        if not (args.dataset / "manifest.json").is_file():
            sys.exit(f"{args.dataset}: no manifest.json")
        dump(args.dataset, args.out, max(1, args.step))
    else:
        compare(args.a, args.b)


if __name__ == "__main__":
    main()
