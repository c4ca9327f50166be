"""``mimika diff REF OUT``: compare frame sequences (PNG/EXR), point caches (.npy/.npz) and USD
exports (skinned by UsdSkel) with ``--geometry``, marker takes (.c3d/.csv/.trc) and shape curves
(a solve's .csv).

Exit status 0 within tolerance, 1 not, 2 bad input (missing frames, a size mismatch, ...).
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from mimika._atomic import atomic_open, check_not_input
from mimika._junit import Case, write_junit
from mimika.errors import OutputError, RenderError
from mimika.io.curves import is_curves_csv, read_curves
from mimika.io.takes import read_take
from mimika.io.usd import SUFFIXES as USD_SUFFIXES
from mimika.io.usd import skinned_points
from mimika.render.diff import (
    DEFAULT_MAX_FRACTION,
    HAVE_FLIP,
    IMAGE_SUFFIXES,
    compare_curves,
    compare_points,
    compare_sequences,
    compare_takes,
    load_point_cache,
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


def _per255(v: float) -> str:
    """A threshold in 255ths as the summary prints it: two decimals, or 4 significant digits past
    a million (``--threshold 1e300`` printed a number of 300 digits)."""
    x = v * 255
    return f"{x:.2f}" if x < 1e6 else f"{x:.4g}"


def register(sub) -> None:
    p = sub.add_parser("diff", help="compare two frame sequences, point caches, USD exports, marker takes or shape curves "
                       "(exit 0 same, 1 differ, 2 bad input)",
                       description="Compare REF and OUT: images (files or folders of numbered .png/.exr frames "
                       "matched by frame number; an EXR's RGBA, and with --depth and --normals its Z and N) or, with --geometry, "
                       "point caches (.npy/.npz of (F, n, 3), mm) and USD exports (.usd .usda .usdc .usdz: the mesh as "
                       "UsdSkel skins it, or its point cache, in mm), frame by frame. Two marker takes (.c3d .trc .csv) "
                       "are compared marker by label (mm), two solves' curves (.csv) shape by name (weight units), "
                       "frame by frame number, without --geometry.")
    p.add_argument("ref", help="the reference: a frame file or a folder of numbered frames (or, with --geometry, a point "
                   "cache or USD export)")
    p.add_argument("out", help="what is compared with it, of the same kind")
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
    p.add_argument("--junit", metavar="XML", help="write a JUnit XML report here, a test case per frame (failing frames "
                   "as failures, with their numbers), for a CI server's test view")
    p.add_argument("--geometry", action="store_true",
                   help="compare point caches (.npy/.npz) or USD exports instead of images; two USD files must hold the same time codes")
    p.add_argument("--tolerance", type=float, default=None, help="--geometry and takes: largest point or marker distance "
                   "in mm; curves: largest weight difference (default 0.001)")
    p.add_argument("--verbose", action="store_true", help="images: a line for every frame; by default only failing frames "
                   "get one, then the summary (with the worst frame); not with --geometry (one summary line)")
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


def _points(path) -> tuple:
    """(time codes or None, (F, n, 3) mm) of a point cache, or of a USD export as UsdSkel skins it."""
    if Path(path).suffix.lower() in USD_SUFFIXES:
        return skinned_points(path, mm=True)
    return None, load_point_cache(path)


def _compare_geometry(ref, out, tolerance: float):
    (ta, a), (tb, b) = _points(ref), _points(out)
    if ta is not None and tb is not None and not np.array_equal(ta, tb):
        def span(t):
            return f"{len(t)} time codes {t[0]:g}..{t[-1]:g}" if len(t) else "no time codes"
        raise RenderError(f"the USD files hold other frames: {ref} has {span(ta)}, {out} has {span(tb)} "
                          "(export the same --frames)")
    return compare_points(a, b, tolerance=tolerance, frames=ta if ta is not None else tb, names=(ref, out))


_TAKE_SUFFIXES = (".c3d", ".trc", ".csv")
_GEOMETRY_SUFFIXES = (*USD_SUFFIXES, ".npy", ".npz")
_KIND = {"take": "marker take", "curves": "curves file"}


def _data_kind(path) -> str | None:
    """``"take"``, ``"curves"`` (a solve's CSV: its header ends Residual_mm,Markers) or None."""
    p = Path(path)
    if p.suffix.lower() not in _TAKE_SUFFIXES or p.is_dir():
        return None
    if not p.exists():  # said as missing, not as a take beside a curves file
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(path))
    return "curves" if p.suffix.lower() == ".csv" and is_curves_csv(p) else "take"


def _compare_data(kind: str, ref, out, tolerance: float):
    """(GeometryDiff, the names its points index, their unit) of two takes or two curves files."""
    if kind == "take":
        a, b = read_take(ref), read_take(out)
        return compare_takes(a, b, tolerance=tolerance, names=(ref, out)), a.labels, "markers"
    a, b = read_curves(ref), read_curves(out)
    return compare_curves(a, b, tolerance=tolerance, names=(ref, out)), a.names, "shapes"


