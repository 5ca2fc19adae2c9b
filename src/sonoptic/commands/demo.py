"""``sonoptic demo --out DIR``: the main job on built-in data, with a summary and a report.

Runs ``sonoptic reproduce`` (the article's tank experiment on the built-in simulator:
simulate, detect, calibrate, enhance, fuse, score; ``DIR/report.html`` and
``DIR/results.json``) and renders the real sample recordings the checkout ships in
``data/sonar`` (or ``$SONOPTIC_SHARED_DATA``; else says they are absent). Ends with a
readable summary on stdout and ``DIR/report.md`` + ``DIR/report.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from sonoptic.samples import sample_data_dir

__all__ = ["register", "run", "shared_data_dir"]


def shared_data_dir() -> Path:
    """The sample-data folder (:func:`sonoptic.samples.sample_data_dir`)."""
    return sample_data_dir()


def _real_sonar(out: Path) -> dict[str, Any]:
    from sonoptic.io import open_sonar
    from sonoptic.io.optical import write_image
    from sonoptic.sonar.fan import render

    data = shared_data_dir() / "sonar"
    files = [data / "aris" / "sample.aris", data / "oculus" / "three_pings_8bit.raw"]
    present = [f for f in files if f.exists()]
    if not present:
        return {"status": "absent", "reason": f"real sonar samples not found under {data} "
                                              "(set SONOPTIC_SHARED_DATA to their folder)"}
    rows = []
    for f in present:
        t0 = time.perf_counter()
        with open_sonar(f) as src:
            info = src.info()
            frame = src[0]
        img = render(frame, height=800, colormap="inferno", rings=True, bearing_lines=True)
        png = out / f"{f.stem}_fan.png"
        write_image(png, img)
        info.update(image=str(png), seconds=round(time.perf_counter() - t0, 3))
        rows.append(info)
    return {"status": "ok", "recordings": rows}


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("demo", help="run the main job on built-in data and write a report",
                       description=__doc__)
    p.add_argument("--out", default="demo-output", metavar="DIR",
                   help="output folder (default demo-output)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    p.add_argument("--size", default=None, metavar="WxH",
                   help="camera resolution for the tank run (default the rig's 1920x1080)")
    p.add_argument("--quick", action="store_true",
                   help="14 poses (the 5 m and 6 m rows of Table 3) at 960x540, a fast look")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"sonoptic_demo": 2}
    lines = ["# sonoptic demo report", ""]

    from sonoptic.commands.reproduce import run_reproduction
    from sonoptic.reproduce_report import summary_lines
    from sonoptic.sim import ARTICLE_POSES

    poses: Any = "article"
    size = args.size
    if args.quick:
        poses = [p for p in ARTICLE_POSES if p.distance_m in (5.0, 6.0)]
        size = size or "960x540"
    print("sonoptic demo: the article's tank experiment on the built-in simulator ...")
    tank = run_reproduction(out, seed=args.seed, poses=poses, size=size)
    report["reproduction"] = {"results": str(out / "results.json"),
                              "report": str(out / "report.html")}
    lines.append("## Tank experiment (simulated): `sonoptic reproduce`")
    lines.append("```")
    lines.extend(summary_lines(tank))
    lines.append("```")
    lines.append("Full report with figures: report.html; numbers: results.json.")
    lines.append("")

    real = _real_sonar(out)
    report["real_sonar"] = real
    lines.append("## Real sonar recordings")
    if real["status"] != "ok":
        lines.append(f"Skipped: {real['reason']}.")
    else:
        lines.append("| file | format | frames | beams | bins | range m | bearing deg | image |")
        lines.append("|---|---|---:|---:|---:|---|---|---|")
        for r in real["recordings"]:
            lines.append(
                f"| {Path(r['file']).name} | {r['format']} | {r['frames']} | {r['n_beams']} | "
                f"{r['n_ranges']} | {r['range_min_m']:.3f}–{r['range_max_m']:.3f} | "
                f"{r['bearing_min_deg']:.2f}–{r['bearing_max_deg']:.2f} | "
                f"{Path(r['image']).name} |")
    lines.append("")

    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    (out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"report: {out / 'report.md'}, {out / 'report.html'} and {out / 'report.json'}")
    return 0
