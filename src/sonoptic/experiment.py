"""The article's tank experiment, reproduced end to end on the built-in simulator.

:func:`reproduce_article` renders the 28 poses of the article's Table 3 (two cameras
and the sonar each), enhances every camera image with the optical pipeline and every
sonar frame with the sonar pipeline, scores them (UIQM and UCIQE under every
convention sonoptic has, CNR with the article's ROI rule) and sets the figures
beside the article's (Sensors 2022, Table 4 / §4; SYSTEM.md §7).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ARTICLE_RESULTS", "reproduce_article", "summary_markdown"]

#: The article's reported values (mean, SD) before and after enhancement.
ARTICLE_RESULTS: dict[str, dict[str, tuple[float, float]]] = {
    "uiqm": {"before": (0.56, 0.13), "after": (1.1, 0.17)},
    "uciqe": {"before": (19.96, 1.15), "after": (25.53, 2.35)},
    "cnr": {"before": (0.33, 0.05), "after": (2.03, 0.12)},
}


def _stats(values: Sequence[float]) -> dict[str, float]:
    vals = [float(v) for v in values]
    return {"mean": statistics.fmean(vals), "sd": statistics.stdev(vals) if len(vals) > 1 else 0.0,
            "n": len(vals)}


def _pair(before: Sequence[float], after: Sequence[float]) -> dict[str, Any]:
    b, a = _stats(before), _stats(after)
    raised = sum(1 for x, y in zip(before, after, strict=True) if y > x)
    change = (a["mean"] - b["mean"]) / abs(b["mean"]) * 100 if b["mean"] else float("nan")
    return {"before": b, "after": a, "change_pct": change, "raised": raised, "n": len(before)}


def reproduce_article(
    out_dir: str | Path | None = None,
    *,
    seed: int = 0,
    camera_size: tuple[int, int] | None = None,
    poses: Sequence[Any] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run the tank experiment and return every figure as a JSON-friendly dict.

    Parameters
    ----------
    out_dir : path, optional
        Where to write a contact sheet (raw / enhanced camera 1, sonar fan raw /
        enhanced, for every pose). Nothing is written when ``None``.
    seed : int
        Simulator seed (the run is deterministic for a seed).
    camera_size : (width, height), optional
        Camera resolution (default: the rig's, 1920 x 1080).
    poses : sequence of PhantomPose, optional
        Default: the article's 28.
    progress : callable, optional
        Called with a short message per pose.

    Returns
    -------
    dict
        ``optical`` (per metric and convention: before/after mean and SD, per-cent
        change, number of images raised), ``sonar`` (CNR before/after), ``article``
        (:data:`ARTICLE_RESULTS`), ``timing_s`` and ``poses``.
    """
    from sonoptic.metrics import UCIQE_CONVENTIONS, UIQM_CONVENTIONS, cnr, uciqe, uiqm
    from sonoptic.optical import enhance
    from sonoptic.sim import (
        ARTICLE_POSES,
        Scene,
        cnr_rois,
        contact_sheet,
        sheet_tile,
        simulate_dataset,
    )
    from sonoptic.sonar.enhance import enhance_sonar
    from sonoptic.sonar.fan import render

    scene = Scene()
    poses = list(ARTICLE_POSES if poses is None else poses)
    t_sim = t_enh = t_met = 0.0
    uiqm_vals: dict[str, tuple[list[float], list[float]]] = {c: ([], []) for c in UIQM_CONVENTIONS}
    uciqe_vals: dict[str, tuple[list[float], list[float]]] = {c: ([], [])
                                                              for c in UCIQE_CONVENTIONS}
    cnr_before: list[float] = []
    cnr_after: list[float] = []
    sheet_rows: list[list[np.ndarray]] = []
    labels: list[str] = []
    t0 = time.perf_counter()
    it = simulate_dataset(scene, poses, seed=seed, camera_size=camera_size)
    for k in range(len(poses)):
        ts = time.perf_counter()
        sim = next(it)
        t_sim += time.perf_counter() - ts
        ts = time.perf_counter()
        enhanced = {name: enhance(img, preset="article") for name, img in sim.images.items()}
        sonar_enh = enhance_sonar(sim.sonar, preset="article")
        t_enh += time.perf_counter() - ts
        ts = time.perf_counter()
        import warnings

        with warnings.catch_warnings():  # named conventions warn about their blow-ups
            warnings.simplefilter("ignore")
            for name, img in sim.images.items():
                for c in UIQM_CONVENTIONS:
                    uiqm_vals[c][0].append(uiqm(img, convention=c).uiqm)
                    uiqm_vals[c][1].append(uiqm(enhanced[name], convention=c).uiqm)
                for c in UCIQE_CONVENTIONS:
                    uciqe_vals[c][0].append(uciqe(img, convention=c).uciqe)
                    uciqe_vals[c][1].append(uciqe(enhanced[name], convention=c).uciqe)
        try:
            target, background = cnr_rois(sim.sonar_mask)
        except ValueError as exc:
            raise ValueError(f"poses[{k}] ({sim.pose.name!r}): no sonar CNR ROIs: "
                             f"{exc}") from None
        cnr_before.append(cnr(sim.sonar.intensity, target, background))
        cnr_after.append(cnr(sonar_enh.intensity, target, background))
        t_met += time.perf_counter() - ts
        if out_dir is not None:
            cam1 = next(iter(sim.images))
            sheet_rows.append([sheet_tile(t) for t in (
                sim.images[cam1], enhanced[cam1], render(sim.sonar, height=360),
                render(sonar_enh, height=360))])
            p = sim.pose
            labels.append(f"{k:02d} d={p.depth_m:g} m r={p.distance_m:g} m "
                          f"rot={p.rotation_deg:+g}")
        if progress is not None:
            progress(f"pose {k + 1}/{len(poses)}: CNR {cnr_before[-1]:.2f} -> "
                     f"{cnr_after[-1]:.2f}")
    result: dict[str, Any] = {
        "poses": len(poses),
        "images": len(uiqm_vals[UIQM_CONVENTIONS[0]][0]),
        "seed": seed,
        "optical": {
            "uiqm": {c: _pair(*v) for c, v in uiqm_vals.items()},
            "uciqe": {c: _pair(*v) for c, v in uciqe_vals.items()},
        },
        "sonar": {"cnr": _pair(cnr_before, cnr_after)},
        "article": ARTICLE_RESULTS,
        "timing_s": {"simulate": t_sim, "enhance": t_enh, "metrics": t_met,
                     "total": time.perf_counter() - t0},
    }
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        from sonoptic.io.optical import write_image

        sheet = contact_sheet(sheet_rows, tile_height=180, labels=labels)
        write_image(out / "tank_sheet.jpg", sheet, quality=90)
        result["sheet"] = str(out / "tank_sheet.jpg")
    return result


