"""Figures and the HTML report of ``sonoptic reproduce`` (inline SVG plots, no plotting
library).

:func:`pose_figures` draws the article-like figures of one pose (Figs. 9-11: raw and
enhanced camera frames, raw and enhanced sonar, fused views, the sonar -> camera
overlay); :func:`write_report` writes ``report.html`` from the ``results.json`` object;
:func:`summary_lines` is the short table printed at the end of a run.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["pose_figures", "summary_lines", "write_report"]


def _write(path: Path, img: NDArray[np.uint8], *, width: int | None = None) -> str:
    from sonoptic.io.optical import write_image

    if width is not None and img.shape[1] > width:
        h = round(img.shape[0] * width / img.shape[1])
        img = np.asarray(cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA),
                         dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_image(path, img, quality=90)
    return path.name


def _crop(img: NDArray[np.uint8], roi: tuple[int, int, int, int], pad: int = 40
          ) -> NDArray[np.uint8]:
    r0, r1, c0, c1 = roi
    h, w = img.shape[:2]
    return img[max(0, r0 - pad):min(h, r1 + pad), max(0, c0 - pad):min(w, c1 + pad)]


def pose_figures(folder: Path, p: Any, maps: Mapping[tuple[str, str], Any], calib: Any,
                 plane: Any) -> dict[str, str]:
    """Write one pose's figures into ``folder``; returns ``{figure key: file name}``."""
    from sonoptic.fusion.iou import sonar_mask_in_fan
    from sonoptic.fusion.maps import fuse_into_fan
    from sonoptic.fusion.overlay import coloured_returns, sonar_overlay, write_ply
    from sonoptic.sonar.enhance import enhance_sonar
    from sonoptic.sonar.fan import render

    folder.mkdir(parents=True, exist_ok=True)
    tag = f"{p.index:02d}_{p.pose.name}"
    out: dict[str, str] = {}
    for cam, img in p.images.items():
        out[f"{cam}_raw"] = _write(folder / f"{tag}_{cam}_raw.jpg", img, width=960)
        out[f"{cam}_enhanced"] = _write(folder / f"{tag}_{cam}_enhanced.jpg", p.enhanced[cam],
                                        width=960)
    some = next(iter(maps.values()), None)
    height = some.geometry.shape[0] if some is not None else 1000
    out["sonar_raw"] = _write(folder / f"{tag}_sonar_raw.png", render(p.sonar, height=height),
                              width=1200)
    out["sonar_enhanced"] = _write(folder / f"{tag}_sonar_enhanced.png",
                                   render(p.sonar_enh, height=height), width=1200)
    # the fused views sit on the median-filtered sonar (gamma 1): the article's gamma 0.2
    # lifts the background so far that the colours would have nothing to stand on
    under = render(enhance_sonar(p.sonar, gamma=1.0), height=height, colormap="bone")
    for (method, cam), m in maps.items():
        fused = fuse_into_fan(p.enhanced[cam], under, m, opacity=0.75)
        out[f"fused_{method}_{cam}"] = _write(folder / f"{tag}_fused_{method}_{cam}.png",
                                              fused, width=1200)
        # zoom on the phantom's sonar footprint (x3, as the article's Fig. 11 crops)
        foot = sonar_mask_in_fan(m, p.sonar_mask)
        rows, cols = np.flatnonzero(foot.any(axis=1)), np.flatnonzero(foot.any(axis=0))
        box = (int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1) \
            if rows.size else m.roi
        zoom = _crop(fused, box, pad=max(30, (box[3] - box[2]) // 4))
        zoom = np.asarray(cv2.resize(zoom, (zoom.shape[1] * 3, zoom.shape[0] * 3),
                                     interpolation=cv2.INTER_CUBIC), dtype=np.uint8)
        out[f"fused_{method}_{cam}_zoom"] = _write(
            folder / f"{tag}_fused_{method}_{cam}_zoom.png", zoom, width=1200)
    cams = list(p.images)
    ov = sonar_overlay(p.enhanced[cams[0]], p.sonar_enh, calib.camera(cams[0]), plane=plane,
                       half_aperture_rad=calib.sonar.vertical_aperture_rad / 2)
    out[f"overlay_{cams[0]}"] = _write(folder / f"{tag}_overlay_{cams[0]}.jpg", ov, width=1280)
    pts, col = coloured_returns(p.sonar_enh, p.enhanced, [calib.camera(c) for c in cams],
                                plane=plane,
                                half_aperture_rad=calib.sonar.vertical_aperture_rad / 2)
    if pts.shape[0]:
        write_ply(folder / f"{tag}_returns.ply", pts, col)
        out["ply"] = f"{tag}_returns.ply"
    return out


# ------------------------------------------------------------------------- SVG plots
def _svg_series(title: str, series: Sequence[tuple[str, Sequence[float], str]],
                labels: Sequence[str], *, ylabel: str = "", width: int = 900,
                height: int = 260, ylim: tuple[float, float] | None = None) -> str:
    """A small line+marker chart as inline SVG."""
    allv = [v for _, vs, _ in series for v in vs if v is not None and math.isfinite(v)]
    if not allv:
        return ""
    lo, hi = ylim if ylim is not None else (min(allv), max(allv))
    if hi <= lo:
        hi = lo + 1.0
    pad_l, pad_r, pad_t, pad_b = 55, 150, 28, 40
    n = max(len(vs) for _, vs, _ in series)
    pw, ph = width - pad_l - pad_r, height - pad_t - pad_b

    def xy(i: int, v: float) -> tuple[float, float]:
        x = pad_l + (i + 0.5) * pw / max(n, 1)
        y = pad_t + ph - (v - lo) / (hi - lo) * ph
        return x, y

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'font-family="sans-serif" font-size="11">',
             f'<text x="{pad_l}" y="16" font-size="13" font-weight="bold">'
             f'{html.escape(title)}</text>',
             f'<rect x="{pad_l}" y="{pad_t}" width="{pw}" height="{ph}" fill="#fafafa" '
             'stroke="#999"/>']
    for k in range(5):
        v = lo + (hi - lo) * k / 4
        _, y = xy(0, v)
        parts.append(f'<line x1="{pad_l}" x2="{pad_l + pw}" y1="{y:.1f}" y2="{y:.1f}" '
                     'stroke="#ddd"/>')
        parts.append(f'<text x="{pad_l - 6}" y="{y + 4:.1f}" text-anchor="end">{v:.3g}</text>')
    step = max(1, n // 14)
    for i in range(0, n, step):
        x, _ = xy(i, lo)
        lab = labels[i] if i < len(labels) else str(i)
        parts.append(f'<text x="{x:.1f}" y="{pad_t + ph + 14}" text-anchor="middle" '
                     f'font-size="9">{html.escape(lab)}</text>')
    if ylabel:
        parts.append(f'<text x="12" y="{pad_t + ph / 2}" transform="rotate(-90 12 '
                     f'{pad_t + ph / 2})" text-anchor="middle">{html.escape(ylabel)}</text>')
    for j, (name, vs, colour) in enumerate(series):
        pts = [xy(i, v) for i, v in enumerate(vs) if v is not None and math.isfinite(v)]
        if pts:
            d = " ".join(f"{x:.1f},{y:.1f}" for x, y in pts)
            parts.append(f'<polyline points="{d}" fill="none" stroke="{colour}" '
                         'stroke-width="1.5"/>')
            parts.extend(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="2.5" fill="{colour}"/>'
                         for x, y in pts)
        ly = pad_t + 14 + j * 16
        parts.append(f'<rect x="{pad_l + pw + 12}" y="{ly - 8}" width="12" height="8" '
                     f'fill="{colour}"/>')
        parts.append(f'<text x="{pad_l + pw + 28}" y="{ly}">{html.escape(name)}</text>')
    parts.append("</svg>")
    return "\n".join(parts)


def _fmt(d: Mapping[str, Any]) -> str:
    return f"{d['mean']:.3f} ± {d['sd']:.3f}"


def _metric_rows(res: Mapping[str, Any]) -> list[tuple[str, str, str, str, str, str]]:
    art = res["article"]
    rows = []
    for key, name, ref in (("uiqm", "UIQM", None), ("uiqm_article", "UIQM", "uiqm"),
                           ("uciqe", "UCIQE", None), ("uciqe_article", "UCIQE", "uciqe")):
        d = res[key]
        a = ""
        if ref is not None:
            b0, a0 = art[ref]["before"][0], art[ref]["after"][0]
            a = (f"{b0:g} ± {art[ref]['before'][1]:g} → {a0:g} ± {art[ref]['after'][1]:g} "
                 f"({(a0 / b0 - 1) * 100:+.0f} %)")
        rows.append((name, d["convention"], _fmt(d["before"]), _fmt(d["after"]),
                     f"{d['change_pct']:+.0f} % ({d['raised']}/{d['n']} raised)", a))
    c = res["cnr"]
    ca = art["cnr"]
    rows.append(("CNR (sonar, Eq. 11)", "—", _fmt(c["before"]), _fmt(c["after"]),
                 f"×{c['after']['mean'] / c['before']['mean']:.1f} ({c['raised']}/{c['n']} "
                 "raised)",
                 f"{ca['before'][0]:g} ± {ca['before'][1]:g} → {ca['after'][0]:g} ± "
                 f"{ca['after'][1]:g} (×{ca['after'][0] / ca['before'][0]:.1f})"))
    return rows


def summary_lines(res: Mapping[str, Any]) -> list[str]:
    """A short plain-text summary table of a run."""
    lines = [f"sonoptic reproduce: {res['poses']} poses, {res['images']} camera images, "
             f"seed {res['seed']}, rig {res['rig']}",
             f"{'measure':<22}{'convention':<12}{'before':>18}{'after':>18}  change",
             "-" * 84]
    for name, conv, b, a, ch, _ in _metric_rows(res):
        lines.append(f"{name:<22}{conv:<12}{b:>18}{a:>18}  {ch}")
    for key in ("iou", "iou_article_method"):
        d = res[key]
        if d.get("mean") is None:
            lines.append(f"IoU ({d['method']}): not available")
            continue
        per = ", ".join(f"{r['distance_m']:g} m: {r['mean']:.2f}" for r in d["by_distance"])
        lines.append(f"IoU {d['method']:<10} mean {d['mean']:.3f}  ({per})")
    for name, d in res.get("iou_by_calibration", {}).items():
        lines.append(f"  calibration {name:<9}: " + ", ".join(
            f"{m} {v:.3f}" for m, v in d.items() if v is not None))
    lines.append("article IoU: 5 m 0.69, 6 m 0.81, mean 0.75; "
                 f"time {res['timing_s']['total']:.0f} s")
    return lines


def _iou_table_html(block: Mapping[str, Any]) -> str:
    if block.get("mean") is None:
        return f"<p>Method {html.escape(block['method'])}: not available.</p>"
    cams = block["cameras"]
    art = {4.5: "", 5.0: "0.69", 5.5: "", 6.0: "0.81"}
    h = ["<table><tr><th>distance</th>" + "".join(f"<th>{html.escape(c)}</th>" for c in cams)
         + "<th>mean</th><th>article (mean of both cameras)</th></tr>"]
    for r in block["by_distance"]:
        h.append(f"<tr><td>{r['distance_m']:g} m</td>" + "".join(
            f"<td>{r[c]:.3f}</td>" if c in r else "<td>—</td>" for c in cams)
                 + f"<td><b>{r['mean']:.3f}</b></td><td>{art.get(r['distance_m'], '')}</td></tr>")
    h.append(f"<tr><td>all</td><td colspan='{len(cams)}'></td><td><b>{block['mean']:.3f}</b>"
             "</td><td>0.75</td></tr></table>")
    return "\n".join(h)


def _img(name: str | None, caption: str, width: int = 440) -> str:
    if not name:
        return ""
    return (f"<figure><a href='figures/{html.escape(name)}'><img src='figures/"
            f"{html.escape(name)}' width='{width}'></a><figcaption>{html.escape(caption)}"
            "</figcaption></figure>")


def write_report(folder: str | Path, res: Mapping[str, Any]) -> Path:
    """Write ``report.html`` (figures, plots, tables beside the article's numbers)."""
    folder = Path(folder)
    css = ("body{font-family:sans-serif;max-width:1400px;margin:2em auto;color:#222}"
           "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;"
           "padding:4px 8px;text-align:right}th{background:#eee}figure{display:inline-block;"
           "margin:4px;vertical-align:top}figcaption{font-size:12px;text-align:center}"
           ".note{background:#fff8e0;padding:8px;border-left:4px solid #e0b000}")
    h: list[str] = [f"<!doctype html><html><head><meta charset='utf-8'><title>sonoptic "
                    f"reproduction</title><style>{css}</style></head><body>",
                    "<h1>Underwater optical-sonar fusion: the article's experiment, "
                    "simulated</h1>",
                    f"<p>{res['poses']} phantom poses (article Table 3), {res['images']} camera "
                    f"images, seed {res['seed']}, rig <code>{html.escape(res['rig'])}</code>. "
                    f"Run time {res['timing_s']['total']:.0f} s.</p>"]
    for n in res.get("notes", []):
        h.append(f"<p class='note'>{html.escape(n)}</p>")
    h.append("<h2>Image quality (article §3, Figs. 9-10)</h2><table><tr><th>measure</th>"
             "<th>convention</th><th>before</th><th>after</th><th>change</th>"
             "<th>article</th></tr>")
    for row in _metric_rows(res):
        h.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>")
    h.append("</table>")
    h.append(_discussion_quality(res))
    labels = [f"{r['distance_m']:g}/{r['rotation_deg']:+g}" for r in res["per_pose"]]
    img_labels = [f"{lab}{c}" for lab in labels for c in ("a", "b")]
    for key, name in (("uiqm_article", "UIQM (xueleichen scale) per image"),
                      ("uciqe_article", "UCIQE (xueleichen scale) per image")):
        d = res[key]
        h.append(_svg_series(name, [("before", d["values_before"], "#888"),
                                    ("after", d["values_after"], "#c0392b")], img_labels))
    c = res["cnr"]
    h.append(_svg_series("CNR per sonar frame (Eq. 11)", [("before", c["values_before"], "#888"),
                                                          ("after", c["values_after"], "#2471a3")],
                         labels))
    h.append("<h2>Fusion: IoU of the phantom's optical and sonar pixels (Eq. 12, Table 4)</h2>")
    h.append(f"<h3>sonoptic's best method: <code>{html.escape(res['iou']['method'])}</code></h3>")
    h.append(_iou_table_html(res["iou"]))
    h.append("<h3>The article's method (Eq. 8 plane homography of each pose's own view)</h3>")
    h.append(_iou_table_html(res["iou_article_method"]))
    for m, block in res.get("iou_other_methods", {}).items():
        h.append(f"<h3>Method <code>{html.escape(m)}</code></h3>")
        h.append(_iou_table_html(block))
    series = []
    colours = {"stereo": "#c0392b", "article": "#7f8c8d", "plane": "#27ae60", "arc": "#8e44ad"}
    for m in [res["iou"]["method"], "article", *res.get("iou_other_methods", {})]:
        for cam in ("camera1", "camera2"):
            vs = [r["iou"].get(m, {}).get(cam) for r in res["per_pose"]]
            if any(v is not None for v in vs):
                series.append((f"{m} {cam}", [math.nan if v is None else v for v in vs],
                               colours.get(m, "#333") if cam == "camera1" else
                               colours.get(m, "#333") + "88"))
    h.append(_svg_series("IoU per pose (distance m / rotation deg)", series, labels,
                         ylim=(0.0, 1.0), ylabel="IoU"))
    bc = res.get("iou_by_calibration", {})
    if bc:
        meths = sorted({m for d in bc.values() for m in d})
        h.append("<h3>Mean IoU by calibration</h3><table><tr><th>calibration</th>"
                 + "".join(f"<th>{html.escape(m)}</th>" for m in meths) + "</tr>")
        for name, d in bc.items():
            h.append(f"<tr><td>{html.escape(name)}</td>" + "".join(
                f"<td>{d[m]:.3f}</td>" if d.get(m) is not None else "<td>—</td>"
                for m in meths) + "</tr>")
        h.append("</table><p><i>detected</i>: corners found by sonoptic's detectors; "
                 "<i>picked</i>: the exact corners plus picking noise (0.3 px, 0.1°, 1 cm), "
                 "what careful hand picking gives; <i>truth</i>: the simulator's exact "
                 "calibration.</p>")
    h.append(_discussion_iou(res))
    h.append("<h2>Figures (like the article's Figs. 9-11)</h2>")
    for key, f in sorted(res.get("figures", {}).items(), key=lambda kv: int(kv[0])):
        pose = res["per_pose"][int(key)]
        h.append(f"<h3>Pose {pose['pose']} (distance {pose['distance_m']:g} m, rotation "
                 f"{pose['rotation_deg']:+g}°)</h3><div>")
        for cam in ("camera1", "camera2"):
            h.append(_img(f.get(f"{cam}_raw"), f"{cam} raw (Fig. 9a)", 340))
            h.append(_img(f.get(f"{cam}_enhanced"), f"{cam} enhanced (Fig. 9b)", 340))
        h.append("</div><div>")
        h.append(_img(f.get("sonar_raw"), "sonar raw (Fig. 10a)", 440))
        h.append(_img(f.get("sonar_enhanced"), "sonar enhanced, median + gamma 0.2 (Fig. 10b)",
                      440))
        h.append("</div><div>")
        for k2 in sorted(f):
            if k2.startswith("fused_") and k2.endswith("_zoom"):
                h.append(_img(f[k2], k2.replace("_", " ") + " (Fig. 11c)", 440))
        h.append("</div><div>")
        for k2 in sorted(f):
            if k2.startswith("fused_") and not k2.endswith("_zoom"):
                h.append(_img(f[k2], k2.replace("_", " "), 440))
        for k2 in sorted(f):
            if k2.startswith("overlay_"):
                h.append(_img(f[k2], "sonar returns on the camera image, coloured by range", 600))
        if "ply" in f:
            h.append(f"<p>Coloured 3-D returns: <a href='figures/{html.escape(f['ply'])}'>"
                     f"{html.escape(f['ply'])}</a></p>")
        h.append("</div>")
    h.append("<h2>Calibration</h2>")
    h.append(_calibration_html(res["calibration"]))
    t = res["timing_s"]
    h.append("<h2>Time</h2><p>" + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()) + "</p>")
    h.append("</body></html>")
    path = folder / "report.html"
    path.write_text("\n".join(h), encoding="utf-8")
    return path


def _discussion_quality(res: Mapping[str, Any]) -> str:
    u, q, c = res["uiqm_article"], res["uciqe_article"], res["cnr"]
    art = res["article"]
    return (
        "<p><b>How the simulated numbers compare.</b> On the article's scale (xueleichen) "
        f"UIQM goes {u['before']['mean']:.2f} → {u['after']['mean']:.2f} "
        f"({u['change_pct']:+.0f} %; article {art['uiqm']['before'][0]:g} → "
        f"{art['uiqm']['after'][0]:g}, +96 %) and UCIQE {q['before']['mean']:.2f} → "
        f"{q['after']['mean']:.2f} ({q['change_pct']:+.0f} %; article +28 %). CNR goes "
        f"{c['before']['mean']:.2f} → {c['after']['mean']:.2f} (article 0.33 → 2.03). The "
        "direction is the article's; the sizes differ because the tank, water, lights and "
        "phantom are simulated (the article's images are not public), so the raw images' "
        "colour cast, haze and noise — which set how much enhancement can add — are the "
        "simulator's, and the sonar's speckle and noise model sets the CNR gain. Where a "
        "figure stays well below the article's, that is a property of the simulated scene, "
        "not a tuned result.</p>")


def _discussion_iou(res: Mapping[str, Any]) -> str:
    best, art = res["iou"], res["iou_article_method"]
    other = res.get("iou_other_methods", {}).get("plane", {})
    b = f"{best['mean']:.3f}" if best.get("mean") is not None else "n/a"
    a = f"{art['mean']:.3f}" if art.get("mean") is not None else "n/a"
    o = f"{other['mean']:.3f}" if other.get("mean") is not None else "n/a"
    return (
        f"<p><b>Why the methods differ.</b> sonoptic's best method (<code>stereo</code>, mean "
        f"IoU {b}) gives each sonar cell the colour of the point where its elevation arc meets "
        "the scene surface measured by the two cameras' stereo depth (its dominant plane), "
        "so the camera colour lands at the range the sonar measures for it. The article's "
        f"Eq. 8 (mean IoU {a}; the article reports 0.75) maps camera pixels to the sonar "
        "with one plane homography: it drops elevation altogether, so it holds only on the "
        "plane of the view it was fitted on, and even there it maps the camera's whole "
        "image of the target onto the fan through a projective map fitted to a few "
        "corners, which cannot follow the arc geometry (range grows with elevation as "
        "1/cos); points away from the fitted corners and off the plane land at the wrong "
        "range — and a sonar footprint is only a few centimetres deep in range at these "
        "distances, so centimetres cost most of the overlap (SYSTEM.md §6: a 2 cm range "
        "offset alone gives 0.53). With the phantom's exact plane (<code>plane</code>, an "
        f"oracle) the IoU is {o}: what is left is the pixel quantisation of the thin "
        "footprint and the sonar footprint's own beam-centre sampling.</p>")


def _calibration_html(cal: Mapping[str, Any]) -> str:
    parts = [f"<p>Method: <code>{html.escape(str(cal.get('method')))}</code>.</p>"]
    if "note" in cal:
        parts.append(f"<p class='note'>{html.escape(str(cal['note']))}</p>")
    c2s = cal.get("camera_to_sonar", {})
    if c2s:
        parts.append("<table><tr><th>camera</th><th>translation m</th><th>roll / pitch / yaw "
                     "deg</th><th>translation error m</th><th>rotation error deg</th></tr>")
        for cam, e in c2s.items():
            err = e.get("error", {})
            t = ", ".join(f"{v:+.4f}" for v in e["translation_m"])
            r = " / ".join(f"{e['rotation_deg'][k]:+.3f}" for k in ("roll", "pitch", "yaw"))
            te = err.get("translation_m")
            re_ = err.get("rotation_deg")
            parts.append(f"<tr><td>{html.escape(cam)}</td><td>{t}</td><td>{r}</td>"
                         f"<td>{html.escape(str(te))}</td><td>{html.escape(str(re_))}</td></tr>")
        parts.append("</table>")
    cams = cal.get("cameras", {})
    if cams:
        parts.append("<p>Reprojection RMS: " + ", ".join(
            f"{html.escape(c)} {v.get('rms_px', float('nan')):.3f} px" for c, v in cams.items())
                     + "; sonar RMS " + f"{cal.get('sonar', {}).get('rms_bearing_deg', 0):.3f}°, "
                     f"{cal.get('sonar', {}).get('rms_range_m', 0):.4f} m.</p>")
    return "\n".join(parts)
