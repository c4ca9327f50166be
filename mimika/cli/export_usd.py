"""``mimika export-usd``: write a take driving a rig as UsdSkel (or a point cache), METHOD.md §11.

    mimika export-usd Jaw.c3d --rig head.rig.npz -o jaw.usdc --layout face.layout.toml --stabilize \\
        --mesh LeePerrySmith.glb --frames 1:240x2

The take's markers are used in the rig's label order (``Rig.order_of``) and, as for
``mimika rig`` and ``mimika render``, taken to be in the mesh's space; ``--stabilize`` moves them
into head space with the layout's rigid markers and puts the head motion on the root joint.
A ``mimika retarget`` run exports exactly with its own head transforms::

    mimika export-usd out/Jaw.c3d --rig out/rig.npz --head-transforms out/head_transforms.npy -o jaw.usdc
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mimika._atomic import check_not_input
from mimika.cli.common import (
    FrameRange,
    add_jaw_options,
    add_stage_units_option,
    check_jaw_options,
    add_rig_mesh_options,
    check_missing_fill,
    frame_range_type,
    head_motion,
    jaw_motion,
    note_head_transforms_beside,
    read_rig_mesh,
    warn_if_not_in_rig_space,
)
from mimika.engine.jaw import jaw_text
from mimika.engine.rig import N_INFLUENCES, Rig
from mimika.errors import ExportError
from mimika.io.blender import check_script_path, write_blender_script
from mimika.io.layout import read_layout
from mimika.io.mesh import mesh_files
from mimika.io.usd import SUFFIXES, write_skel

from mimika.engine.missing import fill_missing_displacements
from mimika.io import read_take

__all__ = ["register", "run", "load_motion", "TAKE_SUFFIXES"]

#: Marker take files the command reads.
TAKE_SUFFIXES = (".c3d", ".csv", ".trc")


def register(sub) -> None:
    p = sub.add_parser(
        "export-usd",
        help="export a take driving a rig as UsdSkel (.usd/.usda/.usdc/.usdz) or a point cache",
        description="Write one SkelRoot: a Skeleton (head + one joint per marker, and a jaw joint with "
        "--jaw-markers), a SkelAnimation, and the skinned mesh with UVs and texture; UsdSkel's skinning equals "
        "Eq. 8 then the head motion.",
    )
    p.add_argument("take", help="marker take (.c3d, .csv, .trc) in the mesh's space")
    p.add_argument("--rig", required=True, help="rig file (.npz) from `mimika rig`")
    p.add_argument("-o", "--output", required=True, help="output file: .usd (binary), .usda, .usdc or .usdz")
    p.add_argument("--layout", help="marker layout (.toml): rigid markers for --stabilize")
    p.add_argument("--stabilize", action="store_true", help="remove head motion from the markers (needs --layout) "
                   "and carry it on the root joint")
    p.add_argument("--neutral-frame", type=int, metavar="FRAME",
                   help="with --stabilize: file frame number whose pose is head space (default: the first frame)")
    p.add_argument("--head-transforms", metavar="NPY",
                   help="(F, 4, 4) head transforms (.npy, as mimika retarget writes them): the take is in "
                        "capture space and the head motion goes on the root joint")
    p.add_argument("--max-influences", type=int, metavar="N", choices=range(1, N_INFLUENCES + 1),
                   help="keep each vertex's N largest weights, renormalised (for importers with a limit)")
    p.add_argument("--point-cache", action="store_true", help="time-sampled mesh points instead of skinning (exact anywhere)")
    p.add_argument("--mesh", help="the rig's mesh file, for UVs and the base-colour texture")
    add_rig_mesh_options(p)
    p.add_argument("--frames", type=frame_range_type, default=FrameRange(None, None, 1),
                   help="file frames START:STOP[xSTEP], inclusive, or a comma list of such (default all); each sample keeps its frame number "
                        "as time code at the take's rate, so a step keeps the timing (1:240x2: time codes 1, 3, ..., 239)")
    p.add_argument("--markers", action="store_true", help="also write the markers as animated points")
    p.add_argument("--no-normals", action="store_true", help="a point cache without its per-frame normals (renderers "
                   "compute them from the points; halves the file); needs --point-cache (skeleton mode authors none)")
    p.add_argument("--rest-normals", action="store_true", help="skeleton mode: author the rest normals (UsdSkel turns "
                   "them with the head only, so the moving face is lit as at rest; default none, the renderer computes them)")
    add_jaw_options(p, "export-usd")
    add_stage_units_option(p, "the file")
    p.add_argument("--blender-script", metavar="PY",
                   help="also write a Python script that imports the export into Blender at the take's rate (Blender's "
                   "importer keeps 24 fps): blender --python PY (docs/usd.md, DCC notes)")
    p.add_argument("--quiet", action="store_true", help="no summary line")
    p.set_defaults(func=run)


def load_motion(path: str | Path):
    """Read the motion to export: a marker take (``.c3d``, ``.csv``, ``.trc``)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in TAKE_SUFFIXES:
        raise ExportError(f"expected a take ({', '.join(TAKE_SUFFIXES)}), got {path.name!r}")
    return read_take(path)


