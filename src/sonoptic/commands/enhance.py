"""``sonoptic enhance INPUT... -o OUTDIR``: enhance photos, videos and sonar recordings.

Each input is classified by its name: a folder stands for the images in it, files
with an image or video extension are optical, anything else is opened as a sonar
recording. Outputs go to ``OUTDIR`` under the input's stem: images keep their
extension, videos too (FFV1 input is written as FFV1, other videos with the
extension's default codec, 25 fps when the container gives none), sonar recordings
become sonoptic NPZ (``<stem>.npz``).

``--preset NAME`` picks the optical and sonar presets (``default``, or ``article``
for the literal reading of the article's Eq. 2-6). ``--params FILE`` reads YAML or
JSON: either a mapping with ``optical`` and/or ``sonar`` sections, or a flat mapping of
optical parameters; its values change the preset (a section may name its own
``preset``)::

    optical: {preset: article, alpha: 2.0, fusion: naive}
    sonar: {median_ksize: 5, gamma: 0.2}

``--sheet`` also writes ``<output stem>.sheet.jpg`` per input: raw | article | default
side by side (the first frame of a video or sonar recording), plus the reference image
of the same stem from ``--reference DIR`` when there is one.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from sonoptic.errors import SonopticError, with_source
from sonoptic.optical import EnhanceParams, enhance
from sonoptic.optical.pipeline import ENHANCE_PRESETS
from sonoptic.sonar.enhance import SONAR_PRESETS, SonarEnhanceParams, enhance_sonar

__all__ = ["PROGRESS_MIN_ITEMS", "SHEET_HEIGHT", "load_params", "register", "run"]

#: A progress bar is shown when there are more than this many frames/images to do.
PROGRESS_MIN_ITEMS = 3
#: Height in pixels of each panel of a ``--sheet``.
SHEET_HEIGHT = 200


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "enhance",
        help="enhance optical images/videos and sonar recordings",
        description=(
            "Enhance images, folders of images and videos with the optical fusion "
            "pipeline, and sonar recordings with median filter, speckle smoothing and "
            "gamma (written as sonoptic NPZ). --preset article is the literal reading of "
            "the article's Eq. 2-6."
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="image files, folders of images, video files or sonar recordings")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR",
                   help="output folder (created if missing)")
    p.add_argument("--params", metavar="FILE", default=None,
                   help="YAML or JSON file with 'optical' and/or 'sonar' parameter sections")
    p.add_argument("--preset", default="default",
                   choices=sorted(set(ENHANCE_PRESETS) & set(SONAR_PRESETS)),
                   help="optical and sonar preset (default: %(default)s)")
    p.add_argument("--sheet", action="store_true",
                   help="also write <stem>.sheet.jpg: raw | article | default (| reference)")
    p.add_argument("--reference", metavar="DIR", default=None,
                   help="folder of reference images (same file stem) for --sheet")
    p.add_argument("--recursive", action="store_true", help="descend into sub-folders")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run)


def load_params(path: str | Path, preset: str = "default"
                ) -> tuple[EnhanceParams, SonarEnhanceParams]:
    """Read optical and sonar parameters from a YAML/JSON file (changing ``preset``).

    Raises
    ------
    ValueError
        Unparsable file, a top level that is not a mapping, or bad parameter names or
        values (the message names the file).
    OSError
        The file cannot be read.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not a UTF-8 text file ({exc.reason} at byte {exc.start})"
                         ) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: not valid YAML/JSON: {exc}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{p}: expected a mapping of parameters, got {type(data).__name__}")
    try:
        if set(data) <= {"optical", "sonar"}:
            optical = EnhanceParams.from_mapping({"preset": preset, **(data.get("optical") or {})})
            sonar = SonarEnhanceParams.from_mapping({"preset": preset, **(data.get("sonar") or {})})
        else:
            optical = EnhanceParams.from_mapping({"preset": preset, **data})
            sonar = SonarEnhanceParams.preset(preset)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{p}: {exc}") from None
    return optical, sonar