def _frame_line(f) -> str:
    """One frame's line: max, share over, RMSE, PSNR, shift (1/255 units), FLIP, data passes, heat map."""
    tag = "ok  " if f.passed else "FAIL"
    flip = "" if f.flip_mean is None else f" flip {f.flip_mean:.4f}"
    hm = f" heatmap {f.heatmap}" if f.heatmap else ""
    data_passes = "".join(f"; {k} max {v['max_abs']:.3g}{' mm' if k == 'Z' else ''}, {v['fraction_over'] * 100:.3f}% over"
                          f"{'' if v['passed'] else ' (FAIL)'}" for k, v in (f.passes or {}).items())
    return (f"{tag} frame {'-' if f.frame is None else f.frame}: max {f.max_abs * 255:.1f}/255, "
            f"{f.fraction_over * 100:.3f}% over, rmse {f.rmse * 255:.3f}/255, psnr {f.psnr:.2f} dB, "
            f"shift {f.mean_shift * 255:+.3f}/255{flip}{data_passes}{hm}")


def _data_cases(data: dict, unit: str, what: str, tolerance: float) -> list[tuple[object, str | None, str]]:
    """(frame, failure or None, line) of each frame of a points, takes or curves comparison."""
    cases = []
    for f in data["frames"]:
        at = f" ({what} {f['worst'] if 'worst' in f else f['worst_point']})" if f["max_distance"] > 0 else ""
        line = f"frame {f['frame']}: largest distance {f['max_distance']:.3g}{unit}{at}, tolerance {tolerance:g}{unit}"
        if f["nan_mismatch"]:
            line += f"; {f['nan_mismatch']} missing in one only"
        bad = not f["max_distance"] <= tolerance or bool(f["nan_mismatch"])  # NaN (inf - inf) fails, as the verdict does
        cases.append((f["frame"], line if bad else None, line))
    return cases


def _write_junit(args, cases, elapsed: float, properties: dict) -> None:
    suite = f"mimika diff {Path(args.ref).name} {Path(args.out).name}"
    cls = "mimika.diff." + Path(args.out).name.replace(".", "_")  # CI servers split a class name at its dots
    write_junit(args.junit, suite, [Case(f"frame {'-' if k is None else k}", cls, failure=fail, details=line)
                                    for k, fail, line in cases],
                properties={"ref": args.ref, "out": args.out, **properties}, time=elapsed)


