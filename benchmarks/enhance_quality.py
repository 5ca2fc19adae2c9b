"""Quality of the enhancement presets on the shipped real data (no timing, no assertions).

Optical: the 30 photos of ``data/optical/images`` in the fixed split of
:func:`split` (``tune`` = the photos the default's values were chosen on, ``test`` =
the others), scored against ``data/optical/reference`` (PSNR, SSIM, mean CIEDE2000 by
scikit-image) and with UIQM / UCIQE (sonoptic conventions) for raw, ``article`` and
``default``. Sonar: CNR (article Eq. 11) on the ROIs of ``data/sonar/cnr_rois.json``
and on the simulator's 28 poses (``sim.dataset.cnr_rois``).

Run: ``.venv/bin/python benchmarks/enhance_quality.py`` (about a minute).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

DATA = Path(__file__).resolve().parent.parent / "data"


def split(names: list[str]) -> tuple[list[str], list[str]]:
    """The fixed split: per source (euvp, lsui, suim), sorted by number, alternate photos
    (first, third, ... go to ``tune``)."""
    tune: list[str] = []
    test: list[str] = []
    for ds in ("euvp", "lsui", "suim"):
        group = sorted((n for n in names if n.startswith(ds)), key=lambda n: (len(n), n))
        for i, n in enumerate(group):
            (tune if i % 2 == 0 else test).append(n)
    return tune, test


def optical() -> dict[str, Any]:
    from sonoptic.io.optical import read_image
    from sonoptic.metrics import full_reference, uciqe, uiqm
    from sonoptic.optical import enhance

    names = sorted(p.stem for p in (DATA / "optical" / "images").glob("*.jpg"))
    imgs = {n: read_image(DATA / "optical" / "images" / f"{n}.jpg") for n in names}
    refs = {p.stem: read_image(p) for p in (DATA / "optical" / "reference").glob("*.jpg")}
    methods: dict[str, Callable[[Any], Any]] = {
        "raw": lambda im: im,
        "article": lambda im: enhance(im, preset="article"),
        "default": lambda im: enhance(im),
    }
    per: dict[str, dict[str, dict[str, float]]] = {}
    for m, fn in methods.items():
        per[m] = {}
        for n in names:
            out = fn(imgs[n])
            row = {"uiqm": uiqm(out).uiqm, "uciqe": uciqe(out).uciqe}
            if n in refs:
                row.update(full_reference(out, refs[n]).as_dict())
            per[m][n] = row
    tune, test = split(names)
    table: dict[str, dict[str, dict[str, float]]] = {}
    for part, members in (("tune", tune), ("test", test), ("all", names)):
        table[part] = {}
        for m in methods:
            rows = [per[m][n] for n in members]
            withref = [r for r in rows if "psnr" in r]
            table[part][m] = {
                "n": len(rows), "n_ref": len(withref),
                "psnr": float(np.mean([r["psnr"] for r in withref])),
                "ssim": float(np.mean([r["ssim"] for r in withref])),
                "ciede2000": float(np.mean([r["ciede2000"] for r in withref])),
                "uiqm": float(np.mean([r["uiqm"] for r in rows])),
                "uciqe": float(np.mean([r["uciqe"] for r in rows])),
                "uciqe_raised": sum(per[m][n]["uciqe"] > per["raw"][n]["uciqe"] for n in members),
                "uiqm_raised": sum(per[m][n]["uiqm"] > per["raw"][n]["uiqm"] for n in members),
            }
    fell = [n for n in names if per["default"][n]["uciqe"] <= per["raw"][n]["uciqe"]]
    return {"split": {"tune": tune, "test": test}, "table": table,
            "uciqe_not_raised_by_default": fell, "per_photo": per}


def sonar() -> dict[str, Any]:
    import sonoptic.io as io
    from sonoptic.metrics import cnr
    from sonoptic.sim import ARTICLE_POSES, Scene, cnr_rois, simulate_dataset
    from sonoptic.sonar.enhance import enhance_sonar

    doc = json.loads((DATA / "sonar" / "cnr_rois.json").read_text())
    res: dict[str, Any] = {}
    for rel, pairs in doc["rois"].items():
        with io.open_sonar(DATA / "sonar" / rel) as src:
            frames = [f.intensity for f in src]
        rows = []
        for p in pairs:
            d, t, b = frames[p["frame"]], tuple(p["target"]), tuple(p["background"])
            rows.append({"frame": p["frame"], "background": p["background"],
                         "raw": cnr(d, t, b),
                         "article": cnr(enhance_sonar(d, preset="article"), t, b),
                         "default": cnr(enhance_sonar(d), t, b)})
        res[rel] = rows
    sims = []
    for sim in simulate_dataset(Scene(), list(ARTICLE_POSES), seed=0, camera_size=(160, 90)):
        t, b = cnr_rois(sim.sonar_mask)
        d = sim.sonar.intensity
        sims.append({"pose": sim.pose.name, "raw": cnr(d, t, b),
                     "article": cnr(enhance_sonar(d, preset="article"), t, b),
                     "default": cnr(enhance_sonar(d), t, b)})
    res["simulated (28 poses)"] = sims
    return res


def _print(opt: dict[str, Any], son: dict[str, Any]) -> None:
    print("split tune:", ", ".join(opt["split"]["tune"]))
    print("split test:", ", ".join(opt["split"]["test"]))
    print("\n| half | method | PSNR dB | SSIM | CIEDE2000 | UIQM | UCIQE | UCIQE raised |")
    print("|---|---|---|---|---|---|---|---|")
    for part, methods in opt["table"].items():
        for m, r in methods.items():
            print(f"| {part} ({r['n']} photos, {r['n_ref']} pairs) | {m} | {r['psnr']:.2f} | "
                  f"{r['ssim']:.3f} | {r['ciede2000']:.2f} | {r['uiqm']:.3f} | "
                  f"{r['uciqe']:.4f} | {r['uciqe_raised']}/{r['n']} |")
    print("\nUCIQE not raised by the default:", ", ".join(opt["uciqe_not_raised_by_default"]))
    print("\n| sonar data | ROI pairs | CNR raw | article | default | default raised |")
    print("|---|---|---|---|---|---|")
    for name, rows in son.items():
        mean = {k: float(np.mean([r[k] for r in rows])) for k in ("raw", "article", "default")}
        up = sum(r["default"] > r["raw"] for r in rows)
        aup = sum(r["article"] > r["raw"] for r in rows)
        print(f"| {name} | {len(rows)} | {mean['raw']:.3f} | {mean['article']:.3f} "
              f"(raised {aup}/{len(rows)}) | {mean['default']:.3f} | {up}/{len(rows)} |")


if __name__ == "__main__":
    opt, son = optical(), sonar()
    _print(opt, son)
    if len(sys.argv) > 1:
        Path(sys.argv[1]).write_text(json.dumps({"optical": opt, "sonar": son}, indent=1))
