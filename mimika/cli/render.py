"""``mimika render``: render a take driving a rig offscreen to PNG/EXR frames (METHOD.md §11)."""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path

import numpy as np

from mimika._atomic import check_not_input
from mimika.cli.common import (
    FrameRange,
    Progress,
    add_rig_mesh_options,
    check_missing_fill,
    frame_range_type,
    head_motion,
    note_head_transforms_beside,
    output_pattern_type,
    positive_number,
    read_rig_mesh,
    warn_if_not_in_rig_space,
)
from mimika.engine.rig import Rig
from mimika.errors import ExportError, RenderError
from mimika.io.layout import read_layout
from mimika.io.mesh import mesh_files
from mimika.render.burnin import DEFAULT_TEMPLATE, BurnIn
from mimika.render.camera import parse_camera
from mimika.render.images import write_exr, write_png
from mimika.render.movie import FFMPEG_MISSING, ffmpeg_path, write_mp4
from mimika.render.lights import DEFAULT_LIGHTS, read_lights, scale_lights
from mimika.render.renderer import Renderer

from mimika.engine.folds import turned_faces
from mimika.engine.missing import fill_missing_displacements
from mimika.io import read_take

__all__ = ["register", "run", "parse_size"]


def parse_size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise argparse.ArgumentTypeError(f"expected a size like 1280x720, got {text!r}")
    return int(m.group(1)), int(m.group(2))


def _overlays(text: str) -> tuple[str, ...]:
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in items if s not in ("markers", "triangles")]
    if bad:
        raise argparse.ArgumentTypeError(f"expected overlays from markers,triangles, got {bad}")
    return items


def _background(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) not in (3, 4) or not all(0 <= v <= 1 for v in vals):
        raise argparse.ArgumentTypeError(f"expected r,g,b[,a] in [0, 1] (sRGB), got {text!r}")
    return vals


def _lights_note(args) -> str:
    """``, lights FILE x2`` for the summary line when the lights are not the defaults."""
    parts = ([args.lights] if args.lights else []) + ([f"x{args.light_scale:g}"] if args.light_scale is not None else [])
    return f", lights {' '.join(parts)}" if parts else ""


