"""``sonoptic metrics``: UIQM and UCIQE of image files and folders, and full-reference
scores (PSNR, SSIM, CIEDE2000) against a folder of references.

Examples
--------
``sonoptic metrics shots/ --json``
``sonoptic metrics a.jpg b.png --uiqm-convention funie --uciqe-convention matlab --csv``
``sonoptic metrics enhanced/ --reference data/optical/reference --csv``
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import warnings
from pathlib import Path
from typing import Any

from sonoptic.errors import SonopticError, with_source
from sonoptic.io.optical import iter_images, read_image
from sonoptic.metrics import UCIQE_CONVENTIONS, UIQM_CONVENTIONS, uciqe, uiqm
from sonoptic.metrics.reference import FULL_REFERENCE_IMPLEMENTATIONS, full_reference

__all__ = ["FIELDS", "REFERENCE_FIELDS", "find_reference", "register", "run", "score_file"]

#: Keys of every JSON object / CSV column, in output order.
FIELDS: tuple[str, ...] = (
    "file",
    "width",
    "height",
    "uiqm",
    "uicm",
    "uism",
    "uiconm",
    "uciqe",
    "sigma_c",
    "con_l",
    "mu_s",
    "uiqm_convention",
    "uciqe_convention",
)
#: Keys added with ``--reference`` (after :data:`FIELDS`). ``psnr``, ``ssim`` and
#: ``ciede2000`` are empty (CSV) / null (JSON) for an image without a reference;
#: ``*_implementation`` names the scikit-image function behind each.
REFERENCE_FIELDS: tuple[str, ...] = (
    "reference",
    "psnr",
    "ssim",
    "ciede2000",
    "psnr_implementation",
    "ssim_implementation",
    "ciede2000_implementation",
)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``metrics`` subcommand to the CLI's subparsers."""
    p = sub.add_parser(
        "metrics",
        help="UIQM and UCIQE of images (files or folders)",
        description=(
            "Score optical images with UIQM (and UICM, UISM, UIConM) and UCIQE (and "
            "sigma_c, con_l, mu_s). Every number names the convention that made it; "
            "'sonoptic' is the documented default, the others reproduce public "
            "implementations value for value."
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="image files or folders")
    p.add_argument(
        "--uiqm-convention",
        default="sonoptic",
        choices=[*UIQM_CONVENTIONS, "default"],
        help="UIQM convention (default: %(default)s)",
    )
    p.add_argument(
        "--uciqe-convention",
        default="sonoptic",
        choices=[*UCIQE_CONVENTIONS, "default"],
        help="UCIQE convention (default: %(default)s)",
    )
    p.add_argument("--reference", metavar="DIR", default=None,
                   help="folder of reference images: add PSNR, SSIM (RGB) and mean CIEDE2000 "
                        "(scikit-image) against the reference with the same file stem")
    p.add_argument("-r", "--recursive", action="store_true", help="descend into sub-folders")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="print a JSON list of objects")
    fmt.add_argument("--csv", action="store_true", help="print CSV with a header row")
    p.set_defaults(func=run)


def score_file(path: Path, *, uiqm_convention: str, uciqe_convention: str) -> dict[str, Any]:
    """All metrics of one image file as a dict with the keys :data:`FIELDS`."""
    rgb = read_image(path)
    q = uiqm(rgb, convention=uiqm_convention)
    c = uciqe(rgb, convention=uciqe_convention)
    return {
        "file": str(path),
        "width": int(rgb.shape[1]),
        "height": int(rgb.shape[0]),
        "uiqm": q.uiqm,
        "uicm": q.uicm,
        "uism": q.uism,
        "uiconm": q.uiconm,
        "uciqe": c.uciqe,
        "sigma_c": c.sigma_c,
        "con_l": c.con_l,
        "mu_s": c.mu_s,
        "uiqm_convention": q.convention,
        "uciqe_convention": c.convention,
    }