def summary_markdown(result: dict[str, Any]) -> list[str]:
    """The result of :func:`reproduce_article` as Markdown lines (tables beside the article)."""
    art = result["article"]
    lines = [f"Simulated tank, {result['poses']} poses (article Table 3), "
             f"{result['images']} camera images, seed {result['seed']}.", ""]
    lines.append("| measure | convention | before (mean ± SD) | after (mean ± SD) | change | "
                 "raised | article before → after |")
    lines.append("|---|---|---|---|---:|---:|---|")

    def row(metric: str, conv: str, d: dict[str, Any], article: str) -> str:
        b, a = d["before"], d["after"]
        return (f"| {metric} | {conv} | {b['mean']:.3f} ± {b['sd']:.3f} | "
                f"{a['mean']:.3f} ± {a['sd']:.3f} | {d['change_pct']:+.0f} % | "
                f"{d['raised']}/{d['n']} | {article} |")

    for metric in ("uiqm", "uciqe"):
        a = art[metric]
        ref = (f"{a['before'][0]:g} → {a['after'][0]:g} "
               f"({(a['after'][0] / a['before'][0] - 1) * 100:+.0f} %)")
        for conv, d in result["optical"][metric].items():
            lines.append(row(metric.upper(), conv, d, ref if conv == "xueleichen" else ""))
    a = art["cnr"]
    ratio = a["after"][0] / a["before"][0]
    lines.append(row("CNR (sonar)", "Eq. 11", result["sonar"]["cnr"],
                     f"{a['before'][0]:g} → {a['after'][0]:g} (×{ratio:.1f})"))
    lines.append("")
    lines.append("The article's UIQM/UCIQE sit on the scale of the xueleichen implementation "
                 "(SYSTEM.md §4), so its figures stand on that row.")
    t = result["timing_s"]
    lines.append(f"Time: simulate {t['simulate']:.1f} s, enhance {t['enhance']:.1f} s, "
                 f"metrics {t['metrics']:.1f} s, total {t['total']:.1f} s.")
    return lines
