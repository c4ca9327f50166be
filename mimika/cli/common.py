"""Argument types and helpers shared by the subcommands (frame ranges, output patterns, progress)."""

from __future__ import annotations

import argparse
import re
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mimika.engine import apply_transforms, stabilize
from mimika.engine.build import (
    DEFAULT_FALLOFF_RATIO,
    DEFAULT_LAM_AFFINE,
    DEFAULT_LAM_FIT,
    DEFAULT_SMOOTH_ITERATIONS,
    METHODS,
    RIG_OPTION_NAMES,
    WEIGHT_KINDS,
    check_rig_options,
    unused_six_options,
)
from mimika.engine.jaw import MAX_PIVOT_MM, fit_jaw, valid_pivot
from mimika.engine.rigid import invert_transforms
from mimika.engine.train import DEFAULT_TRAIN_RIDGE
from mimika.errors import MimikaWarning, RecordError, RigError
from mimika.frames import FrameRange, parse_frame_range
from mimika.io.mesh import read_mesh
from mimika.io.usd import STAGE_UNITS

__all__ = ["add_stage_units_option", "add_jaw_options", "check_jaw_options", "jaw_motion", "LOW_CONFIDENCE", "load_head_transforms", "head_motion", "add_rig_mesh_options", "read_rig_mesh", "FrameRange", "parse_frame_range", "frame_range_type", "OutputPattern", "output_pattern_type", "Progress", "neutral_index", "positive_number", "non_negative_seconds", "add_training_options", "training_ridge", "add_rig_build_options", "rig_build_options", "warn_if_not_in_rig_space", "check_missing_fill", "note_head_transforms_beside"]

#: A fiducial found with a confidence below this is listed as low confidence in summaries.
LOW_CONFIDENCE = 0.75

#: A take whose markers sit further than this (median, mm) from the rig's rest markers in every
#: frame is probably in another space (capture space, another actor): said, not refused.
FAR_FROM_RIG_MM = 50.0


def _jaw_labels(text: str) -> tuple[str, ...]:
    got = tuple(x.strip() for x in text.split(","))
    if len(got) < 3 or not all(got):
        raise argparse.ArgumentTypeError(f"expected three or more marker labels joined by commas (e.g. "
                                         f"Chin,Chin_L1,Chin_R1), got {text!r}")
    return got


def _jaw_point(text: str) -> tuple[float, float, float]:
    try:
        got = tuple(float(x) for x in text.split(","))
    except ValueError:
        got = ()
    if valid_pivot(got) is None:
        raise argparse.ArgumentTypeError(f"expected three finite numbers X,Y,Z (mm) within {MAX_PIVOT_MM:g} mm of the "
                                         f"origin, got {text!r}")
    return got


def add_stage_units_option(p, what: str) -> None:
    """``--stage-units {mm,cm,m}``: the length unit of the USD file (``write_skel`` /
    ``write_blendshapes`` ``stage_units=``); ``what`` names that file in the help."""
    p.add_argument("--stage-units", choices=tuple(STAGE_UNITS), default=None, metavar="{" + ",".join(STAGE_UNITS) + "}",
                   help=f"{what}'s length unit: mm (default; metersPerUnit 0.001), cm (0.01, Maya's and Unreal's "
                   "scene unit) or m (1, Houdini's and Blender's); every length is written in it, for an importer "
                   "that ignores metersPerUnit (docs/usd.md, Stage units)")


def add_jaw_options(p, command: str) -> None:
    """``--jaw-markers`` and ``--jaw-pivot``: a jaw joint in the USD that ``command`` writes."""
    where = "(with --usd) " if command == "solve" else ""
    p.add_argument("--jaw-markers", metavar="LABELS", type=_jaw_labels,
                   help=f"{where}add a jaw joint ('head/jaw'; it binds no vertex): the rigid motion of these markers "
                   "(three or more on the chin and jaw line, comma-separated: Chin,Chin_L1,Chin_R1,...) turning "
                   "about a pivot, for a character's jaw bone (docs/usd.md, Jaw joint)")
    p.add_argument("--jaw-pivot", metavar="X,Y,Z", type=_jaw_point,
                   help="with --jaw-markers: the point (mm, the rig's head space) the jaw joint turns about, e.g. the "
                   "character's jaw joint, e.g. -5,60,10 (default: the point the take's jaw "
                   "motion moves least)")