def run(args) -> int:
    out = Path(args.output)
    if out.suffix.lower() not in SUFFIXES:
        raise ExportError(f"the output must end in one of {list(SUFFIXES)}, got {out.name!r}")
    if args.rest_normals and (args.point_cache or args.no_normals):
        other = "--point-cache (it writes per-frame normals)" if args.point_cache else "--no-normals"
        raise ExportError(f"--rest-normals is for skeleton mode; give it or {other}, not both")
    if args.no_normals and not args.point_cache:
        raise ExportError("--no-normals drops a point cache's per-frame normals; skeleton mode authors none "
                          "already: add --point-cache, or leave --no-normals out")
    if args.neutral_frame is not None and not args.stabilize:
        raise ExportError("--neutral-frame picks the head-space pose of --stabilize; add --stabilize")
    if args.layout and not args.stabilize:
        raise ExportError("--layout gives --stabilize its rigid markers; add --stabilize")
    check_jaw_options(args, ExportError)
    if args.jaw_markers is not None and args.point_cache:
        raise ExportError("--jaw-markers adds a joint to the skeleton; a point cache has none (choose one)")
    inputs = [args.take, args.rig, *(mesh_files(args.mesh) if args.mesh else ()), args.layout, args.head_transforms]
    check_not_input(out, inputs)
    if args.blender_script:
        check_not_input(check_script_path(args.blender_script, name="--blender-script"), inputs)
    if args.mesh and out.suffix.lower() != ".usdz":  # a texture is written beside .usda/.usdc
        check_not_input(out.with_name(f"{out.stem}_basecolor.png"), inputs)
    take = load_motion(args.take)
    rig = Rig.load(args.rig, labels=take.labels)
    take, head_T = head_motion(args, take, read_layout(args.layout) if args.layout else None, ExportError)
    if args.stabilize:
        bad = ~np.isfinite(head_T).all(axis=(1, 2))
        if bad.any():
            raise ExportError(f"head stabilisation failed on {int(bad.sum())} frames (first: file frame "
                              f"{take.first_frame + int(np.flatnonzero(bad)[0])}); fill the rigid markers' gaps first")
    first, last = take.first_frame, take.first_frame + take.n_frames - 1
    try:
        frames = np.asarray(args.frames.resolve(first, last))
    except ValueError as exc:
        raise ExportError(str(exc)) from None
    rows = frames - first
    mesh = read_rig_mesh(args, ExportError)
    # markers missing after gap filling take their marker-mesh neighbours' displacement (METHOD §10)
    pos, miss = fill_missing_displacements(rig, take.positions[:, rig.order_of(take.labels)])
    warn_if_not_in_rig_space(rig, pos, "export-usd", None if head_T is not None else " needs its --head-transforms")
    check_missing_fill(miss, rows, first, "export-usd", ExportError, args.quiet)
    jaw = jaw_motion(args, rig, pos[rows], ExportError)  # on the exported frames, gap-filled as the skin is
    rep = write_skel(
        out,
        rig,
        pos[rows],
        labels=rig.labels,
        rate=take.rate,
        time_codes=frames.astype(np.float64),  # file frame numbers: a stepped export keeps its timing
        head_transforms=None if head_T is None else head_T[rows],
        max_influences=args.max_influences,
        point_cache=args.point_cache,
        mesh=mesh,
        markers_as_points=args.markers,
        normals=False if args.no_normals else (True if args.rest_normals else None),
        jaw=jaw,
        stage_units=args.stage_units or "mm",
    )
    if not args.quiet:
        extra = "" if rep.stage_units == "mm" else f", lengths in {rep.stage_units}"
        if rep.mode == "skel" and rep.max_influences < N_INFLUENCES:
            extra += (f", {rep.max_influences} influences add max {rep.influence_error_max_mm:.3g} mm, "
                      f"RMS {rep.influence_error_rms_mm:.3g} mm to Eq. 8")
        if rep.negative_weights:
            extra += f", {rep.negative_weights} negative weights (importers that clamp them differ; see --point-cache)"
        print(f"wrote {rep.path} ({rep.mode}, {rep.n_frames} frames at {rep.rate:g} fps, time codes "
              f"{rep.start_frame}..{rep.end_frame}, {rep.bytes / 1e6:.2f} MB, {rep.seconds:.2f} s{extra})")
        if rep.texture is not None:
            print(f"wrote {rep.texture}")
        if jaw is not None:
            print(jaw_text(jaw))
    if args.blender_script:
        py = write_blender_script(args.blender_script, rep.path, rate=rep.rate, start=rep.start_frame, end=rep.end_frame)
        if not args.quiet:
            print(f"wrote {py} (blender --python {py}: imports it at {rep.rate:g} fps)")
    sys.stdout.flush()
    note_head_transforms_beside(args, take)
    return 0