@dataclass
class _Job:
    kind: str  # "image", "video" or "sonar"
    src: Path
    dst: Path
    units: int  # frames or 1
    source: Any = None  # an opened SonarSource, kept from planning so it is read once


def _plan(inputs: list[str], outdir: Path, recursive: bool) -> list[_Job]:
    from sonoptic.io import IMAGE_EXTENSIONS, VIDEO_EXTENSIONS, detect_format, open_sonar
    from sonoptic.io.optical import VideoReader, iter_images

    def is_bag(folder: Path) -> bool:
        try:
            return detect_format(folder) == "ros2bag"
        except SonopticError:
            return False

    jobs: list[_Job] = []
    for item in inputs:
        path = Path(item)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such file or directory")
        ext = path.suffix.lower()
        if path.is_dir() and is_bag(path):
            src = open_sonar(path)
            jobs.append(_Job("sonar", path, outdir / f"{path.name}.npz", max(len(src), 1), src))
        elif path.is_dir():
            out_abs = outdir.resolve()
            skip_out = out_abs != path.resolve()  # OUTDIR == INPUT is refused below
            found = [f for f in iter_images(path, recursive=recursive)  # not our outputs
                     if not (skip_out and out_abs in f.resolve().parents)]
            if not found:
                raise ValueError(f"{path}: folder holds no image files")
            # sub-folders are kept below OUTDIR, so a/001.png and b/001.png both survive
            jobs += [_Job("image", f, outdir / f.relative_to(path), 1) for f in found]
        elif ext in IMAGE_EXTENSIONS:
            jobs.append(_Job("image", path, outdir / path.name, 1))
        elif ext in VIDEO_EXTENSIONS:
            with VideoReader(path) as video:
                n = len(video)
            jobs.append(_Job("video", path, outdir / path.name, max(n, 1)))
        else:
            src = open_sonar(path)
            jobs.append(_Job("sonar", path, outdir / f"{path.stem}.npz", max(len(src), 1), src))
    seen: dict[Path, Path] = {}
    for job in jobs:
        if job.dst in seen:
            raise ValueError(
                f"{job.src} and {seen[job.dst]} would both be written to {job.dst}; "
                "rename one or run them separately"
            )
        if job.dst.resolve() == job.src.resolve():
            raise ValueError(f"{job.src}: output would overwrite the input; choose another -o")
        seen[job.dst] = job.src
    return jobs


def _video_frames(job: _Job, params: EnhanceParams, tick: Any) -> int:
    from sonoptic.io.optical import VideoReader, VideoWriter

    count = 0
    with VideoReader(job.src) as video:
        fps = video.fps or 25.0
        # a lossless FFV1 input stays lossless; otherwise the extension's default codec
        fourcc = "FFV1" if str(video.info().get("fourcc")).upper() == "FFV1" else None
        with VideoWriter(job.dst, fps=fps, size=video.size, fourcc=fourcc) as writer:
            for rgb in video:
                writer.write(enhance(rgb, params))
                count += 1
                tick(1)
    return count


def _sonar_frames(job: _Job, params: SonarEnhanceParams, tick: Any) -> int:
    from sonoptic.io import open_sonar
    from sonoptic.io.native import write_npz

    count = 0

    def frames() -> Iterator[Any]:
        nonlocal count
        with job.source if job.source is not None else open_sonar(job.src) as src:
            for i, frame in enumerate(src):
                try:
                    yield enhance_sonar(frame, params=params)
                except ValueError as exc:
                    raise ValueError(with_source(f"{job.src}: frame {i}", exc)) from exc
                count += 1
                tick(1)

    write_npz(job.dst, frames())
    return count


def _first_rgb(job: _Job) -> Any:
    """The raw picture of a job for its sheet: the image, a video's first frame, or a
    sonar recording's first polar frame as grey RGB (scaled to 0-255 if not uint8)."""
    from sonoptic.io import open_sonar
    from sonoptic.io.optical import VideoReader, read_image

    if job.kind == "image":
        return read_image(job.src)
    if job.kind == "video":
        with VideoReader(job.src) as video:
            for rgb in video:
                return rgb
        raise ValueError(f"{job.src}: video has no frame")
    with open_sonar(job.src) as src:
        for frame in src:
            return frame
    raise ValueError(f"{job.src}: recording has no frame")