def check_jaw_options(args, error: type[Exception]) -> None:
    """Before any work: ``--jaw-pivot`` needs ``--jaw-markers``."""
    if args.jaw_pivot is not None and args.jaw_markers is None:
        raise error("--jaw-pivot places the jaw joint of --jaw-markers; add --jaw-markers")


def jaw_motion(args, rig, positions, error: type[Exception]):
    """The ``JawMotion`` of ``--jaw-markers`` (and ``--jaw-pivot``) on ``positions`` (F, m, 3),
    the rig's order and head space, or None without ``--jaw-markers``; ``error`` names the option."""
    if args.jaw_markers is None:
        return None
    try:
        return fit_jaw(rig, positions, args.jaw_markers, pivot=args.jaw_pivot)
    except RigError as exc:
        raise error(f"--jaw-markers: {exc}") from None


def warn_if_not_in_rig_space(rig, positions, what: str, fix: str | None = None) -> None:
    """A MimikaWarning when no frame of ``positions`` (F, m, 3), rig order, comes near the rig's
    rest markers: Eq. 8 would then apply a large offset as marker displacement. The hint always
    names ``mimika retarget`` (a take of another actor); ``fix``, when given, ends the sentence
    "a retarget run's take..." with what the calling command offers for it."""
    d = np.linalg.norm(np.asarray(positions, dtype=np.float64) - rig.rest_markers, axis=-1)  # (F, m)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN frames
        closest = np.nanmin(np.nanmedian(d, axis=1)) if np.isfinite(d).any() else np.nan
    if np.isfinite(closest) and closest > FAR_FROM_RIG_MM:
        retargeted = f"; a retarget run's take{fix}" if fix else ""
        warnings.warn(f"{what}: the take's markers are {closest:.0f} mm (median) from the rig's rest markers in its "
                      f"closest frame; is it in the rig's space? (a take of another actor needs mimika retarget first"
                      f"{retargeted})", MimikaWarning, stacklevel=2)


def check_missing_fill(miss, rows, first_frame: int, what: str, error, quiet: bool) -> None:
    """After :func:`mimika.engine.fill_missing_displacements`, for the take rows a command
    writes: refuse a frame with no visible marker, and note (on stderr) how many of those rows'
    samples took their marker-mesh neighbours' displacement."""
    rows = np.asarray(rows)
    if miss.unfilled[rows].any():
        bad = int(rows[np.flatnonzero(miss.unfilled[rows].any(axis=1))[0]]) + first_frame
        raise error(f"file frame {bad} has no visible marker; fill the take's gaps first (mimika clean)")
    n = int(miss.filled[rows].sum())
    if n and not quiet:
        k = int(miss.filled[rows].any(axis=1).sum())
        sys.stderr.write(f"mimika {what}: note: {n} missing marker samples in {k} of the {len(rows)} frames written took "
                         "their marker-mesh neighbours' displacement (METHOD.md §10)\n")


