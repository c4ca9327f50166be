"""The job file (``mimika run JOB.toml``): schema, validation and the (take x target) units.

A job file is TOML; every relative path in it is relative to the job file's folder.  Loading
validates everything before anything is written: unknown keys, wrong types, missing files,
globs that match nothing and output paths that would leave the job's output folder are each
one :class:`~mimika.errors.JobError` line naming the key, what was expected and what came.
The full schema, with an example, is in ``docs/jobs.md``.
"""

from __future__ import annotations

import glob
import hashlib
import json
import math
import os
import re
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np

from mimika import __version__
from mimika.engine._checks import TYPE_NAMES, as_float, check_regulariser, is_number, kind_name
from mimika.engine.build import RIG_OPTION_NAMES, RIG_OPTIONS, check_rig_options, unused_six_options
from mimika.engine.solve import DEFAULT_SOLVE_RIDGE, DEFAULT_SOLVE_SMOOTH, DEFAULT_SOLVE_SPARSITY, check_calibrate_frame, check_marker_weight, check_solve_options, check_solve_ridge, excluded_shapes, exclusive_groups, marker_weight_vector, shape_bound_vectors, shape_ridge_vector
from mimika.engine.jaw import MAX_PIVOT_MM, valid_pivot
from mimika.engine.train import DEFAULT_TRAIN_RIDGE, MIN_TRAIN_RIDGE, NEUTRAL_TOL_MM, neutral_units_hint
from mimika.errors import JobError, MimikaError, OutputError, RenderError
from mimika.frames import FrameRange
from mimika.engine.filters import DEFAULT_FILTER_ORDER, MAX_FILTER_ORDER, check_lowpass_cutoff, check_resample_rate, resampled_frames
from mimika.engine.gaps import DEFAULT_FILL_METHOD, DEFAULT_MAX_GAP, FILL_METHODS
from mimika.engine.spikes import DEFAULT_SPIKE_FRAMES, DEFAULT_SPIKE_THRESHOLD, MAX_SPIKE_FRAMES
from mimika.engine.swaps import DEFAULT_SWAP_TOLERANCE
from mimika.engine.retarget import check_gain
from mimika.io import read_layout, read_mesh, read_shapes, read_take
from mimika.io.c3d import check_c3d_frames
from mimika.io.curves import check_curve_names
from mimika.io.mesh import check_head_size, mesh_files
from mimika.io.usd import STAGE_UNITS
from mimika.io.usd import SUFFIXES as USD_SUFFIXES
from mimika.render.burnin import DEFAULT_TEMPLATE, BurnIn
from mimika.render.camera import parse_camera
from mimika.render.lights import DEFAULT_LIGHTS, Lights, lights_from_mapping, read_lights, scale_lights

__all__ = [
    "JobSpec",
    "TargetSpec",
    "CleanupSpec",
    "FramesSpec",
    "UsdSpec",
    "jaw_markers",
    "JAW_GROUP",
    "TakeOutSpec",
    "Unit",
    "load_job",
    "parse_job",
    "job_units",
    "job_input_files",
    "check_job_inputs",
    "contained_path",
    "canonical_hash",
    "DEFAULT_PATHS",
    "SOLVE_DEFAULTS",
    "texture_beside",
    "script_beside",
]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_PLACEHOLDERS = ("unit", "take", "target")

#: Default output paths (relative to the job's output folder); ``{unit}`` is ``TAKE_TARGET``.
DEFAULT_PATHS = {
    "frames": "{unit}/frames/{take}.####.png",
    "movie": "{unit}/{take}.mp4",
    "usd": "{unit}/{take}_{target}.usdc",
    "take": "{unit}/{take}_{target}.retargeted.c3d",
    "rig": "{unit}/{target}.rig.npz",
    "curves": "{unit}/{take}_{target}.curves.csv",
    "shapes_usd": "{unit}/{take}_{target}.shapes.usdc",
}

#: A target's ``[target.solve]`` options and their defaults (solve_shapes' keywords: ``bounds``
#: gives ``lower`` and ``upper``).
SOLVE_DEFAULTS = (("ridge", DEFAULT_SOLVE_RIDGE), ("smooth", DEFAULT_SOLVE_SMOOTH), ("sparsity", DEFAULT_SOLVE_SPARSITY),
                  ("lower", 0.0), ("upper", 1.0))


# ---------------------------------------------------------------------------- records
@dataclass(frozen=True, slots=True)
class CleanupSpec:
    """Take clean-up before retargeting (METHOD.md §10), with ``mimika clean``'s options and defaults.

    ``max_gap`` seconds (gaps up to it are filled), or ``max_gap_frames`` frames of the take as
    captured when not None (``--max-gap-frames``); ``fill`` the gap fill method (``--fill``, one of
    :data:`~mimika.engine.gaps.FILL_METHODS`); ``stabilize``: the outputs are in head space
    (head motion removed) when true, else the head transforms are applied to them;
    ``lowpass`` cutoff in Hz or None, a Butterworth of ``order`` (``--order``); ``rate``
    resampling rate in Hz or None (capture rate); ``swaps``: mend label swaps first
    (:mod:`mimika.engine.swaps`), with ``swap_tolerance`` mm; ``despike``: then remove spikes
    (:mod:`mimika.engine.spikes`), ``spike_threshold`` mm off the path, up to ``spike_frames`` long.
    """

    max_gap: float = DEFAULT_MAX_GAP
    stabilize: bool = True
    lowpass: float | None = None
    rate: float | None = None
    swaps: bool = False
    swap_tolerance: float = DEFAULT_SWAP_TOLERANCE
    despike: bool = False
    spike_threshold: float = DEFAULT_SPIKE_THRESHOLD
    spike_frames: int = DEFAULT_SPIKE_FRAMES
    max_gap_frames: int | None = None
    fill: str = DEFAULT_FILL_METHOD
    order: int = DEFAULT_FILTER_ORDER


@dataclass(frozen=True, slots=True)
class TargetSpec:
    """One target scan: ``mesh`` path, read with ``units``/``scale`` (default: the sidecar),
    optional ``preprocess`` (METHOD.md §2); ``fiducials`` is None (found automatically, §3) or
    the path of a fiducial JSON file; ``train_shapes`` the example shapes (``.npz``) of this mesh
    that the rig is trained on (:func:`mimika.engine.train_rig`, ridge ``train_ridge``, weights kept
    >= 0 when ``train_nonnegative``), or None; ``rig`` the :func:`mimika.engine.build_rig`
    options its ``rig`` table sets to other than their defaults (``(keyword, value)`` pairs, checked;
    empty: the defaults); ``shapes`` the blendshape rig (``.npz``, :func:`mimika.io.read_shapes`) the
    unit's take is solved onto (:func:`mimika.engine.solve.solve_shapes`), or None; ``solve`` its
    options, checked, every one of :data:`SOLVE_DEFAULTS` (``(keyword, value)`` pairs);
    ``jaw_pivot`` the point (mm, the target's head space) its USD outputs' jaw joint turns about
    (:func:`mimika.engine.jaw.fit_jaw` ``pivot=``), or None: fitted."""

    name: str
    mesh: Path
    units: str | None = None
    scale: float | None = None
    preprocess: bool = False
    fiducials: Path | None = None
    train_shapes: Path | None = None
    train_ridge: float = DEFAULT_TRAIN_RIDGE
    train_nonnegative: bool = False
    rig: tuple[tuple[str, object], ...] = ()
    shapes: Path | None = None
    solve: tuple[tuple[str, object], ...] = SOLVE_DEFAULTS
    jaw_pivot: tuple[float, float, float] | None = None

    def calibrate_frame_of(self, take: Path) -> int | tuple[int, int] | None:
        """``take``'s neutral for the solve (``solve.calibrate_frame``: a file frame, or an inclusive
        ``(first, last)`` hold), or None: the rig's rest markers."""
        opts = dict(self.solve)
        if "calibrate_frames" in opts:  # the table, by take: takes it does not name are not calibrated
            return dict(opts["calibrate_frames"]).get(Path(take).stem)
        return opts.get("calibrate_frame")

    def calibrate_key(self, i: int, take: Path) -> str:
        """``target[i].solve.calibrate_frame``, or ``....<stem>`` where it is a table: for messages."""
        return f"target[{i}].solve.calibrate_frame" + (f".{Path(take).stem}" if "calibrate_frames" in dict(self.solve) else "")


