"""``mimika retarget``: carry a take onto a new actor's scan and rig it (METHOD.md §9).

Writes into the output folder: the retargeted take on the target face in the target's space
(``<take>.c3d`` and ``<take>.csv``, head motion included), the target rig (``rig.npz``), the
head transforms (``head_transforms.npy``, (F, 4, 4) target head space -> target space), the
target fiducials used (``fiducials.json``) and a summary (``retarget.json``). Every file is
written to a temporary first, and all are renamed into place once every one is written (the
summary last), so a run that fails or is stopped while writing leaves the folder as it was; an
existing output folder is reused, its files replaced, unless its
``retarget.json`` says it holds another take's retarget (its ``<take>.c3d`` would stay beside
this run's rig and head transforms, which do not fit it): that is refused.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from mimika._atomic import atomic_path, check_not_input
from mimika.cli.common import (
    LOW_CONFIDENCE,
    add_rig_build_options,
    add_training_options,
    non_negative_seconds,
    rig_build_options,
    training_ridge,
)
from mimika.engine import fill_gaps_report, find_swaps
from mimika.engine.gaps import DEFAULT_MAX_GAP
from mimika.engine.neck import neck_summary
from mimika.engine.retarget import retarget
from mimika.engine.swaps import describe_swaps
from mimika.engine.train import train_rig, training_summary
from mimika.engine.weights import negative_weight_counts
from mimika.errors import LayoutError, RetargetError
from mimika.io import load_fiducial_template, read_shapes, read_fiducials, read_layout, read_mesh, read_take, write_fiducials, write_take
from mimika.io.c3d import c3d_frames_problem, read_c3d_extras
from mimika.io.mesh import check_head_size, mesh_files

__all__ = ["register", "run", "parse_gain", "check_no_other_take"]


def parse_gain(text: str) -> tuple[str, float]:
    """``GROUP=VALUE`` -> (group, value)."""
    name, eq, value = text.partition("=")
    try:
        v = float(value)
    except ValueError:
        v = float("nan")
    if not eq or not name or not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected GROUP=GAIN like mouth=1.2, got {text!r}")
    return name, v


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "retarget",
        help="retarget a take onto a new actor's scan and build its rig",
        description="Retarget a marker take onto a target scan through facial fiducials: the take is "
        "gap-filled and head-stabilised, a thin-plate warp maps the source fiducial markers onto "
        "the target's fiducials (found automatically or given), the warped markers are placed on "
        "the target surface (Eq. 2) and every frame's displacement is carried through the warp's "
        "Jacobian. The target rig is built from the placed markers.",
    )
    p.add_argument("take", help="source take (.c3d, .csv, .trc)")
    p.add_argument("--layout", required=True, help="marker layout (.toml): fiducials, rigid markers, groups")
    p.add_argument("--target", required=True, help="target scan (.glb .obj .ply .stl ...), +Y up, face +Z")
    p.add_argument("--target-fiducials", metavar="JSON", help="given target fiducials (default: found automatically)")
    p.add_argument("--units", choices=("mm", "cm", "m"), help="target scan units (default: its sidecar or a guess)")
    p.add_argument("--preprocess", action="store_true", help="clean the scan first (largest connected piece, non-manifold "
                   "parts, small holes; docs/meshes.md), e.g. a head with separate eyes and teeth; renumbers its vertices")
    p.add_argument("--scale", type=float, help="target scan scale factor to mm (instead of --units)")
    p.add_argument("--neutral-frame", type=int, metavar="FRAME",
                   help="file frame number of the neutral pose (default: the take's first frame); of --neutral-take "
                        "when given")
    p.add_argument("--neutral-take", metavar="TAKE",
                   help="take the neutral pose from another take of the session (a range-of-motion or calibration "
                        "take: the same markers on the same face): its neutral frame defines head space and builds "
                        "the rig, so every take retargeted with it gets the same rig (byte for byte) and one head space")
    p.add_argument("--gain", type=parse_gain, action="append", default=[], metavar="GROUP=GAIN",
                   help="scale the motion of a layout group, e.g. --gain mouth=1.2 (repeatable)")
    p.add_argument("--strict", action="store_true", help="refuse a take that lacks any of the layout's markers "
                   "(default: warn, and build the target rig without them)")
    p.add_argument("--max-gap", type=non_negative_seconds, default=DEFAULT_MAX_GAP, metavar="S",
                   help=f"fill gaps up to S seconds first (default {DEFAULT_MAX_GAP:g})")
    add_rig_build_options(p, "the target rig")
    add_training_options(p, "the target rig")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.add_argument("--quiet", action="store_true", help="no summary (notes and errors still go to stderr)")
    p.set_defaults(func=run)


def check_no_other_take(out: Path, take) -> None:
    """Refuse an output folder whose ``retarget.json`` names a take of another name: this run
    would replace its ``rig.npz``, ``head_transforms.npy`` and ``fiducials.json`` while that
    take's ``<take>.c3d/.csv`` stayed beside them, paired with a rig and head motion that are
    not its own. A folder without a readable summary, or one of a take of the same name (a
    rerun), is fine: every output is replaced."""
    summary = out / "retarget.json"
    try:
        prev = json.loads(summary.read_text(encoding="utf-8"))["inputs"]["take"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return
    name = Path(take).name
    if isinstance(prev, str) and Path(prev).stem != Path(take).stem:
        raise RetargetError(
            f"{out} holds the retarget of {Path(prev).name} ({summary}); {name}'s rig.npz and head_transforms.npy would "
            f"replace that take's and no longer fit {out / Path(prev).stem}.c3d: give {name} a folder of its own "
            f"(-o {out / Path(take).stem}) or remove {out} first")


def run(args) -> int:
    out = Path(args.output)
    ridge = training_ridge(args, "scan")
    inputs = [args.take, args.layout, *mesh_files(args.target), args.target_fiducials, args.train_shapes, args.neutral_take]
    if out.exists() and not out.is_dir():
        raise RetargetError(f"--output must be a folder, got the file {str(out)!r}")
    check_no_other_take(out, args.take)  # before the work: a folder of one take's outputs
    rig_params = rig_build_options(args)
    layout = read_layout(args.layout)
    take = read_take(args.take)
    if args.strict:  # before the scan is read and the work starts
        try:
            layout.check_take(take.labels)
        except LayoutError as exc:
            raise RetargetError(f"--strict: {exc}") from None
    if take.n_frames < 2:  # its CSV output could not be read back (the rate is read from Time_s)
        raise RetargetError(f"{args.take}: expected a take of at least 2 frames, got {take.n_frames}; "
                            "for a single pose use mimika rig --markers")
    no_c3d = c3d_frames_problem(take.first_frame, take.n_frames)  # a CSV numbered from 0 (Motive), or past 65535
    mesh = read_mesh(args.target, units=args.units, scale=args.scale, preprocess=args.preprocess)
    check_head_size(mesh, args.target, what="target scan")
    shapes = read_shapes(args.train_shapes) if args.train_shapes else None
    ntake = read_take(args.neutral_take) if args.neutral_take else None
    ref = take if ntake is None else ntake
    nf = 0 if args.neutral_frame is None else args.neutral_frame - ref.first_frame
    if not 0 <= nf < ref.n_frames:
        raise RetargetError(
            f"--neutral-frame must be a frame of the {'take' if ntake is None else 'neutral take'} "
            f"({ref.first_frame}..{ref.first_frame + ref.n_frames - 1}), got {args.neutral_frame}"
        )
    target_fid = read_fiducials(args.target_fiducials, mesh) if args.target_fiducials else None
    template = None if target_fid is not None else load_fiducial_template()
    swapped = find_swaps(take)
    if swapped:  # said, not mended: mimika clean --fix-swaps changes which marker a sample is, on request
        sys.stderr.write(f"mimika retarget: warning: the take has label swaps: {describe_swaps(swapped)}; the skin follows "
                         "the wrong markers there (mend them first with mimika clean --fix-swaps)\n")
    filled, gaps = fill_gaps_report(take, layout, max_gap=args.max_gap) if args.max_gap > 0 else (take, None)
    if ntake is not None:  # its neutral frame is gap-filled as the take's would be
        nfilled, ngaps = fill_gaps_report(ntake, layout, max_gap=args.max_gap) if args.max_gap > 0 else (ntake, None)
    else:
        nfilled, ngaps = filled, gaps
    neutral_file_frame = ref.first_frame + nf
    neutral_filled = [] if ngaps is None else list(ngaps.filled_at(neutral_file_frame))
    if neutral_filled:  # the rig and the warp are built from this frame: say it, before the work
        sys.stderr.write(f"mimika retarget: warning: the neutral frame {neutral_file_frame}"
                         f"{'' if ntake is None else ' of ' + args.neutral_take} has gap-filled markers "
                         f"{neutral_filled}; the rig is built from their filled positions (pick a --neutral-frame "
                         "where every marker was seen)\n")
    res = retarget(
        filled,
        layout,
        mesh,
        target_fiducials=target_fid,
        template=template,
        neutral_frame=nf,
        gains=dict(args.gain),
        rig_params=rig_params,
        strict=args.strict,
        neutral_take=None if ntake is None else nfilled,
    )
    if shapes is not None:
        res = dataclasses.replace(res, rig=train_rig(res.rig, shapes, ridge=ridge, nonnegative=args.train_nonnegative))
    stem = Path(args.take).stem
    paths = {
        "c3d": out / f"{stem}.c3d",
        "csv": out / f"{stem}.csv",
        "rig": out / "rig.npz",
        "head_transforms": out / "head_transforms.npy",
        "fiducials": out / "fiducials.json",
        "summary": out / "retarget.json",
    }
    stale = None
    if no_c3d is not None:
        stale = paths.pop("c3d")
        check_not_input(stale, inputs)
    for p in paths.values():
        check_not_input(p, inputs)
    out.mkdir(parents=True, exist_ok=True)
    world = res.take.replace(positions=res.world_positions(), source=str(args.take))
    extras = read_c3d_extras(args.take) if Path(args.take).suffix.lower() == ".c3d" and stale is None else None
    if stale is not None:  # an earlier run's take must not sit beside this run's outputs
        removed = stale.is_file()
        stale.unlink(missing_ok=True)
        print(f"note: not writing {stale}: {no_c3d}" + ("; removed the one an earlier run wrote" if removed else "")
              + f"; {paths['csv']} holds the retargeted markers", file=sys.stderr)
    summary = dict(res.report, inputs={"take": str(args.take), "layout": str(args.layout), "target": str(args.target),
                                       "neutral_take": args.neutral_take},
                   gaps={"filled": 0 if gaps is None else len(gaps.filled),
                         "filled_samples": 0 if gaps is None else gaps.n_filled_samples,
                         "neutral_frame_filled": neutral_filled},
                   outputs={k: str(v) for k, v in paths.items()})
    # Every output is written to a temporary beside it first, and the temporaries are renamed
    # onto the outputs only once all are written, the summary last: a run stopped while writing
    # leaves the folder as it was, not this run's rig beside an earlier run's take.
    with contextlib.ExitStack() as stack:
        tmp = {k: stack.enter_context(atomic_path(paths[k])) for k in ("summary", *[k for k in paths if k != "summary"])}
        if stale is None:
            write_take(world, tmp["c3d"], extras=extras)
        write_take(world, tmp["csv"])
        res.rig.save(tmp["rig"])
        with open(tmp["head_transforms"], "wb") as fh:
            np.save(fh, res.head_transforms, allow_pickle=False)
        write_fiducials(tmp["fiducials"], res.target_fiducials, source=str(args.target))
        with open(tmp["summary"], "w", encoding="utf-8") as fh:
            json.dump(summary, fh, indent=2, sort_keys=True)
    if not args.quiet:
        if gaps is not None:
            print(*gaps.lines(), sep="\n")
        _print_summary(res, paths, target_given=target_fid is not None)
        if extras is not None:
            print(*extras.lines(world), sep="\n")
    return 0


def _print_summary(res, paths, *, target_given: bool) -> None:
    r = res.report
    w = sys.stdout.write
    absent = r["absent_markers"]
    w(f"retargeted {r['markers']} markers x {r['frames']} frames (neutral frame {r['neutral_frame']}"
      + (f" of {r['neutral_take']}" if r["neutral_take"] else "") + ")"
      + (f"; the layout's {', '.join(absent)} not in the take, so not in the rig" if absent else "") + "\n")
    src = "given" if target_given else "found automatically"
    conf = r["fiducials_target"]
    low = [n for n, c in conf.items() if c < LOW_CONFIDENCE]
    w(f"target fiducials: {len(conf)} {src}; warp through {len(r['fiducials_shared'])} shared "
      f"({', '.join(r['fiducials_shared'])}); low confidence: {', '.join(low) or 'none'}\n")
    w(f"warp: scale {r['warp_scale']:.3f}, fit error {r['warp_fit_max_mm']:.2e} mm; "
      f"Jacobian scale {r['jacobian_scale']['min']:.3f}..{r['jacobian_scale']['max']:.3f}\n")
    fb = r["placement_fallbacks"]
    fallback = (f"{len(fb)} took the closest surface point because the normal line missed within "
                f"{r['placement_tolerance_mm']:.1f} mm or 1.5x its distance to the surface: {', '.join(fb)}" if fb
                else "every marker on its normal line")
    w(f"placement (Eq. 2): moved {r['placement_distance_mm']['mean']:.2f} mm on average "
      f"(max {r['placement_distance_mm']['max']:.2f}); {fallback}\n")
    rig = res.rig
    c = rig.provenance.get("counts", {})
    kind = rig.provenance.get("parameters", {}).get("weights", "six")
    w(f"target rig: {rig.n_vertices} vertices, {int(rig.expressive.sum())} expressive, {int(rig.band.sum())} in the falloff band, {int(rig.static.sum())} static, "
      f"{len(rig.triangles)} marker triangles; {'six weights (Eq. 7)' if kind == 'six' else 'linear barycentric weights'}, "
      f"{c.get('negative_weights', 0)} negative in expressive vertices, "
      f"{negative_weight_counts(rig.weights, rig.band)['negative_weights']} in the falloff band\n")
    if rig.has_neck:
        w(f"target rig {neck_summary(rig)}\n")
    trained = training_summary(rig)
    if trained:
        w(f"target rig {trained} on them\n")
    if r["missing_samples"]:
        w(f"missing samples left after gap filling: {r['missing_samples']} (NaN in the outputs)\n")
    w("wrote " + ", ".join(str(p) for p in paths.values()) + "\n")