def add_rig_build_options(p, what: str) -> None:
    """``--method --weights --lam-fit --lam-affine --falloff --smooth --neck-band --neck-band-auto``: how :func:`build_rig`
    builds ``what`` (mimika rig, mimika retarget); :func:`rig_build_options` reads them back."""
    p.add_argument("--method", choices=list(METHODS), default="combined", help=f"vertex association of {what} (default combined)")
    p.add_argument("--weights", choices=list(WEIGHT_KINDS), default="six",
                   help="six (Eq. 7, default) or linear barycentric on the same marker triangles (no negative weights "
                        "before the smoothing; the benchmark peer, within 0.1 %% of six on ICT)")
    p.add_argument("--lam-fit", type=float, default=None,
                   help=f"Bezier fit regulariser of the six weights (default {DEFAULT_LAM_FIT})")
    p.add_argument("--lam-affine", type=float, default=None,
                   help=f"affine edge regulariser of the six weights (default {DEFAULT_LAM_AFFINE})")
    p.add_argument("--falloff", type=float, default=None, metavar="MM",
                   help=f"falloff band width outside the expressive area, mm (default {DEFAULT_FALLOFF_RATIO} x the median "
                   "marker edge; 0: METHOD's hard border)")
    p.add_argument("--smooth", type=int, default=DEFAULT_SMOOTH_ITERATIONS, metavar="N",
                   help=f"weight-smoothing iterations inside the expressive area (default {DEFAULT_SMOOTH_ITERATIONS}; 0: off)")
    neck = p.add_mutually_exclusive_group()
    neck.add_argument("--neck-band", type=float, nargs=2, default=None, metavar=("TOP", "BOTTOM"),
                      help="neck blend: below TOP (mm along the mesh's +Y, head space) the static vertices share the "
                      "head's motion with a body that keeps its orientation, all of it below BOTTOM, so a bust's shoulders "
                      "do not turn with the head; mesh parts that end above BOTTOM and that no marker moves (teeth, a tongue "
                      "modelled apart) stay with the head (docs/rig.md, Neck blend; e.g. --neck-band -30 -75 on the bundled scan). "
                      "Default: none, "
                      "everything outside the face follows the head")
    neck.add_argument("--neck-band-auto", action="store_true",
                      help="a neck blend on the band chosen for you: 5 mm below the lowest vertex the markers move, "
                      "0.3 x the markers' height wide (-30.8 to -78.6 mm on the bundled scan)")


def rig_build_options(args) -> dict:
    """The :func:`build_rig` keywords of :func:`add_rig_build_options`, checked before any work;
    a six-weight regulariser given with ``--weights linear`` (which ignores it) is refused."""
    flags = {kw: "--" + name.replace("_", "-") for kw, name in RIG_OPTION_NAMES.items()}
    given = {"method": args.method, "weights": args.weights, "lam_fit": args.lam_fit, "lam_affine": args.lam_affine,
             "falloff": args.falloff, "smooth_iterations": args.smooth,
             "neck": "auto" if args.neck_band_auto else (None if args.neck_band is None else tuple(args.neck_band))}
    unused = [flags[k] for k in unused_six_options(given)]
    if unused:
        raise RigError(f"{', '.join(unused)} regularise the six weights; --weights {args.weights} does not use them: "
                       "drop them or use --weights six")
    return check_rig_options({k: v for k, v in given.items() if v is not None}, names=flags)  # None: the default


def add_training_options(p, what: str) -> None:
    """``--train-shapes NPZ`` and ``--train-ridge RHO`` (mimika rig, mimika retarget; docs/rig.md)."""
    p.add_argument("--train-shapes", metavar="NPZ",
                   help=f"fit {what} to example shapes of the mesh (FACS scans, blendshapes): .npz with neutral and "
                   "shapes or deltas, read as mimika reads the mesh (docs/rig.md)")
    p.add_argument("--train-ridge", type=positive_number, default=None, metavar="RHO",
                   help=f"with --train-shapes: pull toward the built weights (default {DEFAULT_TRAIN_RIDGE})")
    p.add_argument("--train-nonnegative", action="store_true",
                   help="with --train-shapes: keep every trained weight >= 0 (for DCCs and engines that clamp or refuse "
                   "negative skin weights)")


def training_ridge(args, mesh: str = "mesh") -> float:
    """The ridge for :func:`mimika.engine.train_rig`; ``--train-ridge`` or ``--train-nonnegative``
    without ``--train-shapes`` is refused, and so is ``--train-shapes`` with ``--preprocess``
    (``mesh`` names what is preprocessed in the message: "mesh", "scan")."""
    if args.preprocess and args.train_shapes:
        raise RigError(f"--preprocess renumbers the {mesh}'s vertices, so --train-shapes in its vertex order would not "
                       f"match; give one of them (or preprocess the {mesh} and its shapes alike beforehand)")
    if args.train_ridge is not None and not args.train_shapes:
        raise RigError(f"--train-ridge needs --train-shapes, got --train-ridge {args.train_ridge:g} alone")
    if args.train_nonnegative and not args.train_shapes:
        raise RigError("--train-nonnegative needs --train-shapes, got it alone")
    return DEFAULT_TRAIN_RIDGE if args.train_ridge is None else float(args.train_ridge)