@dataclass(frozen=True, slots=True)
class FramesSpec:
    """Rendered frames: ``formats`` subset of (png, exr); ``frames`` a file-frame range clipped
    to each take; ``size`` (width, height) px; ``camera`` as ``mimika render --camera``;
    ``lights`` the key, fill and rim the frames are lit by (``light_scale`` applied), read from
    the table or from ``lights_file`` (an input of the job, else None); ``burn_in`` the template
    of the text burnt into the PNG frames (:mod:`mimika.render.burnin`), or None;
    ``burn_in_font`` the font file it is drawn with (an input of the job), or None (Pillow's)."""

    path: str
    formats: tuple[str, ...] = ("png",)
    frames: FrameRange = FrameRange(None, None, 1)
    size: tuple[int, int] = (640, 480)
    camera: str | None = None
    overlay: tuple[str, ...] = ()
    samples: int = 4
    texture: bool = True
    lights: Lights = DEFAULT_LIGHTS
    lights_file: Path | None = None
    burn_in: str | None = None
    burn_in_font: Path | None = None


@dataclass(frozen=True, slots=True)
class UsdSpec:
    """UsdSkel export (METHOD.md §11): ``path`` ends in .usd/.usda/.usdc/.usdz."""

    path: str
    max_influences: int | None = None
    point_cache: bool = False
    blender_script: bool = False  # also <stem>_blender.py beside it (script_beside): imports it into Blender at the rate
    # (no other output of a job ends in .py, and no input is one: it cannot land on either)
    jaw: bool | tuple[str, ...] | None = None  # a jaw joint fitted to these markers (True: the layout's jaw group), or none
    stage_units: str = "mm"  # the file's length unit (write_skel stage_units=)


@dataclass(frozen=True, slots=True)
class TakeOutSpec:
    """The retargeted take, ``.c3d`` or ``.csv``."""

    path: str


@dataclass(frozen=True, slots=True)
class JobSpec:
    """A validated job file. ``neutral_frame``: one file frame number for every take, or
    ``(take stem, frame)`` pairs for the takes that set their own (the others: their first
    frame), or None; :meth:`neutral_frame_of` gives a take's. ``curves`` and ``shapes_usd``: the
    path templates of the solve's outputs (made for the targets with ``shapes`` only), or None.
    ``strict``: a take that lacks any of the layout's markers fails its units (default: a note,
    and its rigs are built without them). ``neutral_take``: the take (path) whose neutral frame
    (``neutral_frame``, one number) every take is retargeted from, for one rig per target and one
    head space across the takes (:func:`mimika.engine.retarget.retarget`), or None.
    ``shapes_usd_blender_script``: a Blender import script beside each blend-shape USD
    (:meth:`blender_script_of`); ``shapes_usd_jaw``: its jaw joint, as ``UsdSpec.jaw``;
    ``shapes_usd_stage_units``: its length unit, as ``UsdSpec.stage_units``."""

    source: Path
    name: str
    output: Path
    takes: tuple[Path, ...]
    layout: Path
    neutral_frame: int | tuple[tuple[str, int], ...] | None
    cleanup: CleanupSpec
    targets: tuple[TargetSpec, ...]
    gains: tuple[tuple[str, float], ...]
    frames: FramesSpec | None
    movie: str | None
    usd: UsdSpec | None
    take_out: TakeOutSpec | None
    rig: str | None
    report: bool
    curves: str | None = None
    shapes_usd: str | None = None
    strict: bool = False
    neutral_take: Path | None = None
    shapes_usd_blender_script: bool = False  # [output.shapes_usd] blender_script: as UsdSpec's, beside the shapes USD
    shapes_usd_jaw: bool | tuple[str, ...] | None = None  # [output.shapes_usd] jaw: as UsdSpec's, in the shapes USD
    shapes_usd_stage_units: str = "mm"  # [output.shapes_usd] stage_units: as UsdSpec's

    def blender_script_of(self, kind: str) -> bool:
        """Whether the USD output ``kind`` (``"usd"`` or ``"shapes_usd"``) has a Blender import
        script beside it (``blender_script = true`` in its table)."""
        if kind == "usd":
            return self.usd is not None and self.usd.blender_script
        return self.shapes_usd is not None and self.shapes_usd_blender_script

    def neutral_frame_of(self, take: Path) -> int | None:
        """The file frame number of ``take``'s neutral pose, or None (its first frame)."""
        if isinstance(self.neutral_frame, tuple):
            return dict(self.neutral_frame).get(Path(take).stem)
        return self.neutral_frame

    def neutral_key(self, take: Path) -> str:
        """``job.neutral_frame``, or ``job.neutral_frame.<stem>`` where the take sets its own: for messages."""
        return f"job.neutral_frame.{Path(take).stem}" if isinstance(self.neutral_frame, tuple) else "job.neutral_frame"


@dataclass(frozen=True, slots=True)
class Unit:
    """One (take x target) unit of a job, with its output paths relative to the output folder."""

    name: str
    take: Path
    target: TargetSpec
    job: JobSpec
    paths: tuple[tuple[str, str], ...] = field(default=())

    def path(self, kind: str) -> str | None:
        return dict(self.paths).get(kind)

    @property
    def folder(self) -> str:
        """The unit's own folder (relative): manifest and report plots live there."""
        return self.name


# ---------------------------------------------------------------------------- checking helpers
class _Table:
    """A TOML table being validated: every key read is ticked off; leftovers are unknown."""

    def __init__(self, data, where: str):
        if not isinstance(data, dict):
            raise JobError(f"{where}: expected a table, got {kind_name(data)}")
        self.data, self.where, self.seen = data, where, set()

    def key(self, k: str) -> str:
        return f"{self.where}.{k}" if self.where else k

    def get(self, k, types, default=None, *, required=False, what=None):
        self.seen.add(k)
        if k not in self.data:
            if required:
                raise JobError(f"{self.key(k)}: expected {what or _names(types)}, got nothing (the key is required)")
            return default
        v = self.data[k]
        if isinstance(v, bool) and bool not in types:
            raise JobError(f"{self.key(k)}: expected {what or _names(types)}, got {kind_name(v)} {v!r}")
        if not isinstance(v, types):
            raise JobError(f"{self.key(k)}: expected {what or _names(types)}, got {kind_name(v)} {_show(v)}")
        return v

    def number(self, k, default=None, *, positive=False, minimum=None):
        v = self.get(k, (int, float), default)
        if v is None:
            return None
        v = as_float(v)  # an integer beyond the float range (TOML allows 10**400) is an infinity
        if (positive and not v > 0) or (minimum is not None and v < minimum) or not math.isfinite(v):
            need = "a finite number > 0" if positive else f"a finite number >= {minimum}"
            raise JobError(f"{self.key(k)}: expected {need}, got {v!r}")
        return v

    def integer(self, k, default=None, *, minimum: int, maximum: int | None = None):
        """An integer (not a float, not a boolean) of at least ``minimum`` (and at most ``maximum``)."""
        v = self.get(k, (int,), default)
        if v is not None and (v < minimum or (maximum is not None and v > maximum)):
            need = f"an integer >= {minimum}" if maximum is None else f"an integer {minimum}..{maximum}"
            raise JobError(f"{self.key(k)}: expected {need}, got {v!r}")
        return v

    def done(self) -> None:
        extra = sorted(set(self.data) - self.seen)
        if extra:
            raise JobError(f"{self.key(extra[0])}: unknown key (expected one of {sorted(self.seen)})")


def _names(types) -> str:
    return " or ".join(TYPE_NAMES[t] for t in types)


def _show(v) -> str:
    s = repr(v)
    return s if len(s) < 60 else s[:57] + "..."