def register(sub) -> None:
    p = sub.add_parser("render", help="render a take driving a rig to PNG/EXR frames (offscreen, EGL)",
                       description="Render TAKE driving RIG offscreen (Eq. 8 per frame) to numbered frames.")
    p.add_argument("take", help="marker take (.c3d, .csv or .trc)")
    p.add_argument("--rig", required=True, help="rig file (.npz from mimika rig)")
    p.add_argument("-o", "--output", required=True, type=output_pattern_type,
                   help="output pattern, a run of # is the frame number: out/frame.####.png (or .exr); "
                        "without #, .#### is added before the suffix")
    p.add_argument("--frames", type=frame_range_type, default=FrameRange(None, None, 1),
                   help="file frame numbers START:STOP[xSTEP], inclusive, or a comma list of such (1,442,801,1211) "
                        "(default: all)")
    p.add_argument("--size", type=parse_size, default=(1280, 720), help="WIDTHxHEIGHT (default 1280x720)")
    p.add_argument("--exr", action="store_true", help="also write OpenEXR (linear RGBA, Z, N.X/N.Y/N.Z) beside each PNG")
    p.add_argument("--camera", metavar="POS:TARGET[:FOV]",
                   help="px,py,pz:tx,ty,tz[:fov]: position and target in mm, vertical field of view in degrees "
                        "(default 30), +Y up; e.g. 0,40,600:0,40,0:25 (default camera: front, framed on the face)")
    p.add_argument("--overlay", type=_overlays, default=(), help="comma list of markers,triangles")
    p.add_argument("--weight-map", action="store_true", help="colour by each vertex's dominant marker")
    p.add_argument("--mesh", help="the rigged mesh, for its UVs and texture (default: clay)")
    add_rig_mesh_options(p)
    p.add_argument("--stabilize", action="store_true", help="remove head motion first (needs --layout); the head "
                   "transform is applied to the whole mesh after Eq. 8")
    p.add_argument("--layout", help="marker layout (.toml): rigid markers for --stabilize, groups for marker colours")
    p.add_argument("--head-transforms", metavar="NPY",
                   help="(F, 4, 4) head transforms (.npy, as mimika retarget writes them): the take is in capture space "
                        "and is rendered with exactly this head motion (as export-usd does), not a re-stabilisation")
    p.add_argument("--neutral-frame", type=int, metavar="FRAME",
                   help="with --stabilize: file frame number whose pose is head space (default: the first frame; "
                        "use the frame the rig was built from)")
    p.add_argument("--background", type=_background, default=None, help="r,g,b[,a] sRGB in [0, 1]")
    p.add_argument("--lights", metavar="FILE",
                   help="key, fill and rim lights from a .toml or .json file: tables key/fill/rim with direction "
                        "(towards the light, view space, not zero) and radiance (linear, >= 0), three numbers each; "
                        "what the file leaves out keeps the default (docs/render.md)")
    p.add_argument("--light-scale", type=positive_number, default=None, metavar="X",
                   help="multiply the three lights' radiances by X (an exposure; the small ambient term stays)")
    p.add_argument("--samples", type=int, default=4, choices=(0, 1, 2, 4, 8), help="MSAA samples (default 4); a driver may give more than asked (llvmpipe: 4 for 2, at most 4)")
    p.add_argument("--skinning", choices=("auto", "cpu", "gpu"), default="auto",
                   help="where Eq. 8 runs (auto: CPU on llvmpipe, shader on a GPU)")
    p.add_argument("--burn-in", action="store_true",
                   help="draw a line of text on each PNG frame, bottom left, as dailies carry: the take, the frame "
                        f"number and the time (default {DEFAULT_TEMPLATE.replace('%', '%%')!r}, two spaces between the "
                        "fields, which this help shows as one); EXRs stay clean")
    p.add_argument("--burn-in-text", metavar="TEMPLATE",
                   help="with --burn-in: the text, with the fields {take} {frame} {time} {rate} and format specs "
                        "({frame:05d}, {time:.2f}), e.g. 'shot_010 {take} {frame:05d}'")
    p.add_argument("--burn-in-font", metavar="FONT",
                   help="with --burn-in: a TrueType/OpenType font file (.ttf, .otf, .ttc) to draw it with, e.g. a "
                        "house font or one with the glyphs a take's name needs (default: Pillow's font, ASCII only)")
    p.add_argument("--preview", help="also encode the PNG frames into this H.264 .mp4 at the take's rate (consecutive --frames; needs "
                   "ffmpeg on PATH or the imageio-ffmpeg package: pip install mimika[preview]); checked before any frame is drawn")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.neutral_frame is not None and not args.stabilize:
        raise RenderError("--neutral-frame picks the head-space pose of --stabilize; add --stabilize")
    if args.burn_in_text is not None and not args.burn_in:
        raise RenderError("--burn-in-text is the text of --burn-in; add --burn-in")
    if args.burn_in_font is not None and not args.burn_in:
        raise RenderError("--burn-in-font is the font of --burn-in; add --burn-in")
    burn = (BurnIn(args.burn_in_text if args.burn_in_text is not None else DEFAULT_TEMPLATE, font=args.burn_in_font)
            if args.burn_in else None)
    lights = read_lights(args.lights) if args.lights else DEFAULT_LIGHTS  # first: a bad file is said before the take is read
    if args.light_scale is not None:
        lights = scale_lights(lights, args.light_scale)
    take_path = Path(args.take)
    take = read_take(take_path)
    rig = Rig.load(args.rig)
    layout = read_layout(args.layout) if args.layout else None
    take, head_T = head_motion(args, take, layout, RenderError)
    order = rig.order_of(take.labels)  # (m,) take column of each rig marker
    first, last = take.first_frame, take.first_frame + take.n_frames - 1
    try:
        frames = args.frames.resolve(first, last)
    except ValueError as exc:
        raise RenderError(str(exc)) from None
    pattern = args.output
    suffix = pattern.suffix
    if suffix not in ("png", "exr"):
        raise RenderError(f"the output pattern must end in .png or .exr, got .{suffix}")
    if suffix == "exr" and burn is not None:
        raise RenderError("--burn-in draws on PNG frames (EXRs are data and stay clean), got an .exr pattern: "
                          "render .png frames (with --exr for an EXR beside each)")
    if suffix == "exr" and args.exr:
        raise RenderError("--exr adds an EXR beside each PNG; an .exr pattern writes EXRs already: drop --exr")
    inputs = [take_path, args.rig, *(mesh_files(args.mesh) if args.mesh else ()), args.layout, args.head_transforms,
              args.lights]
    # each frame's file and, for PNG with --exr, the EXR beside it; all checked before the first is drawn
    outs = {}
    for fr in frames:
        png_or_exr = pattern.path(fr)
        outs[fr] = (png_or_exr, str(Path(png_or_exr).with_suffix(".exr")) if suffix == "png" and args.exr else None)
        for out in filter(None, outs[fr]):
            check_not_input(out, inputs)
    if args.preview:  # all before the first frame is drawn: a preview asked for is made, or nothing is
        check_not_input(args.preview, inputs)
        if Path(args.preview).suffix.lower() != ".mp4":
            raise RenderError(f"--preview is an MP4 movie (.mp4), got {args.preview!r}")
        if suffix != "png":
            raise RenderError("--preview encodes the PNG frames, got an .exr pattern: render .png frames "
                              "(with --exr for an EXR beside each)")
        if len(frames) > 1 and np.any(np.diff(frames) != 1):
            raise RenderError(f"--preview needs consecutive frames (one range, step 1), got --frames {args.frames}")
        if ffmpeg_path() is None:
            raise RenderError(f"--preview: {FFMPEG_MISSING}; drop --preview to render the frames alone")
    mesh = read_rig_mesh(args, RenderError)
    camera = parse_camera(args.camera) if args.camera else None
    w, h = args.size
    kw = {} if args.background is None else {"background": args.background}
    renderer = Renderer(rig, width=w, height=h, mesh=mesh, camera=camera, samples=args.samples,
                        skinning=args.skinning, overlays=args.overlay, weight_map=args.weight_map,
                        marker_groups=None if layout is None else layout.groups, lights=lights, **kw)
    # (F, m, 3) rig order; markers missing after gap filling take their neighbours' displacement
    pos, miss = fill_missing_displacements(rig, take.positions[:, order])
    warn_if_not_in_rig_space(rig, pos, "render", None if head_T is not None else ", with its head motion, renders with --head-transforms (a retarget run's) or --stabilize --layout")
    sel = np.asarray(frames) - first
    check_missing_fill(miss, sel, first, "render", RenderError, args.quiet)
    t0 = time.perf_counter()
    written = []
    with Progress(len(frames), "render", quiet=args.quiet) as bar:
        for fr in frames:  # one GL draw per frame; each frame's geometry is vectorised
            i = fr - first
            T = None if head_T is None else head_T[i]
            out, exr = outs[fr]
            if suffix == "png":
                img = renderer.render(pos[i], head_transform=T)
                if burn is not None:
                    img = burn.draw(img, burn.text(take_path.stem, fr, i / take.rate, take.rate))
                write_png(out, img)
                if exr is not None:
                    d = renderer.render_float(pos[i], head_transform=T)
                    write_exr(exr, d["RGBA"], z=d["Z"], normals=d["N"])
            else:
                d = renderer.render_float(pos[i], head_transform=T)
                write_exr(out, d["RGBA"], z=d["Z"], normals=d["N"])
            written.append(out)
            bar.update()
    dt = time.perf_counter() - t0
    renderer.release()
    if not args.quiet:
        print(f"rendered {len(frames)} frame{'' if len(frames) == 1 else 's'} {w}x{h} in {dt:.2f} s ({len(frames) / max(dt, 1e-9):.1f} fps, "
              f"skinning {renderer.skinning}, {renderer.gl_renderer}{_lights_note(args)}) -> {pattern.pattern}")
        print(*turned_faces(rig, pos[sel], frame_numbers=frames).lines(), sep="\n")
    note_head_transforms_beside(args, take)
    if args.preview:
        try:
            write_mp4(pattern.pattern, args.preview, rate=take.rate, start=frames[0], n_frames=len(frames))
        except ExportError as exc:
            raise RenderError(f"the {len(frames)} frames are written, the --preview is not: {exc}") from None
        if not args.quiet:
            print(f"preview {args.preview}: {len(frames)} frames at {take.rate:g} fps")
    return 0
