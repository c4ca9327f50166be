"""``mimika rig``: build a six-weight rig for a mesh from marker positions and a layout.

    mimika rig head.glb --layout face.layout.toml --markers markers.csv -o head.rig.npz
    mimika rig head.glb --layout face.layout.toml --markers Jaw.c3d --frame 1 -o head.rig.npz \\
        --export-colored weights.glb

MARKERS is one of

* a CSV of positions ``label,x,y,z`` (mm, in the mesh's space), with or without a header;
* a CSV of mesh vertex ids ``label,vertex`` (the marker sits on that vertex of the mesh as read);
* a take (``.c3d``, or a take CSV with a ``Frame`` column): the positions of frame ``--frame``
  (the file's frame number; default its first frame), used as they are, i.e. already in the
  mesh's space.

``--train-shapes SHAPES.npz`` then fits the weights to example shapes of this mesh (FACS scans,
blendshape targets; :mod:`mimika.io.shapes`), keeping the influences (docs/rig.md).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np

from mimika._atomic import check_not_input
from mimika.cli.common import add_rig_build_options, add_training_options, rig_build_options, training_ridge
from mimika.engine.build import MAX_MEDIAN_SNAP_MM, build_rig
from mimika.engine.meshprep import preprocess_mesh
from mimika.engine.neck import neck_summary
from mimika.engine.train import train_rig, training_summary
from mimika.engine.weights import negative_weight_counts, weight_jumps
from mimika.errors import MimikaWarning, RigError
from mimika.io.layout import read_layout
from mimika.io.markers import read_markers
from mimika.io.mesh import UNITS, check_head_size, mesh_files, read_mesh
from mimika.io.shapes import read_shapes
from mimika.io.weightmap import write_weight_glb


__all__ = ["register", "run"]

#: Markers snapped further than this onto the surface are named in a warning (mm): the distance
#: build_rig refuses as a median, here one marker at a time.
FAR_MARKER_MM = MAX_MEDIAN_SNAP_MM


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "rig",
        help="build a six-weight rig (.npz) for a mesh from markers and a layout",
        description="Rig a mesh with the six-weight method of Peszor et al. (Eq. 3-7): snap the "
        "markers onto the mesh, triangulate them, assign every vertex to a marker triangle or "
        "make it static, and compute six weights per vertex. See docs/rig.md.",
    )
    p.add_argument("mesh", help="the face mesh (.obj, .ply, .stl, .off, .glb, .gltf)")
    p.add_argument("--layout", required=True, help="marker layout (.toml)")
    p.add_argument("--markers", required=True, help="marker positions: CSV label,x,y,z (mm), CSV label,vertex, or a take (.c3d, or a take CSV with a Frame column)")
    p.add_argument("-o", "--output", required=True, help="the rig file to write (.npz)")
    p.add_argument("--frame", type=int, default=None, help="take frame number to read positions from (default: the first)")
    p.add_argument("--units", choices=list(UNITS), help="the mesh file's length unit (default: sidecar or guess)")
    p.add_argument("--preprocess", action="store_true", help="clean the mesh first (largest connected piece, non-manifold "
                   "parts, small holes; docs/meshes.md); label,vertex markers are the mesh's ids as read, before cleaning")
    p.add_argument("--scale", type=float, help="factor from the mesh file's unit to mm (for scans in arbitrary units)")
    add_rig_build_options(p, "the rig")
    p.add_argument("--projection", choices=["planar", "cylindrical"], default="planar", help="2-D projection for the automatic triangulation (default planar)")
    add_training_options(p, "the weights")
    p.add_argument("--export-colored", metavar="GLB", help="also write the mesh coloured by weights (.glb)")
    p.add_argument("--marker", metavar="LABEL", help="with --export-colored: heat map of this marker's weight")
    p.add_argument("--quiet", action="store_true", help="no summary")
    p.set_defaults(func=run)


def _lowest_moving(rig) -> str:
    """The height (mm, +Y) of the lowest vertex the markers move, in words."""
    y = rig.vertices[~rig.static, 1]
    return f"{y.min():.1f} mm" if y.size else "no vertex"


def _summary(rig, path: Path) -> str:
    c = rig.provenance["counts"]
    j = weight_jumps(rig.weight_matrix, rig.faces, rig.owner)
    lines = [
        f"rig: {path} ({rig.n_markers} markers, layout {rig.provenance.get('layout')!r})",
        f"  vertices: {c['expressive']} expressive, {c.get('band', 0)} in the falloff band "
        f"({_mm(rig.provenance['parameters'].get('falloff', 0.0))} mm), {c['static']} static (of {c['vertices']}); "
        f"the moving ones reach down to {_lowest_moving(rig)} (+Y; a --neck-band TOP goes below it)",
        f"  triangles: {c['triangles']} marker triangles; association: {c['n_multi']} in several pyramids, {c['n_none']} in none",
        f"  clamped: {c['clamped']} vertices projected outside their triangle",
        f"  negative weights: {c['negative_weights']} in expressive vertices, minimum {c['min_weight']:.4f}; "
        f"{negative_weight_counts(rig.weights, rig.band)['negative_weights']} in the falloff band",
        f"  seam: largest weight jump {j['across_max']:.3f} across marker-triangle edges vs {j['inside_max']:.3f} inside triangles "
        f"(99th percentile {j['across_p99']:.3f} vs {j['inside_p99']:.3f})",
    ]
    if rig.has_neck:
        lines.append(f"  {neck_summary(rig)}")
    trained = training_summary(rig)
    if trained:
        lines.append(f"  {trained} on the examples, over the expressive vertices")
    return "\n".join(lines)


def _warn_about_markers(rig, given: dict) -> None:
    """Warn of markers far from the surface and of markers in no marker triangle (a rig that
    silently lacks part of the face)."""
    d = np.linalg.norm(np.array([given[lab] for lab in rig.labels]) - rig.rest_markers, axis=1)
    far = [f"{lab} ({x:.0f} mm)" for lab, x in zip(rig.labels, d) if x > FAR_MARKER_MM]
    if far:
        warnings.warn(f"{len(far)} markers are more than {FAR_MARKER_MM:g} mm from the surface and were snapped onto it: "
                      f"{', '.join(far)}", MimikaWarning, stacklevel=2)
    unused = sorted(set(range(rig.n_markers)) - set(np.unique(rig.triangles).tolist()))
    if unused:
        src = rig.provenance["parameters"].get("triangles")
        warnings.warn(
            f"{len(unused)} of {rig.n_markers} markers are in no marker triangle and move nothing: "
            f"{', '.join(rig.labels[k] for k in unused)} (triangulation: {src}; the automatic one drops triangles that "
            "break its rules, e.g. on an open mouth: give the layout a [triangulation], or let mimika retarget carry the "
            "source take's)", MimikaWarning, stacklevel=2)


def _mm(x: float) -> str:
    """A length for the summary: one decimal, or three digits when huge (a --falloff of 1e308
    printed 300 digits)."""
    return f"{x:.1f}" if abs(x) < 1e6 else f"{x:.3g}"


def run(args) -> int:
    out = Path(args.output)
    if out.suffix.lower() != ".npz":
        raise RigError(f"-o must name a .npz rig file, got {args.output!r}")
    if args.marker and not args.export_colored:
        raise RigError("--marker needs --export-colored GLB")
    ridge = training_ridge(args)
    options = rig_build_options(args)
    inputs = [*mesh_files(args.mesh), args.layout, args.markers, args.train_shapes]  # check_not_input skips None
    check_not_input(out, inputs)
    if args.export_colored:
        if Path(args.export_colored).suffix.lower() != ".glb":
            raise RigError(f"--export-colored must name a .glb file, got {args.export_colored!r}")
        check_not_input(args.export_colored, inputs + [args.output])
    if args.units and args.scale is not None:
        raise RigError("give --units or --scale, not both")
    layout = read_layout(args.layout)
    read = read_mesh(args.mesh, units=args.units, scale=args.scale)
    check_head_size(read, args.mesh, what="mesh")
    # label,vertex ids are the mesh's as read: their positions are taken before preprocessing
    # renumbers the vertices, and snapped onto the cleaned surface like any position
    markers = read_markers(args.markers, read.vertices, frame=args.frame)
    mesh = preprocess_mesh(read)[0] if args.preprocess else read
    shapes = read_shapes(args.train_shapes) if args.train_shapes else None
    rig = build_rig(mesh, markers, layout, projection=args.projection, **options)
    _warn_about_markers(rig, markers)
    if shapes is not None:
        rig = train_rig(rig, shapes, ridge=ridge, nonnegative=args.train_nonnegative)
    if args.marker:
        rig.index(args.marker)  # refuse an unknown label before writing anything
    rig.save(out)
    if args.export_colored:
        write_weight_glb(args.export_colored, rig, marker=args.marker)
    if not args.quiet:
        sys.stdout.write(_summary(rig, out) + "\n")
        if args.export_colored:
            print(f"wrote {args.export_colored} (vertex colours: "
                  + (f"marker {args.marker}'s weight)" if args.marker else "each vertex's dominant marker)"))
    return 0
