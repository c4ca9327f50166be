"""``mimika solve``: solve a take onto a blendshape rig's shapes, one weight curve per shape.

    mimika solve out/Jaw.c3d --rig out/rig.npz --head-transforms out/head_transforms.npy \\
        --shapes face.shapes.npz -o out/jaw.curves.csv [--usd out/jaw_shapes.usdc]

The rig gives the markers' rest positions on the mesh the shapes belong to (``--shapes`` is the
``mimika rig --train-shapes`` file: the neutral and its shapes, in the rig mesh's vertex order);
the take is used in the rig's space, like ``render`` and ``export-usd`` (``--head-transforms``
for a retarget run's take, ``--stabilize`` with ``--layout``, or a take already in head space).
Missing markers drop out of their frame's fit; nothing is filled in. docs/solve.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from mimika._atomic import check_not_input, check_output_path
from mimika.cli.common import add_jaw_options, add_rig_mesh_options, add_stage_units_option, check_jaw_options, head_motion, jaw_motion, note_head_transforms_beside, read_rig_mesh, warn_if_not_in_rig_space
from mimika.cli.export_usd import load_motion
from mimika.engine.jaw import jaw_text
from mimika.engine.missing import fill_missing_displacements
from mimika.engine.rig import Rig
from mimika.engine.solve import ACTIVE_WEIGHT, DEFAULT_SOLVE_RIDGE, DEFAULT_SOLVE_SMOOTH, DEFAULT_SOLVE_SPARSITY, calibration_text, check_calibrate_frame, excluded_shapes, exclusive_groups, marker_weight_vector, parameters_text, shape_bound_vectors, shape_ridge_vector, solve_shapes
from mimika.errors import RigError
from mimika.io.blender import check_script_path, write_blender_script
from mimika.io.curves import check_curve_names, write_curves
from mimika.io.layout import read_layout
from mimika.io.mesh import mesh_files
from mimika.io.shapes import read_shapes
from mimika.io.usd import SUFFIXES
from mimika.io.usd_shapes import write_blendshapes

__all__ = ["register", "run", "parse_bounds", "parse_calibrate_frame", "parse_exclusive", "parse_marker_weight", "parse_shape_bounds",
           "parse_shape_ridge"]


def parse_bounds(text: str) -> tuple[float, float]:
    """``LO:HI`` (``-inf``/``inf`` allowed) as two floats, for ``--bounds``."""
    parts = text.split(":")
    try:
        lo, hi = (float(p) for p in parts) if len(parts) == 2 else (None, None)
    except ValueError:
        lo = hi = None
    if lo is None or np.isnan(lo) or np.isnan(hi) or not lo < hi:
        raise argparse.ArgumentTypeError(f"expected LO:HI with LO < HI (e.g. 0:1, -1:1, 0:inf), got {text!r}")
    return lo, hi


def parse_shape_bounds(text: str) -> tuple[str, tuple[float, float]]:
    """``PATTERN=LO:HI`` (a shape name or shell pattern, bounds as ``--bounds``), for ``--shape-bounds``."""
    pat, eq, rng = text.rpartition("=")
    try:
        if not (eq and pat):
            raise argparse.ArgumentTypeError("")
        return pat, parse_bounds(rng)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected SHAPE=LO:HI with LO < HI (e.g. 'jawOpen=0:0.8', 'jawLeft=-1:1'), "
                                         f"got {text!r}") from None


def parse_calibrate_frame(text: str) -> int | tuple[int, int]:
    """``FRAME`` or ``FIRST:LAST`` (file frame numbers, inclusive, FIRST <= LAST), for ``--calibrate-frame``."""
    parts = text.split(":")
    try:
        got = tuple(int(p) for p in parts) if len(parts) in (1, 2) else ()
    except ValueError:
        got = ()
    if not got or got[0] > got[-1]:
        raise argparse.ArgumentTypeError(f"expected a file frame number or FIRST:LAST (inclusive, FIRST <= LAST; e.g. "
                                         f"12 or 1:20), got {text!r}")
    return got[0] if len(got) == 1 else got


def parse_exclusive(text: str) -> tuple[str, ...]:
    """``A,B[,...]`` (shape names or shell patterns), for ``--exclusive``."""
    group = tuple(p.strip() for p in text.split(","))
    if len(group) < 2 or not all(group):
        raise argparse.ArgumentTypeError(f"expected two or more shape names or patterns joined by commas (e.g. "
                                         f"'jawLeft,jawRight'), got {text!r}")
    return group


def _pattern_number(text: str, *, zero: bool) -> tuple[str, float] | None:
    """``PATTERN=NUMBER`` split, the number finite and > 0 (or >= 0 with ``zero``), or None."""
    pat, eq, x = text.rpartition("=")
    try:
        v = float(x) if eq and pat else float("nan")
    except ValueError:
        return None
    return (pat, v) if np.isfinite(v) and (v > 0 or (zero and v == 0)) else None


def parse_marker_weight(text: str) -> tuple[str, float]:
    """``PATTERN=W`` (a marker label or shell pattern, a weight >= 0), for ``--marker-weight``."""
    got = _pattern_number(text, zero=True)
    if got is None:
        raise argparse.ArgumentTypeError(f"expected LABEL=WEIGHT with a weight >= 0 (e.g. 'Chin*=0.5'), got {text!r}")
    return got


def parse_shape_ridge(text: str) -> tuple[str, float]:
    """``PATTERN=R`` (a shape name or shell pattern, a ridge > 0), for ``--shape-ridge``."""
    got = _pattern_number(text, zero=False)
    if got is None:
        raise argparse.ArgumentTypeError(f"expected SHAPE=RIDGE with a ridge > 0 (e.g. 'cheekPuff*=0.05'), got {text!r}")
    return got


def register(sub) -> None:
    p = sub.add_parser(
        "solve",
        help="solve a take onto a blendshape rig: one weight curve per shape (CSV, UsdSkel blend shapes)",
        description="Per frame, the weights of the shapes (FACS scans, a blendshape rig) that best explain the "
        "markers: one bounded least-squares fit over the whole take, with a ridge, optional smoothing between "
        "frames and an optional L1 term for few active shapes (docs/solve.md).",
    )
    p.add_argument("take", help="marker take (.c3d, .csv, .trc), in the rig's space unless --head-transforms or --stabilize")
    p.add_argument("--rig", required=True, help="rig file (.npz) of the mesh the shapes belong to (mimika rig / retarget)")
    p.add_argument("--shapes", required=True, metavar="NPZ", help="the shapes (.npz: neutral and shapes or deltas, "
                   "the rig mesh's vertex order; the --train-shapes file)")
    p.add_argument("-o", "--output", required=True, help="weight curves (.csv): Frame, Time_s, one column per shape, "
                   "Residual_mm, Markers")
    p.add_argument("--usd", metavar="OUT", help="also write the neutral mesh with UsdSkel blend shapes animated by the "
                   "curves (.usd/.usda/.usdc/.usdz), the head motion on its joint")
    p.add_argument("--mesh", help="with --usd: the rig's mesh file, for its UVs and base-colour texture")
    p.add_argument("--blender-script", metavar="PY",
                   help="with --usd: also write a Python script that imports it into Blender at the take's rate "
                   "(Blender's importer keeps 24 fps): blender --python PY (docs/usd.md, DCC notes)")
    add_rig_mesh_options(p)
    add_jaw_options(p, "solve")
    add_stage_units_option(p, "with --usd: that file")
    p.add_argument("--head-transforms", metavar="NPY", help="(F, 4, 4) head transforms (.npy, as mimika retarget writes "
                   "them): the take is in capture space")
    p.add_argument("--stabilize", action="store_true", help="remove head motion with the layout's rigid markers (needs --layout)")
    p.add_argument("--layout", help="marker layout (.toml): rigid markers for --stabilize")
    p.add_argument("--neutral-frame", type=int, metavar="FRAME", help="with --stabilize: file frame number whose pose "
                   "is head space (default: the first frame)")
    p.add_argument("--calibrate-frame", type=parse_calibrate_frame, metavar="FRAME[:LAST]",
                   help="file frame (or inclusive range, a neutral hold: its mean) where the actor is neutral: its "
                   "markers, in the rig's space, count as every shape at 0 instead of the rig's rest markers, for a "
                   "take whose neutral sits apart from the rig's (markers put on again, another session)")
    p.add_argument("--ridge", type=float, default=DEFAULT_SOLVE_RIDGE, help="pull toward weight 0, relative to a "
                   f"shape's marker motion (1e-12 to 1e12; default {DEFAULT_SOLVE_RIDGE:g})")
    p.add_argument("--smooth", type=float, default=DEFAULT_SOLVE_SMOOTH, help="pull between neighbouring frames, "
                   f"relative likewise and defined at 60 Hz, so the same time span at any rate (0 to 1e12; default {DEFAULT_SOLVE_SMOOTH:g})")
    p.add_argument("--sparsity", type=float, default=DEFAULT_SOLVE_SPARSITY, help="L1 weight for few active shapes "
                   f"(0 to 1e12, needs a lower bound >= 0; default {DEFAULT_SOLVE_SPARSITY:g})")
    p.add_argument("--exclude", action="append", default=[], metavar="PATTERN",
                   help="hold these shapes at weight 0: a name or shell pattern ('eyeLook*'), repeatable; for shapes the "
                        "markers do not capture (eyes, tongue) or that are keyed by hand")
    p.add_argument("--marker-weight", action="append", type=parse_marker_weight, default=[], metavar="LABEL=W",
                   help="trust in a marker, by label or shell pattern ('Chin*=0.5'; 0 drops it; others weigh 1; later "
                        "ones win), repeatable")
    p.add_argument("--bounds", type=parse_bounds, default=(0.0, 1.0), metavar="LO:HI",
                   help="bounds on every weight (default 0:1; -inf and inf allowed, e.g. -1:1 or -inf:inf)")
    p.add_argument("--shape-bounds", action="append", type=parse_shape_bounds, default=[], metavar="SHAPE=LO:HI",
                   help="bounds of some shapes instead, by name or shell pattern ('jawOpen=0:0.8', 'jawLeft=-1:1'; "
                        "later ones win), repeatable")
    p.add_argument("--shape-ridge", action="append", type=parse_shape_ridge, default=[], metavar="SHAPE=R",
                   help="the ridge of some shapes instead of --ridge, by name or shell pattern ('cheekPuff*=0.05' damps "
                        "shapes that flicker on noise; later ones win), repeatable")
    p.add_argument("--exclusive", action="append", type=parse_exclusive, default=[], metavar="A,B[,...]",
                   help="shapes of which at most one is non-zero in a frame ('jawLeft,jawRight'; names or shell "
                        "patterns): where the fit mixes them, all but the largest are held at 0 there, repeatable")
    p.add_argument("--quiet", action="store_true", help="no summary")
    p.set_defaults(func=run)


def run(args) -> int:
    out = Path(args.output)
    if out.suffix.lower() != ".csv":
        raise RigError(f"the curves output must end in .csv, got {out.name!r}")
    outputs = [out]
    if args.usd:
        usd = Path(args.usd)
        if usd.suffix.lower() not in SUFFIXES:
            raise RigError(f"--usd must end in one of {list(SUFFIXES)}, got {usd.name!r}")
        outputs.append(usd)
    if args.layout and not args.stabilize:
        raise RigError("--layout gives --stabilize its rigid markers; add --stabilize")
    if args.neutral_frame is not None and not args.stabilize:
        raise RigError("--neutral-frame picks the head-space pose of --stabilize; add --stabilize")
    if args.mesh and not args.usd:
        raise RigError("--mesh gives the --usd file its UVs and texture; add --usd")
    if args.jaw_markers and not args.usd:
        raise RigError("--jaw-markers adds a jaw joint to the --usd file; add --usd")
    if args.stage_units and not args.usd:
        raise RigError("--stage-units sets the length unit of the --usd file; add --usd")
    check_jaw_options(args, RigError)
    if args.blender_script:
        if not args.usd:
            raise RigError("--blender-script imports the --usd file into Blender; add --usd")
        outputs.append(check_script_path(args.blender_script, name="--blender-script"))
    inputs = [args.take, args.rig, args.shapes, args.layout, args.head_transforms, *(mesh_files(args.mesh) if args.mesh else ())]
    for o in outputs:
        check_output_path(o)
        check_not_input(o, inputs)
    if args.usd and args.mesh and usd.suffix.lower() != ".usdz":  # the texture is written beside the layer
        check_not_input(usd.with_name(f"{usd.stem}_basecolor.png"), inputs)
    take = load_motion(args.take)
    if args.calibrate_frame is not None:
        check_calibrate_frame(args.calibrate_frame, take.first_frame, take.first_frame + take.n_frames - 1,
                              key="--calibrate-frame", take=Path(args.take).name)
    rig = Rig.load(args.rig, labels=take.labels)
    shapes = read_shapes(args.shapes)
    mesh = read_rig_mesh(args, RigError)
    check_curve_names(shapes.names, out)  # before the work: the CSV must be writable at the end
    excluded_shapes(shapes.names, args.exclude)  # a pattern that matches nothing is a typo: said before the work
    marker_weight_vector(rig.labels, dict(args.marker_weight) or None)
    lo, hi = shape_bound_vectors(shapes.names, args.bounds[0], args.bounds[1], dict(args.shape_bounds) or None)
    exclusive_groups(shapes.names, args.exclusive, lo, hi)
    shape_ridge_vector(shapes.names, args.ridge, dict(args.shape_ridge) or None)
    take, head_T = head_motion(args, take, read_layout(args.layout) if args.layout else None, RigError)
    no_pose = np.zeros(take.n_frames, bool) if head_T is None else ~np.isfinite(head_T).all(axis=(1, 2))
    if no_pose.any() and args.usd:  # as export-usd: the head joint needs a pose on every frame
        raise RigError(f"head stabilisation failed on {int(no_pose.sum())} frames (first: file frame "
                       f"{take.first_frame + int(np.flatnonzero(no_pose)[0])}); fill the rigid markers' gaps first "
                       "(mimika clean), or write the curves without --usd (those frames stay unsolved)")
    pos = take.positions[:, rig.order_of(take.labels)]
    warn_if_not_in_rig_space(rig, pos, "solve", None if head_T is not None else " needs its --head-transforms")
    jaw = None  # before the solve: bad jaw markers are said before the work
    if args.usd and args.jaw_markers:  # on every frame, missing markers filled as export-usd fills them
        jaw = jaw_motion(args, rig, fill_missing_displacements(rig, pos)[0], RigError)
    t0 = time.perf_counter()
    curves = solve_shapes(rig, shapes, take, ridge=args.ridge, smooth=args.smooth, sparsity=args.sparsity,
                          lower=args.bounds[0], upper=args.bounds[1], exclude=args.exclude,
                          marker_weights=dict(args.marker_weight) or None, shape_bounds=dict(args.shape_bounds) or None,
                          exclusive=args.exclusive or None, shape_ridge=dict(args.shape_ridge) or None,
                          neutral=args.calibrate_frame)
    seconds = time.perf_counter() - t0
    if args.usd:
        rep = write_blendshapes(usd, shapes, rig.faces, curves, head_transforms=head_T, mesh=mesh, rig=rig, jaw=jaw,
                                stage_units=args.stage_units or "mm")
        if args.blender_script:
            write_blender_script(args.blender_script, rep.path, rate=rep.rate, start=rep.start_frame, end=rep.end_frame)
    write_curves(curves, out)
    if not args.quiet:
        _summary(curves, seconds, out, args.usd, int(no_pose.sum()), args.stage_units)
        if args.blender_script:
            print(f"wrote {args.blender_script} (blender --python {args.blender_script}: imports {Path(args.usd).name} "
                  f"at {rep.rate:g} fps)")
        if jaw is not None:
            print(jaw_text(jaw))
    sys.stdout.flush()
    note_head_transforms_beside(args, take)
    return 0


def _summary(curves, seconds: float, out: Path, usd, no_pose: int = 0, stage_units: str | None = None) -> None:
    st = curves.stats()
    n = st["solved_frames"]
    p = curves.parameters
    settings = parameters_text(p)
    print(f"solved {n} of {curves.n_frames} frames onto {len(curves.names)} shapes in {seconds:.2f} s ({settings})")
    if p.get("calibration"):
        print(calibration_text(p["calibration"]))
    if p.get("exclusive"):
        held, rounds = curves.solver["exclusive_held"], curves.solver["exclusive_rounds"]
        print(f"exclusive groups: {held} frame-shape weights held at 0 where a group mixed its shapes "
              f"({rounds} round{'s' * (rounds != 1)} after the first solve)")
    if n:
        print(f"marker residual RMS {st['residual_rms_mm']:.3f} mm, worst {st['worst_mm']:.3f} mm at frame "
              f"{st['worst_frame']}; {st['active_per_frame']:.1f} shapes active per frame (|w| > {ACTIVE_WEIGHT:g})")
        peak = st["peak"]
        top = np.argsort(-peak, kind="stable")[:5]
        print("largest: " + ", ".join(f"{curves.names[k]} {peak[k]:.2f}" for k in top))
    if n < curves.n_frames:
        why = f" ({no_pose} of them where --stabilize found no head pose)" if no_pose else ""
        print(f"{curves.n_frames - n} frames had no visible marker{why}: their weights are empty cells (NaN)")
    print(f"wrote {out}")
    if usd:
        print(f"wrote {usd}" + (f" (lengths in {stage_units})" if stage_units not in (None, "mm") else ""))