def find_reference(refdir: Path, stem: str) -> Path | None:
    """The image file in ``refdir`` whose stem is ``stem`` (None if there is none).

    Raises
    ------
    ValueError
        Several images share the stem (e.g. ``a.jpg`` and ``a.png``).
    """
    from sonoptic.io import IMAGE_EXTENSIONS

    found = sorted(f for f in refdir.iterdir()
                   if f.is_file() and f.stem == stem and f.suffix.lower() in IMAGE_EXTENSIONS)
    if len(found) > 1:
        raise ValueError(f"{refdir}: several references for {stem!r}: "
                         f"{', '.join(f.name for f in found)}")
    return found[0] if found else None


def _reference_scores(path: Path, refdir: Path) -> dict[str, Any]:
    ref = find_reference(refdir, path.stem)
    row: dict[str, Any] = {"reference": None if ref is None else str(ref),
                           "psnr": None, "ssim": None, "ciede2000": None}
    row.update({f"{k}_implementation": v for k, v in FULL_REFERENCE_IMPLEMENTATIONS.items()})
    if ref is not None:
        try:
            row.update(full_reference(read_image(path), read_image(ref)).as_dict())
        except ValueError as exc:
            raise ValueError(f"against {ref}: {exc}") from None
    return row


def run(args: argparse.Namespace) -> int:
    """Score every image and print a table, JSON or CSV to stdout."""
    paths = list(iter_images(args.inputs, recursive=args.recursive))
    if not paths:
        raise ValueError(f"no image files found in {', '.join(map(str, args.inputs))}")
    refdir = Path(args.reference) if args.reference else None
    if refdir is not None and not refdir.is_dir():
        raise ValueError(f"--reference {refdir}: not a folder")
    fields = list(FIELDS) + (list(REFERENCE_FIELDS) if refdir is not None else [])
    rows = []
    failed = 0
    for path in paths:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                row = score_file(
                    path,
                    uiqm_convention=args.uiqm_convention,
                    uciqe_convention=args.uciqe_convention,
                )
                if refdir is not None:
                    row.update(_reference_scores(path, refdir))
                rows.append(row)
            except (SonopticError, ValueError, OSError) as exc:  # report it, score the rest
                print(f"sonoptic: error: {with_source(path, exc)}", file=sys.stderr)
                failed += 1
        for w in caught:
            print(f"sonoptic: warning: {path}: {w.message}", file=sys.stderr)
    if not rows:
        return 1
    if args.json:
        print(json.dumps(rows, indent=2))
    elif args.csv:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (repr(v) if isinstance(v, float) else "" if v is None else v)
                             for k, v in row.items()})
        sys.stdout.write(buf.getvalue())
    else:
        name_w = max(len("file"), *(len(r["file"]) for r in rows))
        extra = f"  {'PSNR dB':>8} {'SSIM':>7} {'dE2000':>7}" if refdir is not None else ""
        print(
            f"{'file':<{name_w}}  {'UIQM':>8} {'UICM':>8} {'UISM':>8} {'UIConM':>8}  "
            f"{'UCIQE':>8}{extra}   (UIQM: {rows[0]['uiqm_convention']}, "
            f"UCIQE: {rows[0]['uciqe_convention']})"
        )
        for r in rows:
            line = (f"{r['file']:<{name_w}}  {r['uiqm']:8.4f} {r['uicm']:8.4f} "
                    f"{r['uism']:8.4f} {r['uiconm']:8.4f}  {r['uciqe']:8.4f}")
            if refdir is not None:
                line += ("  " + " ".join(f"{'-':>{w}}" for w in (8, 7, 7)) if r["psnr"] is None
                         else f"  {r['psnr']:8.3f} {r['ssim']:7.4f} {r['ciede2000']:7.3f}")
            print(line)
        if refdir is not None:
            print("full-reference scores by scikit-image: "
                  + "; ".join(f"{k}: {v}" for k, v in FULL_REFERENCE_IMPLEMENTATIONS.items()))
    return 1 if failed else 0