def _grey_rgb(data: Any) -> Any:
    import numpy as np

    arr = np.asarray(data)
    if arr.dtype != np.uint8:
        top = float(arr.max()) or 1.0
        arr = np.clip(np.rint(arr.astype(np.float64) * (255.0 / top)), 0, 255).astype(np.uint8)
    return np.repeat(arr[:, :, None], 3, axis=2)


def _write_sheet(job: _Job, refdir: Path | None) -> Path:
    """Write ``<dst without suffix>.sheet.jpg`` for one job and return its path."""
    from sonoptic.io import IMAGE_EXTENSIONS
    from sonoptic.io.optical import read_image, write_image
    from sonoptic.optical.sheet import comparison_panels, side_by_side
    from sonoptic.sonar.frame import SonarFrame

    raw = _first_rgb(job)
    if isinstance(raw, SonarFrame):
        panels = [("raw", _grey_rgb(raw.intensity)),
                  ("article", _grey_rgb(enhance_sonar(raw, preset="article").intensity)),
                  ("default", _grey_rgb(enhance_sonar(raw).intensity))]
    else:
        ref = None
        if refdir is not None:
            found = [f for f in sorted(refdir.iterdir())
                     if f.stem == job.src.stem and f.suffix.lower() in IMAGE_EXTENSIONS]
            if found:
                ref = read_image(found[0])
                if ref.shape != raw.shape:
                    raise ValueError(f"{found[0]}: reference of shape {ref.shape}, the "
                                     f"input has {raw.shape}")
        panels = comparison_panels(raw, ref)
    dst = job.dst.with_name(job.dst.stem + ".sheet.jpg")  # "0007_d5_z2.2.png" keeps its dots
    write_image(dst, side_by_side(panels, height=SHEET_HEIGHT), quality=80)
    return dst


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sonoptic.io.optical import read_image, write_image

    if args.params:
        optical, sonar = load_params(args.params, args.preset)
    else:
        optical, sonar = EnhanceParams.preset(args.preset), SonarEnhanceParams.preset(args.preset)
    refdir = Path(args.reference) if args.reference else None
    if refdir is not None and not refdir.is_dir():
        raise ValueError(f"--reference {refdir}: not a folder")
    outdir = Path(args.output)
    if outdir.exists() and not outdir.is_dir():
        raise ValueError(f"-o {outdir}: exists and is not a folder")
    jobs = _plan(list(args.inputs), outdir, args.recursive)
    outdir.mkdir(parents=True, exist_ok=True)
    total = sum(j.units for j in jobs)
    bar = tqdm(total=total, unit="frame", disable=args.quiet or total <= PROGRESS_MIN_ITEMS,
               desc="enhance")
    counts = {"image": 0, "video": 0, "sonar": 0}
    failed = 0
    try:
        for job in jobs:
            try:
                job.dst.parent.mkdir(parents=True, exist_ok=True)
                if job.kind == "image":
                    write_image(job.dst, enhance(read_image(job.src), optical))
                    counts["image"] += 1
                    bar.update(1)
                elif job.kind == "video":
                    counts["video"] += _video_frames(job, optical, bar.update)
                else:
                    counts["sonar"] += _sonar_frames(job, sonar, bar.update)
                if args.sheet:
                    _write_sheet(job, refdir)
            except (SonopticError, ValueError, OSError) as exc:  # report it, do the rest
                bar.write(f"sonoptic: error: {with_source(job.src, exc)}", file=sys.stderr)
                failed += 1
    finally:
        bar.close()
        for job in jobs:  # sources of jobs that failed or never ran
            if job.source is not None:
                job.source.close()
    if not args.quiet:
        print(
            f"enhanced {counts['image']} image(s), {counts['video']} video frame(s), "
            f"{counts['sonar']} sonar frame(s) -> {outdir}"
        )
    return 1 if failed else 0
