"""``mimika fiducials SCAN -o fiducials.json``: find (or snap given) fiducial points on a scan (METHOD.md §3).

Writes name, point, face, barycentric, confidence, method and sanity flags as JSON, atomically;
``--preview`` draws a front view with the points named.  Exit status 0, or 2 on bad input.
Sanity flags are warned on stderr and written to the file; they do not change the exit status.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from mimika._atomic import check_not_input
from mimika.cli.common import LOW_CONFIDENCE
from mimika.engine.fiducials import check_fiducials, detect_fiducials
from mimika.errors import MimikaWarning, OutputError
from mimika.io.fiducials import load_fiducial_template, read_fiducials, write_fiducials, write_preview
from mimika.io.mesh import check_head_size, mesh_files, read_mesh

__all__ = ["register", "run"]


def register(sub) -> None:
    p = sub.add_parser("fiducials", help="find the 14 fiducial points on a face scan (or snap given ones)",
                       description="Find pronasale, nasion, subnasale, eye corners, nose wings, mouth corners, lip "
                       "mid-points and pogonion on a scan in mm facing +Z (Eq. 1, curvature, the ICT template), "
                       "or snap a hand-given JSON file ({'units': 'mm', 'points': {name: [x, y, z]}}) to the surface.")
    p.add_argument("scan", help="the scan (any format read_mesh reads)")
    p.add_argument("-o", "--output", required=True, help="the fiducial JSON to write")
    p.add_argument("--preview", help="also write a front-view PNG (.png) with the fiducials marked")
    p.add_argument("--given", help="a hand-given fiducial JSON: snap it instead of detecting")
    p.add_argument("--template-dir", default=None, help="ICT-FaceKit folder (or template .npz) of the template (default: the ICT face region shipped with mimika)")
    p.add_argument("--units", choices=("mm", "cm", "m"), help="the scan's units (default: sidecar or auto)")
    p.add_argument("--scale", type=float, help="factor that brings the scan to mm")
    p.add_argument("--quiet", action="store_true", help="no summary line")
    p.set_defaults(func=run)


def run(args) -> int:
    inputs = [*mesh_files(args.scan), args.given]  # the scan with its sidecar and texture
    check_not_input(args.output, inputs)
    if Path(args.output).suffix.lower() != ".json":
        raise OutputError(f"-o must end in .json, got {args.output!r}")
    if args.preview:
        if Path(args.preview).suffix.lower() != ".png":
            raise OutputError(f"--preview must end in .png, got {args.preview!r}")
        check_not_input(args.preview, inputs)  # .png and .json: never the same file as -o
    mesh = read_mesh(args.scan, units=args.units, scale=args.scale)
    check_head_size(mesh, args.scan)
    if args.given:
        result = read_fiducials(args.given, mesh)
        fid = result
        for fl in check_fiducials(fid):
            warnings.warn(f"fiducials: {fl.message}", MimikaWarning, stacklevel=1)
    else:
        result = detect_fiducials(mesh, load_fiducial_template(args.template_dir))
        fid = result.fiducials
        for fl in result.flags:
            warnings.warn(f"fiducials: {fl.message}", MimikaWarning, stacklevel=1)
    write_fiducials(args.output, result, source=str(args.scan))
    if args.preview:
        write_preview(args.preview, mesh.vertices, mesh.faces, fid)
    if not args.quiet:
        low = [n for n, c in zip(fid.names, fid.confidence) if c < LOW_CONFIDENCE]
        how = "given, snapped onto the scan" if args.given else "found automatically"
        print(f"wrote {args.output}: {len(fid.names)} fiducials {how}; low confidence (< {LOW_CONFIDENCE:g}): "
              f"{', '.join(low) or 'none'}" + (f"; preview {args.preview}" if args.preview else ""))
    return 0
