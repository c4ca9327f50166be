"""``mimika diff REF OUT``: compare frame sequences (PNG/EXR) or point caches (.npy/.npz).

Exit status 0 within tolerance, 1 not, 2 bad input (missing frames, a size mismatch, ...).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from mimika._atomic import atomic_open, check_not_input
from mimika.errors import OutputError, RenderError
from mimika.render.diff import (
    DEFAULT_MAX_FRACTION,
    HAVE_FLIP,
    compare_point_caches,
    compare_sequences,
)

__all__ = ["register", "run", "parse_fraction"]


def parse_fraction(text: str) -> float:
    """``0.01``, ``2/255`` or ``0.1%`` -> float."""
    t = text.strip()
    try:
        if t.endswith("%"):
            v = float(t[:-1]) / 100.0
        elif "/" in t:
            a, b = t.split("/", 1)
            v = float(a) / float(b)
        else:
            v = float(t)
    except (ValueError, ZeroDivisionError):
        raise argparse.ArgumentTypeError(f"expected a number like 0.008, 2/255 or 0.1%, got {text!r}") from None
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def register(sub) -> None:
    p = sub.add_parser("diff", help="compare two frame sequences or point caches (exit 0 same, 1 differ, 2 bad input)",
                       description="Compare REF and OUT: images (files or folders of numbered .png/.exr frames "
                       "matched by frame number; an EXR's RGBA, and with --depth and --normals its Z and N) or, with --geometry, "
                       "point caches (.npy/.npz of (F, n, 3), mm).")
    p.add_argument("ref")
    p.add_argument("out")
    p.add_argument("--threshold", type=parse_fraction, default=None,
                   help="per-pixel difference that counts as a change, max over RGBA (default 2/255)")
    p.add_argument("--max-fraction", type=parse_fraction, default=None,
                   help="largest fraction of changed pixels allowed per frame (default 0.001 = 0.1%%)")
    p.add_argument("--max-shift", type=parse_fraction, default=None, metavar="X",
                   help="also fail a frame whose mean signed difference (each value capped at the threshold) is beyond "
                        "+-X: a light or gain changed by 1%% over the picture (0.05/255 catches it)")
    p.add_argument("--depth", type=float, default=None, metavar="MM",
                   help="EXR frames: also compare the Z pass; a change over MM counts (inf, no surface, equals only inf)")
    p.add_argument("--normals", type=float, default=None, metavar="TOL",
                   help="EXR frames: also compare the N pass; a change over TOL in any component counts")
    p.add_argument("--heatmaps", help="folder for a heat-map PNG of each failing frame")
    p.add_argument("--ext", choices=("png", "exr"), help="compare only frames of this kind in folders (default: the "
                   "kind REF holds; needed when REF holds both, as render --exr writes them)")
    p.add_argument("--report", help="write a JSON report here")
    p.add_argument("--geometry", action="store_true", help="compare point caches instead of images")
    p.add_argument("--tolerance", type=float, default=None, help="--geometry: largest point distance in mm (default 0.001)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=run)


def _finite(x):
    """JSON has no inf/NaN: write them as the strings "inf", "-inf", "nan"."""
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    return x


def run(args) -> int:
    image_opts = {"--threshold": args.threshold, "--max-fraction": args.max_fraction, "--heatmaps": args.heatmaps, "--ext": args.ext,
                  "--depth": args.depth, "--normals": args.normals, "--max-shift": args.max_shift}
    if args.geometry:
        given = [k for k, v in image_opts.items() if v is not None]
        if given:
            raise RenderError(f"{', '.join(given)} compare images; --geometry compares point caches (--tolerance): drop one")
        args.tolerance = 1e-3 if args.tolerance is None else args.tolerance
    else:
        if args.tolerance is not None:
            raise RenderError("--tolerance is the point distance of --geometry; add --geometry, or use --threshold for images")
        args.threshold = parse_fraction("2/255") if args.threshold is None else args.threshold
        args.max_fraction = DEFAULT_MAX_FRACTION if args.max_fraction is None else args.max_fraction
    inputs = [args.ref, args.out]
    for x in (args.ref, args.out):  # the frames inside input folders are inputs too
        if Path(x).is_dir():
            inputs += sorted(Path(x).iterdir())
    if args.report:
        check_not_input(args.report, inputs)
    if args.heatmaps and not args.geometry:
        h = Path(args.heatmaps).resolve()
        if h in (Path(args.ref).resolve(), Path(args.out).resolve()):
            raise OutputError(f"--heatmaps must be a folder of its own, not an input folder, got {args.heatmaps!r}")
        if Path(args.heatmaps).exists() and not Path(args.heatmaps).is_dir():
            raise OutputError(f"--heatmaps must be a folder, got the file {args.heatmaps!r}")
        # each heat map is checked against the compared files by compare_sequences, before the first is written
    if args.geometry:
        g = compare_point_caches(args.ref, args.out, tolerance=args.tolerance)
        data = g.as_dict()
        if not args.quiet:
            worst = data["max_distance"]
            bad = [f["frame"] for f in data["frames"] if f["max_distance"] > g.tolerance or f["nan_mismatch"]]
            print(f"{'PASS' if g.passed else 'FAIL'}: {len(g.max_distance)} frames, largest point distance "
                  f"{worst:.3g} mm (tolerance {g.tolerance:g} mm), {len(bad)} frames over{': ' + str(bad[:10]) if bad else ''}")
        passed = g.passed
    else:
        rep = compare_sequences(args.ref, args.out, threshold=args.threshold, max_fraction=args.max_fraction,
                                suffix=None if args.ext is None else f".{args.ext}",
                                heatmap_dir=args.heatmaps, depth_tolerance=args.depth, normal_tolerance=args.normals,
                                max_shift=args.max_shift)
        data = rep.as_dict()
        if not args.quiet:
            for f in rep.frames:
                tag = "ok  " if f.passed else "FAIL"
                flip = "" if f.flip_mean is None else f" flip {f.flip_mean:.4f}"
                hm = f" heatmap {f.heatmap}" if f.heatmap else ""
                data_passes = "".join(f"; {k} max {v['max_abs']:.3g}{' mm' if k == 'Z' else ''}, {v['fraction_over'] * 100:.3f}% over"
                                      f"{'' if v['passed'] else ' (FAIL)'}" for k, v in (f.passes or {}).items())
                print(f"{tag} frame {'-' if f.frame is None else f.frame}: max {f.max_abs * 255:.1f}/255, "
                      f"{f.fraction_over * 100:.3f}% over, rmse {f.rmse * 255:.3f}/255, psnr {f.psnr:.2f} dB, "
                      f"shift {f.mean_shift * 255:+.3f}/255{flip}{data_passes}{hm}")
            print(f"{'PASS' if rep.passed else 'FAIL'}: {len(rep.frames) - len(rep.failed)}/{len(rep.frames)} frames within "
                  f"{args.threshold * 255:.2f}/255 on all but {args.max_fraction * 100:g}% of pixels"
                  f"{'' if HAVE_FLIP else ' (FLIP: flip-evaluator not installed)'}")
        passed = rep.passed
    if args.report:
        with atomic_open(Path(args.report), "w", encoding="utf-8") as fh:
            json.dump(_finite(data), fh, indent=2, allow_nan=False)
            fh.write("\n")
    return 0 if passed else 1