def _input_file(base: Path, text: str, key: str) -> Path:
    p = (base / text).resolve() if not os.path.isabs(text) else Path(text).resolve()
    if p.is_dir():
        raise JobError(f"{key}: expected an existing file, got {text!r}, the folder {p}")
    if not p.is_file():
        raise JobError(f"{key}: expected an existing file, got {text!r} (no file {p})")
    return p


def contained_path(root: Path, rel: str, key: str, where: str = "the output folder") -> Path:
    """``root / rel`` after checking that it stays inside ``root``.

    Refuses an absolute path, any ``..`` part, and a path that leaves ``root`` through a symlink
    (the path is resolved as far as it exists).  Raises :class:`~mimika.errors.OutputError`.
    """
    if not isinstance(rel, str) or not rel.strip():
        raise OutputError(f"{key}: expected a relative path inside {where}, got {rel!r}")
    pure = PurePosixPath(rel.replace("\\", "/"))
    if pure.is_absolute() or os.path.isabs(rel) or re.match(r"^[A-Za-z]:", rel):
        raise OutputError(f"{key}: expected a relative path inside {where}, got the absolute path {rel!r}")
    if ".." in pure.parts:
        raise OutputError(f"{key}: expected a path inside {where}, got {rel!r} (with '..')")
    root_r = Path(root).resolve()
    full = root_r.joinpath(*pure.parts)
    real = full.resolve()  # follows symlinks that exist
    if real != root_r and root_r not in real.parents:
        raise OutputError(f"{key}: expected a path inside {where} {root_r}, got {rel!r} which resolves "
                          f"to {real} (through a symlink)")
    return full


def _template(t: _Table, k: str, default: str, suffixes: tuple[str, ...]) -> str:
    v = t.get(k, (str,), default)
    try:
        names = {m.group(1) for m in re.finditer(r"\{([^{}]*)\}", v)}
    except TypeError:  # pragma: no cover - v is a str
        names = set()
    bad = sorted(names - set(_PLACEHOLDERS))
    if bad:
        raise JobError(f"{t.key(k)}: expected placeholders from {{unit}}, {{take}}, {{target}}, got {{{bad[0]}}} in {v!r}")
    try:
        v.format(**{n: "x" for n in _PLACEHOLDERS})
    except (ValueError, IndexError, KeyError) as exc:  # an unbalanced brace, "{}" or "{0}"
        raise JobError(f"{t.key(k)}: expected a path with balanced {{unit}}, {{take}}, {{target}} placeholders, "
                       f"got {v!r} ({exc})") from None
    if suffixes and not v.lower().endswith(suffixes):
        raise JobError(f"{t.key(k)}: expected a path ending in {' or '.join(suffixes)}, got {v!r}")
    return v


def _size(t: _Table, k: str, default):
    v = t.get(k, (str, list), default, what="a size like \"640x480\" or [640, 480]")
    if isinstance(v, str):
        m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", v)
        v = [int(m.group(1)), int(m.group(2))] if m else None
    if (not isinstance(v, (list, tuple)) or len(v) != 2 or not all(isinstance(x, int) and not isinstance(x, bool)
                                                                    for x in v) or not all(1 <= x <= 16384 for x in v)):
        raise JobError(f"{t.key(k)}: expected a size like \"640x480\" or [640, 480] (1..16384 px), got {t.data[k]!r}")
    return (int(v[0]), int(v[1]))


# ---------------------------------------------------------------------------- parsing
def _takes(t: _Table, base: Path) -> tuple[Path, ...]:
    v = t.get("takes", (str, list), required=True, what="a path or glob, or an array of them")
    items = [v] if isinstance(v, str) else v
    if not items:
        raise JobError(f"{t.key('takes')}: expected at least one take path or glob, got an empty array")
    out: list[Path] = []
    for i, s in enumerate(items):
        key = f"{t.key('takes')}[{i}]"
        if not isinstance(s, str):
            raise JobError(f"{key}: expected a path or glob string, got {kind_name(s)} {_show(s)}")
        pattern = s if os.path.isabs(s) else str(base / s)
        if glob.has_magic(s):
            hits = sorted(Path(h).resolve() for h in glob.glob(pattern, recursive=True) if Path(h).is_file())
            if not hits:
                raise JobError(f"{key}: expected the glob {s!r} to match take files, got no match")
            out += hits
        else:
            out.append(_input_file(base, s, key))
    seen: dict[Path, None] = {}
    for p in out:
        seen.setdefault(p, None)
    return tuple(seen)


def _neutral_frames(v, takes: tuple[Path, ...]):
    """``job.neutral_frame``: an integer for every take, or a table take stem -> integer."""
    if not isinstance(v, dict):
        return v
    stems = [p.stem for p in takes]
    out = []
    for k, f in v.items():
        if k not in stems:
            raise JobError(f"job.neutral_frame.{k}: expected the name of one of the job's takes ({', '.join(stems)}), got {k!r}")
        if isinstance(f, bool) or not isinstance(f, int):
            raise JobError(f"job.neutral_frame.{k}: expected a file frame number (an integer), got {kind_name(f)} {_show(f)}")
        out.append((k, f))
    return tuple(out)


#: A target's ``rig`` table: its keys (mimika rig's options) -> build_rig's keywords.
RIG_KEYS = {name: kw for kw, name in RIG_OPTION_NAMES.items()}


def _rig_options(raw: dict, where: str) -> tuple[tuple[str, object], ...]:
    """A target's ``rig`` table as checked build_rig keywords (before any unit runs)."""
    unknown = sorted(str(k) for k in raw if k not in RIG_KEYS)
    if unknown:
        raise JobError(f"{where}.{', '.join(unknown)}: unknown key{'s' * (len(unknown) > 1)} (expected one of {', '.join(RIG_KEYS)})")
    given = {RIG_KEYS[k]: v for k, v in raw.items()}
    unused = [RIG_OPTION_NAMES[k] for k in unused_six_options(given)]
    if unused:
        raise JobError(f"{where}.{', '.join(unused)}: regularise the six weights; weights = {given['weights']!r} does not "
                       "use them: drop them or set weights = \"six\"")
    checked = check_rig_options(given, error=JobError, names={kw: f"{where}.{k}" for k, kw in RIG_KEYS.items()})
    # only what differs from the defaults: restating one builds the same rig, and keeps the job's keys
    return tuple((kw, checked[kw]) for kw in RIG_KEYS.values() if kw in given and checked[kw] != RIG_OPTIONS[kw])