def neutral_index(take, frame: int | None) -> int:
    """0-based row of the file frame number ``frame`` of ``take`` (None: the first frame)."""
    if frame is None:
        return 0
    i = frame - take.first_frame
    if not 0 <= i < take.n_frames:
        raise RecordError(f"--neutral-frame must be a frame of the take ({take.first_frame}.."
                          f"{take.first_frame + take.n_frames - 1}), got {frame}")
    return i


def positive_number(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def non_negative_seconds(text: str) -> float:
    """argparse type: a finite number of seconds >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, got {text!r}") from None
    if not np.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, got {text!r}")
    return v


def frame_range_type(text: str) -> FrameRange:
    try:
        return parse_frame_range(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


@dataclass(frozen=True, slots=True)
class OutputPattern:
    """An output file pattern like ``out.####.png``: a run of ``#`` is the zero-padded frame.

    A pattern without ``#`` gets ``.####`` before the suffix when several frames are written.
    """

    pattern: str

    def path(self, frame: int) -> str:
        m = re.search(r"#+", self.pattern)
        if m is None:
            stem, dot, ext = self.pattern.rpartition(".")
            if not dot:
                return f"{self.pattern}.{frame:04d}"
            return f"{stem}.{frame:04d}.{ext}"
        width = len(m.group(0))
        return self.pattern[: m.start()] + f"{frame:0{width}d}" + self.pattern[m.end() :]

    @property
    def suffix(self) -> str:
        return self.pattern.rpartition(".")[2].lower()


def output_pattern_type(text: str) -> OutputPattern:
    """The ``-o`` pattern; without a run of ``#``, ``.####`` goes before the suffix, so the
    summary, the files and ``--preview`` all use the one pattern (``f.png`` -> ``f.####.png``)."""
    if len(re.findall(r"#+", text)) > 1:
        raise argparse.ArgumentTypeError(f"expected one run of # in the output pattern, got {text!r}")
    if "#" not in text:
        stem, dot, ext = text.rpartition(".")
        text = f"{stem}.####.{ext}" if dot and "/" not in ext else f"{text}.####"
    return OutputPattern(text)


class Progress:
    """A progress bar on stderr; silent when stderr is not a terminal or ``quiet`` is set."""

    def __init__(self, total: int, label: str = "", *, quiet: bool = False, stream=None):
        self.total = max(int(total), 1)
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.enabled = not quiet and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done = 0
        self.t0 = time.perf_counter()

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        frac = min(self.done / self.total, 1.0)
        bar = "#" * int(frac * 30)
        rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
        self.stream.write(f"\r{self.label} [{bar:<30}] {self.done}/{self.total} {rate:.1f}/s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def load_head_transforms(path: str | Path, n_frames: int) -> np.ndarray:
    """(F, 4, 4) head transforms from a ``.npy`` (as ``mimika retarget`` writes them)."""
    with open(path, "rb") as fh:
        magic = fh.read(6)
    if magic[:4] == b"PK\x03\x04":  # a zip: .npz, as mimika clean --transforms writes them
        raise RecordError(f"{path}: expected a .npy of (F, 4, 4) head transforms (as mimika retarget writes them, "
                          "with the take in capture space), got a .npz archive (mimika clean --transforms writes "
                          "one; the take mimika clean --stabilize wrote is in head space already: leave "
                          "--head-transforms out)")
    if magic != b"\x93NUMPY":
        raise RecordError(f"{path}: expected a .npy of (F, 4, 4) head transforms, got {magic!r}...")
    try:
        T = np.load(path, allow_pickle=False)
    except ValueError as exc:
        raise RecordError(f"{path}: expected a .npy of (F, 4, 4) head transforms, got {exc}") from None
    if T.shape != (n_frames, 4, 4):
        raise RecordError(f"{path}: expected head transforms of shape ({n_frames}, 4, 4), got {T.shape}")
    if not (np.issubdtype(T.dtype, np.floating) or np.issubdtype(T.dtype, np.integer)):
        raise RecordError(f"{path}: expected numeric head transforms, got dtype {T.dtype}")
    T = T.astype(np.float64)
    bad = ~np.isfinite(T).all(axis=(1, 2))
    if bad.any():
        raise RecordError(f"{path}: expected finite head transforms, got NaN in {int(bad.sum())} frames "
                          f"(first: row {int(np.flatnonzero(bad)[0])}); stabilisation failed there (fewer than 3 rigid "
                          "markers seen): fill the rigid markers' gaps before retargeting (mimika retarget --max-gap)")
    # rigid: R^T R = I, det R = +1, bottom row (0, 0, 0, 1)
    R = T[:, :3, :3]
    off = np.abs(np.einsum("fji,fjk->fik", R, R) - np.eye(3)).max(axis=(1, 2))
    bottom = np.abs(T[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1)
    det = np.linalg.det(R)
    for bad, why in (
        (bottom > 1e-9, lambda k: f"a bottom row {T[k, 3].tolist()}, not [0, 0, 0, 1]" + (
            " (transposed? mimika's matrices act on column vectors, translation in column 3)"
            if np.abs(T[k, :3, 3]).max() == 0 and np.abs(T[k, 3, :3]).max() > 0 else "")),
        (off > 1e-4, lambda k: f"a rotation part that is not orthonormal (|R^T R - I| = {off[k]:.3g})"),
        (det < 0, lambda k: f"a reflection (det R = {det[k]:.3g})"),
    ):
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise RecordError(f"{path}: expected rigid head transforms (rotation and translation), got {why(k)} in "
                              f"{int(bad.sum())} frames (first: row {k})")
    return T


def head_motion(args, take, layout, error):
    """The take in head space and its head transforms, for ``render`` and ``export-usd``:
    ``--head-transforms`` (a retarget run's: the take is in capture space, head space is ``T^-1``
    applied to it), ``--stabilize`` (the layout's rigid markers, ``--neutral-frame``), or neither
    (the take as it is, no head motion). Errors are ``error`` (the command's exception class)."""
    if args.stabilize and args.head_transforms:
        raise error("give --stabilize or --head-transforms, not both")
    if args.head_transforms:  # the run's exact head motion, not a re-stabilisation
        T = load_head_transforms(args.head_transforms, take.n_frames)
        return take.replace(positions=apply_transforms(take.positions, invert_transforms(T))), T
    if args.stabilize:
        if layout is None:
            raise error("--stabilize needs --layout (its rigid markers), got none")
        return stabilize(take, layout, neutral_frame=neutral_index(take, args.neutral_frame))
    return take, None


def note_head_transforms_beside(args, take) -> None:
    """After a run without --head-transforms or --stabilize: when a ``head_transforms.npy`` (a
    retarget run's) is beside the take, say so on stderr; the take was used as head space, so its
    head motion moved the skin. Said after the work, so that an error stays one line."""
    if args.head_transforms or args.stabilize or args.quiet or not take.source:
        return
    beside = Path(take.source).parent / "head_transforms.npy"
    if beside.is_file():
        sys.stderr.write(f"mimika {args.command}: note: the take was taken as head space, so any head motion in it moved "
                         f"the skin; {beside} (a retarget run's) is beside it: add --head-transforms {beside}\n")


def add_rig_mesh_options(p) -> None:
    """``--preprocess``, ``--units``, ``--scale``: read ``--mesh`` as the rig's mesh was read."""
    p.add_argument("--preprocess", action="store_true", help="read --mesh with preprocessing, as a rig built with "
                   "mimika rig/retarget --preprocess was")
    p.add_argument("--units", choices=("mm", "cm", "m"), help="--mesh's units, as the rig's mesh was read (default: sidecar or guess)")
    p.add_argument("--scale", type=float, help="--mesh's factor to mm, as the rig's mesh was read")


def read_rig_mesh(args, error):
    """``--mesh`` read with the options of :func:`add_rig_mesh_options`, or None without it."""
    if (args.preprocess or args.units or args.scale is not None) and not args.mesh:
        raise error("--preprocess, --units and --scale apply to --mesh; give --mesh")
    if args.units and args.scale is not None:
        raise error("give --units or --scale, not both")
    return read_mesh(args.mesh, units=args.units, scale=args.scale, preprocess=args.preprocess) if args.mesh else None