def run(args) -> int:
    t0 = time.perf_counter()
    image_opts = {"--threshold": args.threshold, "--max-fraction": args.max_fraction, "--heatmaps": args.heatmaps, "--ext": args.ext,
                  "--depth": args.depth, "--normals": args.normals, "--max-shift": args.max_shift}
    kinds = (_data_kind(args.ref), _data_kind(args.out))
    if kinds[0] != kinds[1] and None not in kinds:
        raise RenderError(f"expected two files of one kind, got a {_KIND[kinds[0]]} ({args.ref}) and a {_KIND[kinds[1]]} "
                          f"({args.out})")
    data_kind = kinds[0] if kinds[0] == kinds[1] else None
    if data_kind is None and any(kinds):
        k = 0 if kinds[0] else 1
        raise RenderError(f"expected two marker takes or two curves files, got a {_KIND[kinds[k]]} "
                          f"({(args.ref, args.out)[k]}) beside {(args.out, args.ref)[k]}")
    if args.geometry or data_kind:
        given = [k for k, v in image_opts.items() if v is not None]
        what = f"two {_KIND[data_kind]}s compare" if data_kind else "--geometry compares point caches"
        if given:
            raise RenderError(f"{', '.join(given)} compare{'s' if len(given) == 1 else ''} images; {what} with "
                              "--tolerance: drop one")
        if args.verbose:  # it would be ignored: --geometry has no per-frame lines
            raise RenderError(f"--verbose prints a line per image frame; {what} in one summary line (--report "
                              "writes every frame's distance): drop --verbose")
        args.tolerance = 1e-3 if args.tolerance is None else args.tolerance
    else:
        geometric = [x for x in (args.ref, args.out) if Path(x).suffix.lower() in _GEOMETRY_SUFFIXES]
        if geometric:  # a USD export or a point cache: what --geometry compares, not an image
            raise RenderError(f"{geometric[0]}: USD exports and point caches (.npy/.npz) compare with --geometry "
                              "(the skinned mesh, frame by frame, mm): add --geometry")
        if args.tolerance is not None:
            raise RenderError("--tolerance is the point distance of --geometry; add --geometry, or use --threshold for images")
        args.threshold = parse_fraction("2/255") if args.threshold is None else args.threshold
        args.max_fraction = DEFAULT_MAX_FRACTION if args.max_fraction is None else args.max_fraction
    inputs = [args.ref, args.out]
    for x in (args.ref, args.out):  # the frames inside input folders are inputs too (not a report there)
        if Path(x).is_dir():
            inputs += sorted(f for f in Path(x).iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    if args.report:
        check_not_input(args.report, inputs)
    if args.junit:
        check_not_input(args.junit, inputs)
        if args.report and Path(args.junit).resolve() == Path(args.report).resolve():
            raise OutputError(f"--junit and --report must be two files, got {args.junit!r} for both")
    if args.heatmaps and not args.geometry:
        h = Path(args.heatmaps).resolve()
        if h in (Path(args.ref).resolve(), Path(args.out).resolve()):
            raise OutputError(f"--heatmaps must be a folder of its own, not an input folder, got {args.heatmaps!r}")
        if Path(args.heatmaps).exists() and not Path(args.heatmaps).is_dir():
            raise OutputError(f"--heatmaps must be a folder, got the file {args.heatmaps!r}")
        # each heat map is checked against the compared files by compare_sequences, before the first is written
    if data_kind:
        g, names, what = _compare_data(data_kind, args.ref, args.out, args.tolerance)
        data = g.as_dict()
        for f in data["frames"]:
            f["worst"] = names[f["worst_point"]]
        if not args.quiet:
            unit = " mm" if data_kind == "take" else ""
            dmax = data["max_distance"]
            worst = max(data["frames"], key=lambda f: f["max_distance"])
            at = f" ({worst['worst']}, frame {worst['frame']})" if dmax > 0 else ""
            bad = list(g.failed())
            nan = sum(1 for m in g.nan_mismatch if m)
            print(f"{'PASS' if g.passed else 'FAIL'}: {len(g.max_distance)} frames x {len(names)} {what}, largest "
                  f"{'marker distance' if data_kind == 'take' else 'weight difference'} {dmax:.3g}{unit}{at} (tolerance "
                  f"{g.tolerance:g}{unit}), {len(bad)} frames over"
                  + (f" or {'missing' if data_kind == 'take' else 'unsolved'} in one only ({nan})" if nan else "")
                  + f"{': ' + str(bad[:10]) + (' ...' if len(bad) > 10 else '') if bad else ''}")
        passed = g.passed
        cases = _data_cases(data, " mm" if data_kind == "take" else "", "marker" if data_kind == "take" else "shape",
                            g.tolerance)
        props = {"tolerance": g.tolerance}
    elif args.geometry:
        g = _compare_geometry(args.ref, args.out, args.tolerance)
        data = g.as_dict()
        if not args.quiet:
            worst = max(data["frames"], key=lambda f: f["max_distance"], default=None)
            at = "" if worst is None or not worst["max_distance"] > 0 else f" (point {worst['worst_point']}, frame {worst['frame']})"
            bad = list(g.failed())
            nan = sum(1 for m in g.nan_mismatch if m)
            print(f"{'PASS' if g.passed else 'FAIL'}: {len(g.max_distance)} frames, largest point distance "
                  f"{data['max_distance']:.3g} mm{at} (tolerance {g.tolerance:g} mm), {len(bad)} frames over"
                  + (f" or with NaN points at other places ({nan})" if nan else "")
                  + f"{': ' + str(bad[:10]) + (' ...' if len(bad) > 10 else '') if bad else ''}")
        passed = g.passed
        cases = _data_cases(data, " mm", "point", g.tolerance)
        props = {"tolerance": g.tolerance}
    else:
        rep = compare_sequences(args.ref, args.out, threshold=args.threshold, max_fraction=args.max_fraction,
                                suffix=None if args.ext is None else f".{args.ext}",
                                heatmap_dir=args.heatmaps, depth_tolerance=args.depth, normal_tolerance=args.normals,
                                max_shift=args.max_shift)
        data = rep.as_dict()
        if not args.quiet:
            for f in rep.frames:
                if args.verbose or not f.passed:
                    print(_frame_line(f))
            # the worst frame: a failing one first (its colour, a data pass or its shift failed), then by colour
            worst = max(rep.frames, key=lambda f: (not f.passed, f.fraction_over, f.max_abs), default=None)
            print(f"{'PASS' if rep.passed else 'FAIL'}: {len(rep.frames) - len(rep.failed)}/{len(rep.frames)} frames within "
                  f"{_per255(args.threshold)}/255 on all but {args.max_fraction * 100:g}% of pixels"
                  + ("" if worst is None else f"; worst frame {'-' if worst.frame is None else worst.frame}: "
                     f"max {worst.max_abs * 255:.1f}/255, {worst.fraction_over * 100:.3f}% over")
                  + ("" if HAVE_FLIP else " (FLIP: flip-evaluator not installed)"))
        passed = rep.passed
        allowed = f" (allowed: {args.max_fraction * 100:g}% of pixels over {_per255(args.threshold)}/255)"
        cases = [(f.frame, None if f.passed else _frame_line(f)[5:] + allowed, f"{f.ref} against {f.out}: {_frame_line(f)[5:]}")
                 for f in rep.frames]
        props = {"threshold": args.threshold, "max_fraction": args.max_fraction, "max_shift": args.max_shift,
                 "depth": args.depth, "normals": args.normals}
    if args.junit:
        _write_junit(args, cases, time.perf_counter() - t0, props)
    if args.report:
        with atomic_open(Path(args.report), "w", encoding="utf-8") as fh:
            json.dump(_finite(data), fh, indent=2, allow_nan=False)
            fh.write("\n")
    return 0 if passed else 1