def _solve_options(raw: dict, where: str) -> tuple[tuple[str, float], ...]:
    """A target's ``solve`` table as solve_shapes' keywords, checked as solve_shapes checks them
    (before any unit runs); every option, the defaults filled in."""
    t = _Table(raw, where)
    opts = dict(SOLVE_DEFAULTS)
    for k in ("ridge", "smooth", "sparsity"):
        v = t.get(k, (int, float))
        if v is not None:
            opts[k] = v
    b = t.get("bounds", (list,), what="[lo, hi] (numbers, -inf and inf allowed)")
    if b is not None:
        if len(b) != 2 or any(isinstance(v, bool) for v in b):
            raise JobError(f"{t.key('bounds')}: expected [lo, hi] (numbers, -inf and inf allowed), got {_show(b)}")
        opts["lower"], opts["upper"] = b
    names = {"lower": t.key("bounds") + " lo", "upper": t.key("bounds") + " hi"}
    ex = t.get("exclude", (list,), [], what="an array of shape names or patterns (\"eyeLook*\")")
    if any(not isinstance(x, str) or not x for x in ex):
        raise JobError(f"{t.key('exclude')}: expected an array of shape names or patterns (\"eyeLook*\"), got {_show(ex)}")
    mw = t.get("marker_weights", (dict,), {}, what="a table of marker label or pattern = weight (\"Chin*\" = 0.5)")
    for lab, w in mw.items():
        check_marker_weight(w, name=f"{t.key('marker_weights')}.{lab}", error=JobError)
    sb = t.get("shape_bounds", (dict,), {}, what="a table of shape name or pattern = [lo, hi] (jawOpen = [0, 0.8])")
    for pat, pair in sb.items():
        k = f"{t.key('shape_bounds')}.{pat}"
        if not isinstance(pair, list) or len(pair) != 2 or not all(is_number(v) for v in pair) or not as_float(pair[0]) < as_float(pair[1]):
            raise JobError(f"{k}: expected [lo, hi] with lo < hi (numbers, -inf and inf allowed), got {_show(pair)}")
    sr = t.get("shape_ridge", (dict,), {}, what="a table of shape name or pattern = ridge (\"cheekPuff*\" = 0.05)")
    for pat, r in sr.items():
        check_solve_ridge(r, name=f"{t.key('shape_ridge')}.{pat}", error=JobError)
    xg = t.get("exclusive", (list,), [], what="an array of groups of shape names or patterns "
               "([[\"jawLeft\", \"jawRight\"]])")
    for g in xg:
        if not isinstance(g, list) or len(g) < 2 or any(not isinstance(x, str) or not x for x in g):
            raise JobError(f"{t.key('exclusive')}: expected an array of groups of two or more shape names or patterns "
                           f"([[\"jawLeft\", \"jawRight\"]]), got {_show(g)} as a group")
    raw = t.get("calibrate_frame", (int, list, dict), what="a file frame number, [first, last], or a table of them by take")
    cal = None  # ("calibrate_frame", a frame or pair) for every take, or ("calibrate_frames", by take)
    if isinstance(raw, dict):
        by_take = tuple((k, _calibrate_frame(v, f"{t.key('calibrate_frame')}.{k}")) for k, v in raw.items())
        cal = ("calibrate_frames", by_take) if by_take else None
    elif raw is not None:
        cal = ("calibrate_frame", _calibrate_frame(raw, t.key("calibrate_frame")))
    opts = check_solve_options(**opts, error=JobError, key=lambda k: names.get(k, t.key(k)))
    t.done()
    out = tuple((k, float(opts[k])) for k, _ in SOLVE_DEFAULTS)
    # exclude, marker_weights, shape_bounds, exclusive and shape_ridge only when given: other targets keep their keys
    return (out + ((("exclude", tuple(ex)),) if ex else ()) + ((("marker_weights", tuple(mw.items())),) if mw else ())
            + ((("shape_bounds", tuple((p, (as_float(a), as_float(b))) for p, (a, b) in sb.items())),) if sb else ())
            + ((("exclusive", tuple(tuple(g) for g in xg)),) if xg else ())
            + ((("shape_ridge", tuple((p, as_float(r)) for p, r in sr.items())),) if sr else ())
            + ((cal,) if cal is not None else ()))


def _calibrate_frame(v, key: str) -> int | tuple[int, int]:
    """A ``calibrate_frame`` value: a file frame number, or ``[first, last]`` (inclusive) as a pair."""
    whole = lambda x: isinstance(x, int) and not isinstance(x, bool)  # noqa: E731
    if whole(v):
        return v
    if isinstance(v, list) and len(v) == 2 and all(whole(x) for x in v) and v[0] <= v[1]:
        return v[0], v[1]
    raise JobError(f"{key}: expected a file frame number or [first, last] (integers, first <= last), "
                   f"got {kind_name(v)} {_show(v)}")


def _targets(raw, base: Path) -> tuple[TargetSpec, ...]:
    if raw is None:
        raise JobError("target: expected at least one [[target]] table with a mesh, got nothing (the key is required)")
    items = [raw] if isinstance(raw, dict) else raw
    if not isinstance(items, list) or not items:
        raise JobError(f"target: expected one or more [[target]] tables, got {kind_name(raw)}")
    out = []
    for i, item in enumerate(items):
        t = _Table(item, f"target[{i}]")
        mesh_s = t.get("mesh", (str,), required=True, what="a mesh path")
        mesh = _input_file(base, mesh_s, t.key("mesh"))
        name = t.get("name", (str,), mesh.stem)
        if not _NAME.match(name):
            raise JobError(f"{t.key('name')}: expected a name of letters, digits, '_', '-', '.', got {name!r}")
        units = t.get("units", (str,))
        if units is not None and units not in ("mm", "cm", "m"):
            raise JobError(f"{t.key('units')}: expected one of mm, cm, m, got {units!r}")
        scale = t.number("scale", positive=True)
        if units is not None and scale is not None:
            raise JobError(f"{t.key('scale')}: expected either units or scale, got both")
        pre = t.get("preprocess", (bool,), False)
        fid_s = t.get("fiducials", (str,), "auto", what="\"auto\" or a fiducial JSON path")
        fid = None if fid_s == "auto" else _input_file(base, fid_s, t.key("fiducials"))
        shapes_s = t.get("train_shapes", (str,), what="an example-shapes .npz path")
        shapes = None if shapes_s is None else _input_file(base, shapes_s, t.key("train_shapes"))
        ridge = t.number("train_ridge", DEFAULT_TRAIN_RIDGE, positive=True)  # finite, like every number here
        ridge = check_regulariser(ridge, name=t.key("train_ridge"), error=JobError, minimum=MIN_TRAIN_RIDGE)  # before any unit
        nonneg = t.get("train_nonnegative", (bool,), False)
        for k in ("train_ridge", "train_nonnegative"):
            if shapes is None and k in item:
                raise JobError(f"{t.key(k)}: expected train_shapes beside it, got {k} alone")
        if shapes is not None and pre:
            raise JobError(f"{t.key('train_shapes')}: expected preprocess = false beside it (preprocessing renumbers "
                           "the scan's vertices, so the example shapes would no longer match), got preprocess = true")
        rig = _rig_options(t.get("rig", (dict,), {}, what="a table of rig options (" + ", ".join(RIG_KEYS) + ")"),
                           t.key("rig"))
        solve_s = t.get("shapes", (str,), what="a blendshape-rig .npz path")
        solve_shapes = None if solve_s is None else _input_file(base, solve_s, t.key("shapes"))
        if solve_shapes is not None and pre:
            raise JobError(f"{t.key('shapes')}: expected preprocess = false beside it (preprocessing renumbers "
                           "the scan's vertices, so the shapes would no longer match), got preprocess = true")
        solve_raw = t.get("solve", (dict,), what="a table of solve options (ridge, smooth, sparsity, bounds)")
        if solve_raw is not None and solve_shapes is None:
            raise JobError(f"{t.key('solve')}: expected shapes beside it (the blendshape rig to solve onto), got solve alone")
        solve = _solve_options(solve_raw or {}, t.key("solve"))
        pivot = _jaw_pivot_key(t)
        t.done()
        out.append(TargetSpec(name, mesh, units, scale, pre, fid, shapes, ridge, nonneg, rig, solve_shapes, solve, pivot))
    names = [x.name for x in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise JobError(f"target: expected unique target names, got {dup[0]!r} twice (set target.name)")
    return tuple(out)


def _lights(f: _Table, base: Path) -> tuple[Lights, Path | None]:
    """``output.frames.lights`` (a lights file, or the same tables inline) and ``light_scale``."""
    v = f.get("lights", (str, dict), what="a lights file path (.toml or .json) or a table of key, fill, rim lights")
    path = None
    if v is None:
        lights = DEFAULT_LIGHTS
    elif isinstance(v, str):
        path = _input_file(base, v, f.key("lights"))
        try:
            lights = read_lights(path)
        except (MimikaError, OSError) as exc:
            raise JobError(f"{f.key('lights')}: {exc}") from None
    else:
        lights = lights_from_mapping(v, prefix=f.key("lights") + ".", error=JobError)
    scale = f.number("light_scale", 1.0, positive=True)
    if scale != 1.0:
        try:
            lights = scale_lights(lights, scale)
        except RenderError as exc:
            raise JobError(f"{f.key('light_scale')}: {exc}") from None
    return lights, path


def _outputs(raw, base: Path) -> dict:
    t = _Table({} if raw is None else raw, "output")
    res: dict = {}
    fr = t.get("frames", (dict,))
    if fr is not None:
        f = _Table(fr, "output.frames")
        fmt = f.get("format", (str, list), "png", what="\"png\", \"exr\" or [\"png\", \"exr\"]")
        formats = tuple([fmt] if isinstance(fmt, str) else fmt)
        if not formats or any(x not in ("png", "exr") for x in formats) or len(set(formats)) != len(formats):
            raise JobError(f"output.frames.format: expected \"png\", \"exr\" or [\"png\", \"exr\"], got {fmt!r}")
        path = _template(f, "path", DEFAULT_PATHS["frames"], (".png",))
        if len(re.findall(r"#+", path)) != 1:
            raise JobError(f"output.frames.path: expected one run of # for the frame number, got {path!r}")
        rng = f.get("frames", (str,), ":", what="a frame range like \"1:240x2\" or a list like \"1,442,801\"")
        try:
            frange = FrameRange.parse(rng)
        except ValueError as exc:
            raise JobError(f"output.frames.frames: {exc}") from None
        size = _size(f, "size", [640, 480])
        camera = f.get("camera", (str,))
        if camera is not None:
            _check_camera(camera)
        ov = f.get("overlay", (list,), [], what="an array of \"markers\", \"triangles\"")
        if any(o not in ("markers", "triangles") for o in ov):
            raise JobError(f"output.frames.overlay: expected an array of \"markers\", \"triangles\", got {ov!r}")
        samples = f.get("samples", (int,), 4)
        if samples not in (0, 1, 2, 4, 8):
            raise JobError(f"output.frames.samples: expected one of 0, 1, 2, 4, 8, got {samples!r}")
        tex = f.get("texture", (bool,), True)
        lights, lights_file = _lights(f, base)
        bi = f.get("burn_in", (bool, str), False, what="true, false or a template like \"{take} {frame:05d}\"")
        burn_in = None if bi is False else DEFAULT_TEMPLATE if bi is True else bi
        if burn_in is not None:
            if "png" not in formats:
                raise JobError("output.frames.burn_in: draws on PNG frames (EXRs are data and stay clean); "
                               "add \"png\" to output.frames.format")
            try:
                BurnIn(burn_in)
            except RenderError as exc:
                raise JobError(f"output.frames.burn_in: {exc}") from None
        fv = f.get("burn_in_font", (str,), what="a font file path (.ttf, .otf, .ttc)")
        font = None
        if fv is not None:
            if burn_in is None:
                raise JobError("output.frames.burn_in_font: the font of burn_in; add burn_in = true (or a template)")
            font = _input_file(base, fv, f.key("burn_in_font"))
            try:
                BurnIn(burn_in, font=font)
            except RenderError as exc:
                raise JobError(f"output.frames.burn_in_font: {exc}") from None
        f.done()
        res["frames"] = FramesSpec(path, formats, frange, size, camera, tuple(ov), samples, tex, lights, lights_file,
                                   burn_in, font)
    mv = t.get("movie", (bool, str), False, what="true, false or an .mp4 path")
    if mv is not False:
        if "frames" not in res or "png" not in res["frames"].formats:
            raise JobError("output.movie: expected [output.frames] with PNG frames to make a movie from, got none")
        res["movie"] = DEFAULT_PATHS["movie"] if mv is True else _template(_Table({"movie": mv}, "output"), "movie", "", (".mp4",))
    u = t.get("usd", (dict, bool), False, what="a table or true/false")
    if u is not False:
        ut = _Table({} if u is True else u, "output.usd")
        path = _usd_path(ut, DEFAULT_PATHS["usd"])
        mi = ut.integer("max_influences", minimum=1, maximum=6)
        pc = ut.get("point_cache", (bool,), False)
        if pc and mi is not None:
            raise JobError("output.usd.point_cache: expected either point_cache or max_influences, got both")
        bs = ut.get("blender_script", (bool,), False)
        jw = _jaw_key(ut)
        if jw is not None and pc:
            raise JobError("output.usd.jaw: a jaw joint is a joint of the skeleton; point_cache = true has none (choose one)")
        units = _stage_units_key(ut)
        ut.done()
        res["usd"] = UsdSpec(path, mi, pc, bs, jw, units)
    tk = t.get("take", (dict, bool), False, what="a table or true/false")
    if tk is not False:
        tt = _Table({} if tk is True else tk, "output.take")
        path = _template(tt, "path", DEFAULT_PATHS["take"], (".c3d", ".csv"))
        fmt = tt.get("format", (str,))
        if fmt is not None:
            if fmt not in ("c3d", "csv"):
                raise JobError(f"output.take.format: expected c3d or csv, got {fmt!r}")
            _same_format(tt, path, fmt)
            path = path.rsplit(".", 1)[0] + "." + fmt
        tt.done()
        res["take"] = TakeOutSpec(path)
    rg = t.get("rig", (bool, str), False, what="true, false or an .npz path")
    if rg is not False:
        res["rig"] = DEFAULT_PATHS["rig"] if rg is True else _template(_Table({"rig": rg}, "output"), "rig", "", (".npz",))
    cv = t.get("curves", (bool, str), False, what="true, false or a .csv path")
    if cv is not False:
        res["curves"] = DEFAULT_PATHS["curves"] if cv is True else _template(_Table({"curves": cv}, "output"), "curves", "", (".csv",))
    su = t.get("shapes_usd", (dict, bool), False, what="a table or true/false")
    if su is not False:
        st = _Table({} if su is True else su, "output.shapes_usd")
        path = _usd_path(st, DEFAULT_PATHS["shapes_usd"])
        res["shapes_usd_blender_script"] = st.get("blender_script", (bool,), False)
        res["shapes_usd_jaw"] = _jaw_key(st)
        res["shapes_usd_stage_units"] = _stage_units_key(st)
        st.done()
        res["shapes_usd"] = path
    res["report"] = t.get("report", (bool,), True)
    t.done()
    return res


def _jaw_pivot_key(t: _Table) -> tuple[float, float, float] | None:
    """A target's ``jaw_pivot``: ``[x, y, z]``, mm within ``MAX_PIVOT_MM`` of the origin, or None."""
    v = t.get("jaw_pivot", (list,), what="[x, y, z] in mm (the target's head space)")
    if v is None:
        return None
    p = valid_pivot(v) if all(is_number(x) for x in v) else None  # TOML: no booleans among the numbers
    if p is None:
        raise JobError(f"{t.key('jaw_pivot')}: expected [x, y, z], three finite numbers in mm within {MAX_PIVOT_MM:g} mm "
                       f"of the origin, got {_show(v)}")
    return tuple(float(x) for x in p)


def _stage_units_key(t: _Table) -> str:
    """A USD table's ``stage_units``: ``"mm"`` (the default), ``"cm"`` or ``"m"``."""
    what = ", ".join(f'"{k}"' for k in list(STAGE_UNITS)[:-1]) + f' or "{list(STAGE_UNITS)[-1]}"'  # "mm", "cm" or "m"
    u = t.get("stage_units", (str,), "mm", what=what)
    if u not in STAGE_UNITS:
        raise JobError(f"{t.key('stage_units')}: expected {what}, got {_show(u)}")
    return u


def _jaw_key(t: _Table) -> bool | tuple[str, ...] | None:
    """A USD table's ``jaw``: True (the layout's jaw group), the labels given, or None."""
    jw = t.get("jaw", (bool, list), False, what="true (the layout's jaw group) or an array of marker labels")
    if isinstance(jw, list) and (len(jw) < 3 or any(not isinstance(x, str) or not x for x in jw) or len(set(jw)) != len(jw)):
        raise JobError(f"{t.key('jaw')}: expected true (the layout's jaw group) or an array of three or more distinct "
                       f"marker labels, got {_show(jw)}")
    return True if jw is True else tuple(jw) if jw else None


def _usd_path(t: _Table, default: str) -> str:
    """A USD output table's ``path`` (default ``default``) with its ``format`` applied."""
    path = _template(t, "path", default, USD_SUFFIXES)
    fmt = t.get("format", (str,))
    if fmt is not None:
        kinds = [x[1:] for x in USD_SUFFIXES]
        if fmt not in kinds:
            raise JobError(f"{t.key('format')}: expected one of {', '.join(kinds)}, got {fmt!r}")
        _same_format(t, path, fmt)
        path = path.rsplit(".", 1)[0] + "." + fmt
    return path


def _same_format(t: _Table, path: str, fmt: str) -> None:
    """A ``path`` given with a ``format`` of another suffix is refused, not silently renamed."""
    if "path" in t.data and not path.lower().endswith("." + fmt):
        raise JobError(f"{t.key('format')}: expected the suffix of {t.key('path')} ({path!r}) or no format, got {fmt!r}")


def _check_camera(text: str) -> None:
    """The renderer's own parser and checks (coincident points, fov, up along the view)."""
    try:
        parse_camera(text)
    except RenderError as exc:
        raise JobError(f"output.frames.camera: {exc}") from None


def parse_job(data: dict, source: Path, *, output: str | os.PathLike | None = None) -> JobSpec:
    """Validate the parsed TOML ``data`` of the job file ``source``; see :func:`load_job`."""
    base = source.parent
    top = _Table(data, "")
    j = _Table(top.get("job", (dict,), required=True, what="a [job] table"), "job")
    name = j.get("name", (str,), source.stem)
    out_rel = j.get("output", (str,), f"{source.stem}-out")
    if output is not None:
        out_dir = Path(output).resolve()
    else:
        out_dir = contained_path(base, out_rel, "job.output", "the job file's folder (--output writes elsewhere)").resolve()
    takes = _takes(j, base)
    layout = _input_file(base, j.get("layout", (str,), required=True, what="a marker layout path"), "job.layout")
    neutral = _neutral_frames(j.get("neutral_frame", (int, dict), what="a file frame number, or a table of them by take "
                                    "name (Jaw = 12)"), takes)
    strict = j.get("strict", (bool,), False)
    nt = j.get("neutral_take", (str,), what="the path of a take (.c3d, .csv, .trc)")
    neutral_take = None if nt is None else _input_file(base, nt, "job.neutral_take")
    if neutral_take is not None and isinstance(neutral, tuple):
        raise JobError("job.neutral_frame: expected one frame number of job.neutral_take (every take's neutral is its "
                       "frame), got a table of them by take")
    j.done()
    c = _Table(top.get("cleanup", (dict,), {}), "cleanup")
    max_gap = c.number("max_gap", DEFAULT_MAX_GAP, minimum=0.0)
    gap_frames = c.integer("max_gap_frames", minimum=0)
    if gap_frames is not None and "max_gap" in c.data:  # mimika clean's --max-gap has a default to override; a key has none
        raise JobError("cleanup.max_gap_frames: expected either max_gap (seconds) or max_gap_frames (frames), got both")
    methods = f"one of {', '.join(FILL_METHODS)}"
    fill = c.get("fill", (str,), DEFAULT_FILL_METHOD, what=methods)
    if fill not in FILL_METHODS:
        raise JobError(f"cleanup.fill: expected {methods}, got {fill!r}")
    if "fill" in c.data and (gap_frames == 0 or (gap_frames is None and max_gap == 0)):
        raise JobError("cleanup.fill: sets how gaps are filled, and the gap limit 0 fills none; drop one")
    stab = c.get("stabilize", (bool,), True)
    lp = c.get("lowpass", (int, float, bool), False, what="a cutoff in Hz or false")
    if lp is True or (lp is not False and not float(lp) > 0):
        raise JobError(f"cleanup.lowpass: expected a cutoff in Hz > 0 or false, got {lp!r}")
    order = c.integer("order", DEFAULT_FILTER_ORDER, minimum=1, maximum=MAX_FILTER_ORDER)
    if "order" in c.data and lp is False:
        raise JobError("cleanup.order: sets the filter order of cleanup.lowpass; add lowpass = HZ")
    rate = c.number("rate", None, positive=True)
    swaps = c.get("swaps", (bool,), False)
    tol = c.number("swap_tolerance", DEFAULT_SWAP_TOLERANCE, positive=True)
    if "swap_tolerance" in c.data and not swaps:
        raise JobError("cleanup.swap_tolerance: sets the test of cleanup.swaps; add swaps = true")
    despike = c.get("despike", (bool,), False)
    spike = c.number("spike_threshold", DEFAULT_SPIKE_THRESHOLD, positive=True)
    spike_frames = c.integer("spike_frames", DEFAULT_SPIKE_FRAMES, minimum=1, maximum=MAX_SPIKE_FRAMES)
    for k in ("spike_threshold", "spike_frames"):
        if k in c.data and not despike:
            raise JobError(f"cleanup.{k}: sets the test of cleanup.despike; add despike = true")
    if "first_frame" in c.data:  # mimika clean's --first-frame: not a job key (docs/jobs.md)
        raise JobError("cleanup.first_frame: unknown key (a job keeps its takes' frame numbers, which its neutral_frame "
                       "and frame ranges name): renumber the take first, mimika clean TAKE -o OUT --max-gap 0 --first-frame N "
                       "(docs/jobs.md)")
    c.done()
    cleanup = CleanupSpec(max_gap, stab, None if lp is False else float(lp), rate, swaps, tol, despike, spike,
                          spike_frames=spike_frames, max_gap_frames=gap_frames, fill=fill, order=order)
    targets = _targets(top.get("target", (dict, list), required=True, what="one or more [[target]] tables"), base)
    g = _Table(top.get("gains", (dict,), {}), "gains")
    gains = []
    for k in sorted(g.data):
        gains.append((k, check_gain(g.number(k, minimum=0.0), name=g.key(k), error=JobError)))
    g.done()
    outs = _outputs(top.get("output", (dict,)), base)
    top.done()
    for kind in ("curves", "shapes_usd"):  # made for the targets with shapes; for none, a mistake
        if kind in outs and not any(t.shapes is not None for t in targets):
            raise JobError(f"output.{kind}: expected a [[target]] with shapes (the blendshape rig to solve onto), got none")
    usd = outs.get("usd")
    for i, t in enumerate(targets):
        # a target writes a blend-shape USD only with shapes: without them, [output.shapes_usd] jaw is not its
        jaw_out = (usd is not None and usd.jaw is not None) or (outs.get("shapes_usd_jaw") is not None and t.shapes is not None)
        if t.jaw_pivot is not None and not jaw_out:
            raise JobError(f"target[{i}].jaw_pivot: places the jaw joint of [output.usd] jaw or [output.shapes_usd] jaw"
                           + (" (a blend-shape USD, which a target without shapes does not write)" if outs.get("shapes_usd_jaw")
                              is not None else "") + "; expected one of them, got neither")
        if usd is not None and usd.max_influences == 1 and dict(t.rig).get("neck") is not None:
            raise JobError(f"output.usd.max_influences: expected 2 or more with target[{i}].rig.neck_band (a static vertex in "
                           "the neck takes the head and the body joints), got 1")
        if t.shapes is not None and "curves" not in outs and "shapes_usd" not in outs:
            raise JobError(f"target[{i}].shapes: expected [output] curves or shapes_usd to solve onto them, got neither")
        stems = [p.stem for p in takes]
        for k, _ in dict(t.solve).get("calibrate_frames", ()):
            if k not in stems:
                raise JobError(f"target[{i}].solve.calibrate_frame.{k}: expected the name of one of the job's takes "
                               f"({', '.join(stems)}), got {k!r}")
    return JobSpec(source.resolve(), name, out_dir, takes, layout, neutral, cleanup, targets, tuple(gains),
                   outs.get("frames"), outs.get("movie"), outs.get("usd"), outs.get("take"), outs.get("rig"),
                   outs["report"], outs.get("curves"), outs.get("shapes_usd"), strict, neutral_take,
                   outs.get("shapes_usd_blender_script", False), outs.get("shapes_usd_jaw"),
                   outs.get("shapes_usd_stage_units", "mm"))


def load_job(path: str | os.PathLike, *, output: str | os.PathLike | None = None) -> JobSpec:
    """Read and validate a job file, writing nothing.

    Parameters
    ----------
    path : path-like
        The TOML job file; relative paths in it are relative to its folder.
    output : path-like, optional
        Overrides ``job.output`` (the command line's ``--output``).

    Returns
    -------
    JobSpec

    Raises
    ------
    JobError
        Unreadable TOML, unknown keys, wrong types, missing files, globs matching nothing,
        duplicate unit names, and the like: one line naming the key.
    OutputError
        An output path that is absolute, has ``..`` or leaves the output folder by a symlink.
    """
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8-sig")  # a byte-order mark (Windows editors) is not content
    except FileNotFoundError:
        raise JobError(f"expected a job file, got {str(path)!r} (no such file)") from None
    except IsADirectoryError:
        raise JobError(f"expected a job file, got the folder {str(path)!r}") from None
    except UnicodeDecodeError:
        raise JobError(f"{p}: expected a UTF-8 TOML job file, got undecodable bytes") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise JobError(f"{p}: expected a TOML job file, got invalid TOML ({exc})") from None
    except RecursionError:
        raise JobError(f"{p}: expected a TOML job file, got tables or arrays nested too deep to parse") from None
    job = parse_job(data, p.resolve(), output=output)
    check_job_inputs(job)  # with job_units: containment, name clashes, inputs, before anything is written
    return job


def job_input_files(job: JobSpec) -> set[Path]:
    """Every file the job reads, resolved: the job file, takes, layout, lights file, and each
    target's mesh (with its sidecar and texture), fiducials, training and blendshape files."""
    lights_file = () if job.frames is None else tuple(x for x in (job.frames.lights_file, job.frames.burn_in_font) if x)
    neutral = () if job.neutral_take is None else (job.neutral_take,)
    inputs = {Path(x).resolve() for x in (*job.takes, job.layout, job.source, *lights_file, *neutral)}
    for t in job.targets:
        inputs |= {Path(x).resolve() for x in (*mesh_files(t.mesh), t.fiducials, t.train_shapes, t.shapes) if x is not None}
    return inputs


def check_job_inputs(job: JobSpec) -> None:
    """Before anything is written: the units' output paths (:func:`job_units`), the layout (it
    reads, and has the groups ``[gains]`` names), and that no output is one of the job's input
    files: no explicit output path is an input, no input lies in a unit's folder (rewritten:
    fiducials.json, manifest.json, report/, textures) and none is the job's report; and, with
    ``cleanup.rate``, that it is within the resampling cap of every take; with ``cleanup.lowpass``,
    that it is below every take's Nyquist rate; with a ``.c3d`` take output, that the frame
    numbers fit a C3D header."""
    units = job_units(job)
    try:
        layout = read_layout(job.layout)
    except MimikaError as exc:
        raise JobError(f"job.layout: expected a marker layout, got {exc}") from None
    for name, _ in job.gains:
        if name not in layout.groups:
            raise JobError(f"gains.{name}: expected a group of the layout ({sorted(layout.groups)}), got {name!r}")
    for key, spec in (("output.usd.jaw", job.usd.jaw if job.usd is not None else None),
                      ("output.shapes_usd.jaw", job.shapes_usd_jaw if job.shapes_usd is not None else None)):
        if spec is None:
            continue
        jaw = jaw_markers(spec, layout)
        if len(jaw) < 3:
            raise JobError(f"{key}: expected three or more markers in the layout's {JAW_GROUP!r} group, got "
                           f"{len(jaw)}{': ' + ', '.join(jaw) if jaw else ''} (name them: jaw = [\"Chin\", ...])")
        unknown = [x for x in jaw if x not in layout.labels]
        if unknown:
            raise JobError(f"{key}: expected markers of the layout, got {', '.join(map(repr, unknown))}")
    inputs = job_input_files(job)
    for i, t in enumerate(job.targets):
        try:  # the units: a wrong one fails every unit of the target, so say it before any starts
            mesh = read_mesh(t.mesh, units=t.units, scale=t.scale)
        except (MimikaError, OSError):
            mesh = None  # unreadable: fails its own units, as an unreadable take does
        if mesh is not None:
            try:
                check_head_size(mesh, t.mesh, what="target scan", fix=f"check target[{i}].units or target[{i}].scale")
            except MimikaError as exc:
                raise JobError(f"target[{i}].mesh: {exc}") from None
        if t.shapes is not None:
            _check_solve_shapes(job, t, i, mesh)
    for u in units:
        for kind, rel in u.paths:
            key = f"output.{kind}" + (".path" if kind in _TABLE_KINDS else "")
            beside = (texture_beside(rel),) if kind in ("usd", "shapes_usd") and not rel.lower().endswith(".usdz") else ()
            for r in (rel, *beside):
                out = (job.output / r).resolve()
                if out in inputs:
                    raise JobError(f"{key}: expected an output path, got {r!r}{' (its texture)' if r != rel else ''}, "
                                   f"which is the input {str(out)!r}")
        folder = (job.output / u.name).resolve()
        inside = sorted(str(p) for p in inputs if folder in p.parents)
        if inside:
            raise JobError(f"expected the job's inputs outside the unit folders it rewrites, got {inside[0]!r} in {u.name}/")
    for name in ("report.md", "report.html"):
        if (job.output / name).resolve() in inputs:
            raise JobError(f"expected the job's inputs outside its outputs, got {str(job.output / name)!r} (the job's report)")
    ranged = job.frames is not None and job.frames.frames.bounded
    c3d_out = job.take_out is not None and str(job.take_out.path).lower().endswith(".c3d")
    if job.neutral_take is not None:  # every unit's neutral: unreadable, or without the frame, it fails the job
        try:
            first, last = _cleaned_frames(job, read_take(job.neutral_take), job.neutral_take)
        except (MimikaError, OSError) as exc:
            raise JobError(f"job.neutral_take: {getattr(exc, 'strerror', None) or exc}"
                           + (f": {job.neutral_take}" if isinstance(exc, OSError) else "")) from None
        nf = job.neutral_frame
        if nf is not None and not first <= nf <= last:
            raise JobError(f"job.neutral_frame: expected a frame number of the neutral take {job.neutral_take.name} in "
                           f"{first}:{last}, got {nf}")
    own_neutral = job.neutral_frame is not None and job.neutral_take is None
    calibrated = [(i, t) for i, t in enumerate(job.targets) if {"calibrate_frame", "calibrate_frames"} & set(dict(t.solve))]
    if job.cleanup.rate is not None or job.cleanup.lowpass is not None or own_neutral or ranged or c3d_out or calibrated:
        # these need each take's rate and frames: read them now, so no unit starts work to fail
        for t in job.takes:
            try:
                take = read_take(t)
            except (MimikaError, OSError):
                continue  # an unreadable take fails its own units, not the job (tests/job: failures are isolated)
            first, last = _cleaned_frames(job, take, t)
            if c3d_out:
                try:
                    check_c3d_frames(first, last - first + 1)
                except MimikaError as exc:
                    raise JobError(f"output.take.path: {exc} ({t.name}): [output] take = {{ format = \"csv\" }}") from None
            nf = job.neutral_frame_of(t)
            if own_neutral and nf is not None and not first <= nf <= last:
                raise JobError(f"{job.neutral_key(t)}: expected a frame number of {t.name} in {first}:{last}, got {nf}")
            for i, tg in calibrated:
                cf = tg.calibrate_frame_of(t)
                if cf is not None:  # a table that leaves the take out: not calibrated
                    check_calibrate_frame(cf, first, last, key=tg.calibrate_key(i, t), take=t.name, error=JobError)
            if ranged and not job.frames.frames.clip(first, last):
                raise JobError(f"output.frames.frames: expected a range that meets the take's frames {first}:{last} "
                               f"({t.name}), got {job.frames.frames}")


#: The layout group ``[output.usd] jaw = true`` fits the jaw joint to.
JAW_GROUP = "jaw"


def jaw_markers(jaw: bool | tuple[str, ...], layout) -> tuple[str, ...]:
    """The jaw joint's markers of ``UsdSpec.jaw``: the given labels, or (``jaw = true``) the
    layout's ``jaw`` group."""
    return tuple(layout.groups.get(JAW_GROUP, ())) if jaw is True else tuple(jaw)


def _cleaned_frames(job: JobSpec, take, path: Path) -> tuple[int, int]:
    """The first and last file frame numbers of ``take`` after the job's clean-up (``cleanup.rate``
    resamples them), its lowpass and rate checked against it."""
    n = take.n_frames
    if job.cleanup.lowpass is not None:
        try:
            check_lowpass_cutoff(take, job.cleanup.lowpass)
        except MimikaError as exc:
            raise JobError(f"cleanup.lowpass: {exc} ({path.name})") from None
    if job.cleanup.rate is not None:
        try:
            check_resample_rate(take, job.cleanup.rate)
        except MimikaError as exc:
            raise JobError(f"cleanup.rate: {exc} ({path.name})") from None
        if job.cleanup.rate != take.rate:  # the frames resample_report will give
            n = resampled_frames(n, take.rate, job.cleanup.rate)
    return take.first_frame, take.first_frame + n - 1


def _check_solve_shapes(job: JobSpec, t: TargetSpec, i: int, mesh) -> None:
    """A target's ``shapes``, before any unit: they read, their names fit the curves CSV, and
    (where the mesh reads) they are the mesh's vertices, as solve_shapes will check them."""
    key = f"target[{i}].shapes"
    try:
        shapes = read_shapes(t.shapes)
    except (MimikaError, OSError) as exc:
        raise JobError(f"{key}: {exc}") from None
    if job.curves is not None:
        try:
            check_curve_names(shapes.names, t.shapes)
        except MimikaError as exc:
            raise JobError(f"{key}: {exc}") from None
    so = dict(t.solve)
    try:  # the exclude patterns must name shapes of this file (a typo would exclude nothing)
        off = excluded_shapes(shapes.names, so.get("exclude", ()), error=JobError)
    except JobError as exc:
        raise JobError(f"target[{i}].solve.exclude: {exc}") from None
    sb = so.get("shape_bounds")
    try:  # the shape-bounds patterns too
        lo, hi = shape_bound_vectors(shapes.names, so["lower"], so["upper"], dict(sb) if sb else None, error=JobError)
    except JobError as exc:
        raise JobError(f"target[{i}].solve.shape_bounds: {exc}") from None
    if so["sparsity"] > 0 and (lo[~off] < 0).any():  # with sparsity no negative lower bound on a solved shape
        raise JobError(f"target[{i}].solve.shape_bounds: sparsity (an L1 term on the weights) needs every lower "
                       f"bound >= 0, got {shapes.names[int(np.flatnonzero(~off & (lo < 0))[0])]!r} below 0")
    if so.get("exclusive"):  # the exclusive groups name two or more shapes each, every one allowed weight 0
        try:
            exclusive_groups(shapes.names, [list(g) for g in so["exclusive"]], lo, hi, error=JobError)
        except JobError as exc:
            raise JobError(f"target[{i}].solve.exclusive: {exc}") from None
    if so.get("shape_ridge"):  # the shape-ridge patterns name shapes too
        try:
            shape_ridge_vector(shapes.names, so["ridge"], dict(so["shape_ridge"]), error=JobError)
        except JobError as exc:
            raise JobError(f"target[{i}].solve.shape_ridge: {exc}") from None
    mw = so.get("marker_weights")
    if mw:  # and the marker-weight patterns markers of the layout
        try:
            marker_weight_vector(read_layout(job.layout).labels, dict(mw), error=JobError)
        except (JobError, MimikaError, OSError) as exc:
            raise JobError(f"target[{i}].solve.marker_weights: {exc}") from None
    if mesh is None:
        return
    n = len(mesh.vertices)
    if shapes.neutral.shape[0] != n:
        raise JobError(f"{key}: expected the shapes of the target mesh's {n} vertices, got {shapes.neutral.shape[0]}")
    gap = np.linalg.norm(shapes.neutral - np.asarray(mesh.vertices, dtype=np.float64), axis=1)
    worst = int(np.argmax(gap)) if n else 0
    if n and gap[worst] > NEUTRAL_TOL_MM:
        raise JobError(f"{key}: expected a neutral that is the target mesh as the job reads it (same vertex order, mm, within "
                       f"{NEUTRAL_TOL_MM} mm), got {gap[worst]:.4g} mm apart at vertex {worst}"
                       + neutral_units_hint(shapes.neutral, mesh.vertices))


#: Output kinds given as a table, whose path is the table's ``path`` key.
_TABLE_KINDS = ("frames", "usd", "take", "shapes_usd")


def script_beside(rel: str) -> str:
    """The Blender import script a ``blender_script = true`` in ``[output.usd]`` or
    ``[output.shapes_usd]`` writes beside the USD at ``rel``: ``<stem>_blender.py``."""
    p = PurePosixPath(rel)
    return (p.parent / f"{p.stem}_blender.py").as_posix()


def texture_beside(rel: str) -> str:
    """The base-colour texture a ``.usd``/``.usda``/``.usdc`` output at ``rel`` writes beside itself
    (when the target has one): ``<stem>_basecolor.png``."""
    p = PurePosixPath(rel)
    return (p.parent / f"{p.stem}_basecolor.png").as_posix()


def job_units(job: JobSpec) -> tuple[Unit, ...]:
    """The (take x target) units of a job, in take order then target order, paths checked.

    Raises :class:`~mimika.errors.JobError` when two units would share a name or an output
    path, :class:`~mimika.errors.OutputError` when a path leaves the output folder.
    """
    units: list[Unit] = []
    used: dict[str, str] = {}
    stems = [t.stem for t in job.takes]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise JobError(f"job.takes: expected takes with distinct file names (they name the outputs), got {dup[0]!r} "
                       "more than once")
    kinds = {"frames": job.frames and job.frames.path, "movie": job.movie, "usd": job.usd and job.usd.path,
             "take": job.take_out and job.take_out.path, "rig": job.rig, "curves": job.curves, "shapes_usd": job.shapes_usd}
    for take in job.takes:
        for target in job.targets:
            uname = f"{take.stem}_{target.name}"
            paths = []
            for kind, tmpl in kinds.items():
                if not tmpl or (kind in ("curves", "shapes_usd") and target.shapes is None):
                    continue  # the solve's outputs: only for a target with shapes to solve onto
                rel = tmpl.format(unit=uname, take=take.stem, target=target.name)
                key = f"output.{kind}" + (".path" if kind in _TABLE_KINDS else "")
                contained_path(job.output, rel, key)
                probe = rel.replace("#", "0")
                if probe in used:
                    raise JobError(f"{key}: expected a distinct path per unit (use {{unit}}, {{take}} or {{target}}), "
                                   f"got {rel!r} for two outputs")
                used[probe] = uname
                if kind in ("usd", "shapes_usd") and not rel.lower().endswith(".usdz"):  # its texture, beside it
                    tex = texture_beside(rel)
                    if tex in used:
                        raise JobError(f"{key}: expected a path whose texture ({tex!r}) is no other output, got {rel!r}")
                    used[tex] = uname
                if kind in ("usd", "shapes_usd") and job.blender_script_of(kind):  # its Blender script, beside it
                    script = script_beside(rel)
                    if script in used:
                        raise JobError(f"{key}: expected a path whose Blender script ({script!r}) is no other output, "
                                       f"got {rel!r}")
                    used[script] = uname
                paths.append((kind, rel))
            contained_path(job.output, f"{uname}/manifest.json", "unit folder")
            units.append(Unit(uname, take, target, job, tuple(paths)))
    return tuple(units)


# ---------------------------------------------------------------------------- hashing
def canonical_hash(obj) -> str:
    """sha256 of the canonical JSON (sorted keys, no spaces) of ``obj`` (paths as strings)."""

    def conv(o):
        if isinstance(o, Path):
            return str(o)
        if isinstance(o, FrameRange):
            return str(o)
        if isinstance(o, tuple):
            return [conv(x) for x in o]
        if isinstance(o, list):
            return [conv(x) for x in o]
        if isinstance(o, dict):
            return {str(k): conv(v) for k, v in o.items()}
        if hasattr(o, "__dataclass_fields__"):
            return conv(asdict(o))
        return o

    text = json.dumps(conv(obj), sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(f"mimika {__version__}\n{text}".encode()).hexdigest()
