"""One (take x target) unit of a job: clean the take, retarget it onto the target scan, build
the target rig, and write what the job asks for, redoing only what the manifest says is stale.

Pipeline (METHOD.md §10, §9, §5-8, §11): read take, layout and mesh -> :func:`clean_take`: mend
label swaps (``swaps``; else note them) -> remove spikes (``despike``) -> fill gaps (``max_gap``
or ``max_gap_frames``, ``fill``) -> low-pass (``order``) -> resample -> stabilisation report ->
target fiducials (given or found, §3) -> :func:`~mimika.engine.retarget.retarget` (stabilise,
warp, Eq. 2, Jacobian, gains, rig) -> outputs: rig ``.npz``, retargeted take, UsdSkel, the solve
onto the target's shapes (shape curves CSV, UsdSkel blend shapes; docs/solve.md), frames
(PNG/EXR), movie, report plots.

Every output is written atomically and recorded in the unit's manifest as soon as it is done,
so a run killed at any point resumes where it stopped; the computation before the outputs is
deterministic, so what a resumed run writes is byte-identical to an uninterrupted run.
"""

from __future__ import annotations

import re
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mimika import __version__
from mimika.engine import MarkerLayout, Take, fill_gaps_report, find_swaps, fix_swaps_report, remove_spikes_report, lowpass_report, resample_report
from mimika.engine.cleanup import GapReport
from mimika.engine.fiducials import find_fiducials
from mimika.engine.folds import FOLD_REPORT_MM2, turned_faces
from mimika.engine.missing import fill_missing_displacements
from mimika.engine.retarget import retarget
from mimika.engine.jaw import fit_jaw, jaw_text
from mimika.engine.solve import solve_shapes
from mimika.engine.swaps import Swap, describe_swaps
from mimika.engine.train import train_rig, training_summary
from mimika.errors import JobError, MimikaError, MimikaWarning
from mimika.io import read_take, write_take
from mimika.io.blender import write_blender_script
from mimika.io.c3d import read_c3d_extras
from mimika.io.curves import write_curves
from mimika.io.fiducials import load_fiducial_template, read_fiducials, write_fiducials, write_preview
from mimika.io.layout import read_layout
from mimika.io.mesh import read_mesh
from mimika.io.shapes import read_shapes
from mimika.io.usd import write_skel
from mimika.io.usd_shapes import write_blendshapes
from mimika.job import plots
from mimika.job.manifest import Manifest, is_fresh, read_manifest, sha256_file
from mimika.job.spec import CleanupSpec, Unit, canonical_hash, jaw_markers, script_beside, texture_beside
from mimika.render.burnin import BurnIn
from mimika.render.camera import frame_bounds, parse_camera
from mimika.render.images import read_png, write_exr, write_png
from mimika.render.lights import DEFAULT_LIGHTS, lights_record
from mimika.render.movie import FFMPEG_MISSING, ffmpeg_path, write_mp4
from mimika.render.renderer import Renderer

__all__ = ["UnitResult", "CleanedTake", "clean_take", "unit_inputs", "unit_keys", "plan_key", "up_to_date", "run_unit",
           "REPORT_DIR", "PLOTS"]

#: Folder of a unit's report images, inside the unit's folder.
REPORT_DIR = "report"
#: The report images of a unit (file name -> what it shows).
PLOTS = {
    "gaps.png": "gaps before and after filling",
    "stabilization.png": "head stabilisation residual",
    "trajectories.png": "marker trajectories (retargeted, head space)",
    "fiducials.png": "fiducials on the target",
    "weights.png": "rig weight map (dominant marker)",
    "contact_sheet.png": "rendered frames",
}
_CONTACT_MAX = 12


@dataclass(frozen=True, slots=True)
class UnitResult:
    """What running a unit did: ``ok``; ``error`` (one line) when not; relative paths
    ``written`` (redone) and ``kept`` (fresh from before); ``notes`` for people; ``seconds``."""

    name: str
    ok: bool
    error: str = ""
    written: tuple[str, ...] = ()
    kept: tuple[str, ...] = ()
    removed: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    seconds: float = 0.0
    skipped: bool = False

    def as_dict(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------------- hashes and keys
def unit_inputs(unit: Unit) -> dict:
    """sha256 of each input file of ``unit``: take, layout, mesh (and its sidecar), fiducials,
    train_shapes, and the shapes to solve onto when the unit solves (only its solve outputs' keys
    hash those: :func:`_common` leaves them out)."""
    files = {"take": unit.take, "layout": unit.job.layout, "mesh": unit.target.mesh}
    sidecar = unit.target.mesh.with_suffix(".mimika.toml")
    if sidecar.is_file():
        files["mesh_sidecar"] = sidecar
    if unit.target.fiducials is not None:
        files["fiducials"] = unit.target.fiducials
    if unit.target.train_shapes is not None:
        files["train_shapes"] = unit.target.train_shapes
    if unit.job.neutral_take is not None:  # only then: jobs without one keep their keys
        files["neutral_take"] = unit.job.neutral_take
    if _solves(unit):
        files["shapes"] = unit.target.shapes
    return {k: {"path": str(p), "sha256": sha256_file(p)} for k, p in files.items()}


def _common(unit: Unit, inputs: dict) -> dict:
    j = unit.job
    target = {"units": unit.target.units, "scale": unit.target.scale, "preprocess": unit.target.preprocess,
              "fiducials": "given" if unit.target.fiducials else "auto"}
    if unit.target.train_shapes is not None:  # only then: jobs without training keep their keys
        target["train_ridge"] = unit.target.train_ridge
        target["train_nonnegative"] = unit.target.train_nonnegative
    if unit.target.rig:  # likewise: jobs without a rig table keep their keys
        target["rig"] = dict(unit.target.rig)
    cleanup = asdict(j.cleanup)
    if not j.cleanup.swaps:  # only then: jobs that do not mend swaps keep their keys
        del cleanup["swaps"], cleanup["swap_tolerance"]
    if not j.cleanup.despike:  # likewise for spikes
        del cleanup["despike"], cleanup["spike_threshold"]
    for k in _LATER_CLEANUP:  # and for these where they are the defaults (restating one changes nothing)
        if cleanup[k] == getattr(_DEFAULT_CLEANUP, k):
            del cleanup[k]
    return {"inputs": {k: v["sha256"] for k, v in inputs.items() if k != "shapes"}, "cleanup": cleanup, "neutral_frame": j.neutral_frame_of(unit.take),
            "target": target, "gains": j.gains, "version": __version__}


#: The clean-up settings added after jobs had keys; :func:`_common` hashes them only where not the defaults.
_LATER_CLEANUP = ("spike_frames", "max_gap_frames", "fill", "order")
_DEFAULT_CLEANUP = CleanupSpec()


def _solves(unit: Unit) -> bool:
    """Whether the unit solves its take onto its target's shapes: the target has ``shapes`` and
    the job asks for the curves or the blend-shape USD (docs/jobs.md)."""
    return unit.target.shapes is not None and bool(unit.path("curves") or unit.path("shapes_usd"))


def _solve_settings(unit: Unit, inputs: dict) -> dict | None:
    """What the solve's outputs depend on beyond the retargeted take (:func:`_common`): the
    shapes file's content and the solve options (every one, so restating a default changes nothing)."""
    if not _solves(unit):
        return None
    sha = inputs["shapes"]["sha256"] if "shapes" in inputs else None
    opts = {k: v for k, v in unit.target.solve if k != "calibrate_frames"}  # the table: this take's entry alone
    cal = unit.target.calibrate_frame_of(unit.take)
    if cal is not None:  # only then: jobs without a calibration keep their keys
        opts["calibrate_frame"] = cal
    return {"shapes": sha, "options": opts}


def _frames_settings(frames) -> dict | None:
    """``[output.frames]`` as its keys hash it: the lights' values, not the file they came from,
    and no lights at all when they are the defaults (jobs without lights keep their keys)."""
    if frames is None:
        return None
    d = asdict(frames)
    del d["lights_file"]
    if not d["frames"]["rest"]:  # a plain range hashes as it did before frame lists existed
        del d["frames"]["rest"]
    if frames.lights == DEFAULT_LIGHTS:
        del d["lights"]
    if frames.burn_in is None:  # likewise for jobs without a burn-in
        del d["burn_in"]
    if frames.burn_in_font is None:  # and without a font of their own; a font enters by its content
        del d["burn_in_font"]
    else:
        d["burn_in_font"] = sha256_file(frames.burn_in_font)
    return d


def unit_keys(unit: Unit, inputs: dict) -> dict[str, str]:
    """The key of each output kind: a hash of the inputs and of the settings it depends on.

    Frames do not depend on the frame range (a longer range renders only the new frames);
    the movie and the contact sheet do.
    """
    j = unit.job
    c = _common(unit, inputs)
    frames = _frames_settings(j.frames)
    fr = None if frames is None else {k: v for k, v in frames.items() if k not in ("frames", "path")}
    keys = {
        "common": canonical_hash(c),
        "rig": canonical_hash([c, "rig"]),
        "take": canonical_hash([c, "take", j.take_out]),
        "usd": canonical_hash([c, "usd", _usd_settings(j.usd), *_jaw_pivot_part(unit, j.usd is not None and j.usd.jaw is not None)]),
        "frame": canonical_hash([c, "frame", fr]),
        "movie": canonical_hash([c, "movie", frames]),
        "plot": canonical_hash([c, "plot", frames]),
    }
    solve = _solve_settings(unit, inputs)
    if solve is not None:  # only then: jobs without a solve keep their keys
        keys["curves"] = canonical_hash([c, "curves", solve])
        jw = unit.job.shapes_usd_jaw  # only when given: jobs without it keep their keys
        su = unit.job.shapes_usd_stage_units  # likewise only when not mm
        keys["shapes_usd"] = canonical_hash([c, "shapes_usd", solve, unit.path("shapes_usd"), *([{"jaw": jw}] if jw is not None else []),
                                             *([{"stage_units": su}] if su != "mm" else []), *_jaw_pivot_part(unit, jw is not None)])
    if j.blender_script_of("usd"):  # only then: the USD's own key is the same either way
        keys["blender_script"] = canonical_hash([c, "blender_script", unit.path("usd")])
    if solve is not None and j.blender_script_of("shapes_usd") and unit.path("shapes_usd"):  # likewise
        keys["shapes_blender_script"] = canonical_hash([c, "shapes_blender_script", unit.path("shapes_usd")])
    return keys


def _jaw_pivot_part(unit: Unit, has_jaw: bool) -> list:
    """The target's ``jaw_pivot`` for the key of a USD output with a jaw joint: only then, and only
    when given (jobs without one keep their keys)."""
    return [{"jaw_pivot": list(unit.target.jaw_pivot)}] if has_jaw and unit.target.jaw_pivot is not None else []


def _usd_settings(usd) -> dict | None:
    """The USD's own settings (the Blender script beside it is not one: turning it on or off
    leaves the USD as it is)."""
    # nor is a jaw joint not asked for, nor mm, the default units: jobs without them keep their keys
    return None if usd is None else {k: v for k, v in asdict(usd).items() if k != "blender_script"
                                     and not (k == "jaw" and v is None) and not (k == "stage_units" and v == "mm")}


def plan_key(unit: Unit, inputs: dict) -> str:
    """A hash of everything the unit's outputs depend on (inputs, settings, paths, version)."""
    parts = [_common(unit, inputs), unit.paths, _frames_settings(unit.job.frames), _usd_settings(unit.job.usd),
             unit.job.take_out, unit.job.report]
    solve = _solve_settings(unit, inputs)
    if solve is not None:  # likewise: a job without a solve keeps its plan key
        parts.append(solve)
    if unit.job.strict:  # a unit done without it is checked once more (its outputs are kept)
        parts.append("strict")
    if unit.job.blender_script_of("usd"):  # likewise: only the script is then written
        parts.append("blender_script")
    if unit.job.blender_script_of("shapes_usd") and unit.path("shapes_usd"):
        parts.append("shapes_blender_script")
    if unit.job.shapes_usd_jaw is not None and unit.path("shapes_usd"):  # likewise
        parts.append({"shapes_usd_jaw": unit.job.shapes_usd_jaw})
    if unit.job.shapes_usd_stage_units != "mm" and unit.path("shapes_usd"):  # likewise
        parts.append({"shapes_usd_stage_units": unit.job.shapes_usd_stage_units})
    if unit.target.jaw_pivot is not None:  # likewise (a jaw output is then asked for: the spec checks)
        parts.append({"jaw_pivot": list(unit.target.jaw_pivot)})
    return canonical_hash(parts)


def up_to_date(unit: Unit) -> bool:
    """True when the unit's manifest says it is complete for the current inputs and settings
    and every output it lists is intact (size and sha256): then nothing needs doing."""
    root = unit.job.output
    man = read_manifest(root / unit.name / "manifest.json")
    if not man or not man.get("complete"):
        return False
    if man.get("plan_key") != plan_key(unit, unit_inputs(unit)):
        return False
    return all(is_fresh(root, rel, e, e.get("key")) for rel, e in man["outputs"].items())


# ---------------------------------------------------------------------------- helpers
def _stats(a: np.ndarray) -> dict:
    ok = a[np.isfinite(a)]
    if not ok.size:
        return {"median": None, "p95": None, "max": None}
    return {"median": round(float(np.median(ok)), 4), "p95": round(float(np.percentile(ok, 95)), 4),
            "max": round(float(ok.max()), 4)}


def _json_safe(o):
    if isinstance(o, dict):
        return {str(k): _json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_json_safe(v) for v in o]
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return round(f, 6) if np.isfinite(f) else None
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    return o


# ---------------------------------------------------------------------------- the unit
@dataclass(frozen=True, slots=True)
class CleanedTake:
    """A take after a job's clean-up (:func:`clean_take`): ``gappy`` after the swaps and spikes
    (the gaps the fill saw), ``filled`` after the gap fill, ``take`` after the low-pass and
    resampling (what the unit retargets); ``gaps`` the fill's report, ``lines`` every step's report
    lines, ``swaps_left`` the label swaps found and left as they are (without ``swaps``)."""

    gappy: Take
    filled: Take
    take: Take
    gaps: GapReport
    lines: tuple[str, ...]
    swaps_left: tuple[Swap, ...] = ()


def clean_take(take: Take, layout: MarkerLayout, cleanup: CleanupSpec) -> CleanedTake:
    """A job's ``[cleanup]`` of one take (METHOD.md §10): the steps of ``mimika clean`` without
    ``--stabilize`` (the retarget stabilises), with the same engine functions and options."""
    lines: list[str] = []
    left: tuple[Swap, ...] = ()
    if cleanup.swaps:
        take, swap_report = fix_swaps_report(take, tolerance=cleanup.swap_tolerance)
        lines += swap_report.lines()
    else:
        left = find_swaps(take)
    if cleanup.despike:  # the spikes become gaps, for the gap fill
        take, spike_report = remove_spikes_report(take, threshold=cleanup.spike_threshold, max_frames=cleanup.spike_frames)
        lines += spike_report.lines()
    filled, gap_report = fill_gaps_report(take, layout, max_gap=cleanup.max_gap, max_gap_frames=cleanup.max_gap_frames,
                                          method=cleanup.fill)
    out = filled
    lines += gap_report.lines()
    if cleanup.lowpass is not None:
        out, rep = lowpass_report(out, cleanup.lowpass, order=cleanup.order)
        lines += rep.lines()
    if cleanup.rate is not None and cleanup.rate != out.rate:
        out, rep = resample_report(out, cleanup.rate, lowpassed_hz=cleanup.lowpass)
        lines += rep.lines()
    return CleanedTake(take, filled, out, gap_report, tuple(lines), left)


def run_unit(unit: Unit, *, force: bool = False, progress: Callable[[str, int], None] | None = None) -> UnitResult:
    """Do (or redo what is stale of) one unit; exceptions propagate (the runner reports them).

    Parameters
    ----------
    unit : Unit
    force : bool
        Ignore the manifest: redo every output.
    progress : callable(kind, n), optional
        Called with ``("total", n)`` once the number of steps is known, then ``("step", 1)``
        per finished output or frame.

    Returns
    -------
    UnitResult
    """
    t0 = time.perf_counter()
    tick = progress or (lambda kind, n: None)
    job, root = unit.job, unit.job.output
    inputs = unit_inputs(unit)
    keys = unit_keys(unit, inputs)
    man = Manifest(root, unit.name, inputs, plan_key(unit, inputs))
    if force:
        man.old = {"outputs": {}}
    notes: list[str] = []
    written: list[str] = []
    kept: list[str] = []
    planned: set[str] = set()

    def need(rel: str, key: str) -> bool:
        planned.add(rel)
        if man.fresh(rel, key):
            kept.append(rel)
            return False
        return True

    def done(rel: str, kind: str, key: str) -> None:
        man.add(rel, kind, key)
        written.append(rel)
        tick("step", 1)

    # ---- inputs and clean-up (METHOD.md §10)
    layout = read_layout(job.layout)
    source = read_take(unit.take)
    if job.strict:
        try:
            layout.check_take(source.labels)
        except MimikaError as exc:
            raise JobError(f"job.strict: {exc}") from None
    extras = read_c3d_extras(unit.take) if Path(unit.take).suffix.lower() == ".c3d" else None
    cleaned = clean_take(source, layout, job.cleanup)
    raw, filled, take, gap_report, clean_lines = cleaned.gappy, cleaned.filled, cleaned.take, cleaned.gaps, list(cleaned.lines)
    if cleaned.swaps_left:  # said, not mended: mending changes which marker a sample is
        notes.append(f"the take has label swaps, left as they are: {describe_swaps(cleaned.swaps_left)}; set cleanup.swaps = "
                     "true to mend them (docs/cleanup.md, Label swaps)")
    if job.neutral_take is None:
        ref, ref_raw, ref_gaps, ref_name = take, raw, gap_report, unit.take.name
    else:  # every take's neutral is this take's frame, cleaned as the takes are
        ncleaned = clean_take(read_take(job.neutral_take), layout, job.cleanup)
        ref, ref_raw, ref_gaps, ref_name = ncleaned.take, ncleaned.gappy, ncleaned.gaps, f"the neutral take {job.neutral_take.name}"
    neutral = job.neutral_frame_of(unit.take)
    if neutral is None:
        nf = 0
    else:
        nf = neutral - ref.first_frame
        last = ref.first_frame + ref.n_frames - 1
        if not 0 <= nf < ref.n_frames:
            raise JobError(f"{job.neutral_key(unit.take)}: expected a frame number of {ref_name} in {ref.first_frame}:{last}, "
                           f"got {neutral}")
    # the neutral frame's source frame (the take may be resampled): markers filled there shape the rig
    guessed = ref_gaps.filled_at(ref_raw.first_frame + int(round(nf / ref.rate * ref_raw.rate)))
    if guessed:
        notes.append(f"neutral frame {ref.first_frame + nf}{'' if job.neutral_take is None else ' of ' + ref_name} has gap-filled "
                     f"markers {list(guessed)}: the rig is built from their filled positions (set {job.neutral_key(unit.take)} "
                     "to a frame where every marker was seen)")

    # ---- target and fiducials (METHOD.md §3)
    tgt = unit.target
    mesh = read_mesh(tgt.mesh, units=tgt.units, scale=tgt.scale, preprocess=tgt.preprocess)
    fid_notes: list[str] = []
    if tgt.fiducials is not None:
        fid = read_fiducials(tgt.fiducials, mesh)
    else:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MimikaWarning)
            fid = find_fiducials(mesh, template=load_fiducial_template())
        fid_notes = [str(w.message) for w in caught if issubclass(w.category, MimikaWarning)]
    notes += [f"fiducials: {s}" for s in fid_notes]

    # ---- retarget and rig (METHOD.md §9, §5-8)
    with warnings.catch_warnings(record=True) as caught:  # a unit's warnings are its notes, not Python's lines
        warnings.simplefilter("always", MimikaWarning)
        res = retarget(take, layout, mesh, target_fiducials=fid, neutral_frame=nf, gains=dict(job.gains) or None,
                       rig_params=dict(tgt.rig) or None, neutral_take=None if job.neutral_take is None else ref)
    stab = res.stabilization  # the residual plot's: the retarget's own stabilisation
    for w in caught:
        if issubclass(w.category, MimikaWarning):
            notes.append(f"retarget: {w.message}")
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    rig = res.rig
    if tgt.train_shapes is not None:  # fitted to the scan's example shapes (docs/rig.md)
        rig = train_rig(rig, read_shapes(tgt.train_shapes), ridge=tgt.train_ridge, nonnegative=tgt.train_nonnegative)
        notes.append(f"rig {training_summary(rig)} on them")
    head_space = job.cleanup.stabilize
    out_pos = res.take.positions if head_space else res.world_positions()
    out_take = res.take.replace(positions=out_pos)
    H = None if head_space else res.head_transforms
    labels = list(res.take.labels)
    order = rig.order_of(res.take.labels)
    # (F, m, 3) head space, rig order; markers still missing after gap filling get their
    # marker-mesh neighbours' displacement for Eq. 8 (METHOD.md §10), never zero
    pos_rig, miss = fill_missing_displacements(rig, res.take.positions[:, order])
    if miss.n_unfilled:
        bad = np.flatnonzero(miss.unfilled.any(axis=1))
        limit = "max_gap" if job.cleanup.max_gap_frames is None else "max_gap_frames"
        if stab is not None and stab.failed[bad].all():  # the markers were seen; the head pose was not
            raise JobError(f"{unit.name}: {len(bad)} frames have no head pose (first: file frame "
                           f"{res.take.first_frame + int(bad[0])}): fewer than 3 of the rigid markers "
                           f"{list(layout.rigid)} seen there after gap filling; raise cleanup.{limit} to fill "
                           "their gaps, or add a rigid marker to the layout")
        raise JobError(f"{unit.name}: {len(bad)} frames have no visible marker after gap filling "
                       f"(first: file frame {res.take.first_frame + int(bad[0])}); raise cleanup.{limit} or trim the take")
    # [output.usd] jaw and [output.shapes_usd] jaw: on the exported (head-space, gap-filled) frames
    pivot = unit.target.jaw_pivot
    jaw = _unit_jaw(job.usd.jaw if job.usd is not None and unit.path("usd") else None, layout, rig, pos_rig, "usd", notes, pivot)
    jaw_shapes = _unit_jaw(job.shapes_usd_jaw if unit.path("shapes_usd") else None, layout, rig, pos_rig, "shapes_usd", notes,
                           pivot)
    if miss.n_filled:
        notes.append(f"eq8: {miss.n_filled} samples still missing after gap filling took their marker-mesh "
                     "neighbours' displacement (METHOD.md §10)")

    # ---- the solve onto the target's blendshapes (docs/solve.md): the head-space retargeted take,
    # as the take output holds it (markers still missing drop out of their frame's fit: nothing filled)
    shapes = curves = None
    if _solves(unit):
        shapes = read_shapes(tgt.shapes)
        opts = {k: v for k, v in tgt.solve if k not in ("calibrate_frame", "calibrate_frames")}
        opts["neutral"] = tgt.calibrate_frame_of(unit.take)  # None: the rig's rest markers
        for k in ("marker_weights", "shape_bounds", "shape_ridge"):  # kept as (pattern, value) pairs in the spec, in their order
            if k in opts:
                opts[k] = dict(opts[k])
        if "exclusive" in opts:
            opts["exclusive"] = [list(g) for g in opts["exclusive"]]
        curves = solve_shapes(rig, shapes, res.take, **opts)

    # ---- what to do
    frames: list[int] = []
    frame_paths: list[tuple[int, str, str | None]] = []
    fr_spec = job.frames
    if fr_spec is not None:
        first, lastf = res.take.first_frame, res.take.first_frame + res.take.n_frames - 1
        frames = fr_spec.frames.clip(first, lastf)
        if not frames:
            raise JobError(f"output.frames.frames: expected a range that meets the take's frames {first}:{lastf}, "
                           f"got {fr_spec.frames}")
        pattern = unit.path("frames")
        for f in frames:
            png = _frame_path(pattern, f)
            frame_paths.append((f, png if "png" in fr_spec.formats else None,
                                png[:-4] + ".exr" if "exr" in fr_spec.formats else None))
    todo_frames = []
    for f, png, exr in frame_paths:
        stale = [p for p in (png, exr) if p is not None and need(p, keys["frame"])]
        if stale:
            todo_frames.append((f, png if png in stale else None, exr if exr in stale else None))
    simple = [(k, unit.path(k)) for k in ("rig", "take", "usd", "curves", "shapes_usd") if unit.path(k)]
    todo_simple = [(k, p) for k, p in simple if need(p, keys[k])]
    for kind in ("usd", "shapes_usd"):
        usd_rel = unit.path(kind)
        if usd_rel and not usd_rel.endswith(".usdz") and "mimika_texture" in mesh.metadata and "mimika_uv" in mesh.metadata:
            # write_skel and write_blendshapes write the texture beside a .usda/.usdc: part of that output
            tex_rel = texture_beside(usd_rel)
            if need(tex_rel, keys[kind]) and (kind, usd_rel) not in todo_simple:
                todo_simple.append((kind, usd_rel))
    scripts = [(script_beside(unit.path(kind)), unit.path(kind), key) for kind, key in
               (("usd", "blender_script"), ("shapes_usd", "shapes_blender_script")) if key in keys]
    todo_scripts = [sc for sc in scripts if need(sc[0], sc[2])]  # alone: from the take's rate and frames
    movie = unit.path("movie")
    if movie and ffmpeg_path() is None:
        notes.append(f"movie: {FFMPEG_MISSING}")
        movie = None
    if movie and (fr_spec.frames.step != 1 or fr_spec.frames.rest):
        notes.append("movie: an MP4 preview needs consecutive frames (one range, frame step 1); no preview movie written")
        movie = None
    todo_movie = bool(movie) and (need(movie, keys["movie"]) or bool(todo_frames))
    rdir = f"{unit.name}/{REPORT_DIR}"
    has_png = fr_spec is not None and "png" in fr_spec.formats
    plot_names = [n for n in PLOTS if job.report and (n != "contact_sheet.png" or has_png)]
    fid_json = f"{unit.name}/fiducials.json"
    todo_fid = need(fid_json, keys["common"])
    todo_plots = [n for n in plot_names if need(f"{rdir}/{n}", keys["plot"] if n == "contact_sheet.png" else keys["common"])]
    if todo_frames and "contact_sheet.png" in plot_names and "contact_sheet.png" not in todo_plots:
        todo_plots.append("contact_sheet.png")
    removed = man.drop_unplanned(planned | ({movie} if movie else set()))
    tick("total", len(todo_frames) + len(todo_simple) + int(todo_movie) + int(todo_fid) + len(todo_plots) + len(todo_scripts))

    # ---- outputs that need no GL
    for kind, rel in todo_simple:
        p = root / rel
        if kind == "rig":
            rig.save(p)
        elif kind == "take":
            write_take(out_take, p, extras=extras)
        elif kind == "curves":
            write_curves(curves, p)
        else:
            if kind == "usd":
                rep = write_skel(p, rig, pos_rig, labels=rig.labels, rate=res.take.rate, start_frame=res.take.first_frame,
                                 head_transforms=H, max_influences=job.usd.max_influences,
                                 point_cache=job.usd.point_cache, mesh=mesh, jaw=jaw, stage_units=job.usd.stage_units)
            else:  # the blend shapes animated by the curves, the head motion on its joint as for [output.usd]
                rep = write_blendshapes(p, shapes, rig.faces, curves, head_transforms=H, mesh=mesh, rig=rig, jaw=jaw_shapes,
                                        stage_units=job.shapes_usd_stage_units)
            if rep.texture is not None:
                trel = Path(rep.texture).resolve().relative_to(root.resolve()).as_posix()
                planned.add(trel)
                man.add(trel, "texture", keys[kind], save=False)
                written.append(trel)  # rewritten with the USD: counted as written
        done(rel, kind, keys[kind])
    for script_rel, usd_rel, key in todo_scripts:  # the USD's rate and time codes: the take's (both USD writers)
        write_blender_script(root / script_rel, root / usd_rel, rate=res.take.rate, start=res.take.first_frame,
                             end=res.take.first_frame + res.take.n_frames - 1)
        done(script_rel, "blender_script", keys[key])
    if todo_fid:
        write_fiducials(root / fid_json, fid, source=str(tgt.mesh))
        done(fid_json, "fiducials", keys["common"])

    # ---- frames (METHOD.md §11), one GL context for the unit
    renderer = None
    needs_gl = bool(todo_frames) or "weights.png" in todo_plots
    if needs_gl:
        w, h = fr_spec.size if fr_spec else (480, 480)
        renderer = Renderer(rig, width=w, height=h, mesh=mesh if (fr_spec is None or fr_spec.texture) else None,
                            camera=_camera(fr_spec, rig),
                            samples=fr_spec.samples if fr_spec else 4, overlays=fr_spec.overlay if fr_spec else (),
                            marker_groups=layout.groups, lights=fr_spec.lights if fr_spec else None)
    burn = None if fr_spec is None or fr_spec.burn_in is None else BurnIn(fr_spec.burn_in, font=fr_spec.burn_in_font)
    try:
        for f, png, exr in todo_frames:  # one draw per frame; each frame's geometry is vectorised
            i = f - res.take.first_frame
            T = None if H is None else H[i]
            if png is not None:
                img = renderer.render(pos_rig[i], head_transform=T)
                if burn is not None:
                    img = burn.draw(img, burn.text(Path(unit.take).stem, f, i / res.take.rate, res.take.rate))
                write_png(root / png, img)
                man.add(png, "frame", keys["frame"], save=exr is None)
                written.append(png)
            if exr is not None:
                d = renderer.render_float(pos_rig[i], head_transform=T)
                write_exr(root / exr, d["RGBA"], z=d["Z"], normals=d["N"])
                man.add(exr, "frame", keys["frame"])
                written.append(exr)
            tick("step", 1)
        weight_img = None
        if "weights.png" in todo_plots:
            wm = Renderer(rig, width=480, height=480, weight_map=True, ctx=renderer.ctx, samples=4)
            try:
                weight_img = wm.render()
            finally:
                wm.release()
    finally:
        if renderer is not None:
            renderer.release()
    if todo_movie:
        write_mp4((root / unit.path("frames")).as_posix(), root / movie, rate=res.take.rate, start=frames[0], step=1,
                  n_frames=len(frames))
        done(movie, "movie", keys["movie"])

    # ---- report plots
    first = take.first_frame
    for name in todo_plots:
        p = root / rdir / name
        if name == "gaps.png":
            plots.plot_gaps(p, list(raw.labels), raw.missing, filled.missing, first_frame=raw.first_frame, rate=raw.rate)
        elif name == "stabilization.png":
            plots.plot_stabilization(p, stab.residual, first_frame=first, rate=take.rate)
        elif name == "trajectories.png":
            plots.plot_trajectories(p, labels, res.take.positions, first_frame=first, rate=take.rate,
                                    title=f"{unit.take.stem} retargeted onto {tgt.name}: displacement from the first frame "
                                          "(head space), the most moving markers")
        elif name == "fiducials.png":
            write_preview(p, mesh.vertices, mesh.faces, fid, size=600)
        elif name == "weights.png":
            plots.plot_image(p, weight_img, title=f"{tgt.name}: dominant marker per vertex (grey: static"
                             + (", toward teal: the neck blend's body)" if rig.has_neck else ")"))
        elif name == "contact_sheet.png":
            pick = _spread(frame_paths, _CONTACT_MAX)
            imgs = [_frame_image(root, png, exr) for _, png, exr in pick]
            plots.plot_contact_sheet(p, imgs, [f"frame {f}" for f, _, _ in pick], title=f"{unit.take.stem} on {tgt.name}")
        done(f"{rdir}/{name}", "plot", keys["plot"] if name == "contact_sheet.png" else keys["common"])

    man.data["outputs"] = {k: v for k, v in man.data["outputs"].items() if k in planned or k == movie}
    summary = {
        "take": str(unit.take), "target": tgt.name, "mesh": str(tgt.mesh),
        "markers": len(labels), "frames": int(res.take.n_frames), "rate": float(res.take.rate),
        "first_frame": int(res.take.first_frame), "rendered_frames": frames,
        "cleanup": clean_lines + stab.lines() + _extras_lines(extras, unit.path("take"), out_take),
        "gaps": {"filled": len(gap_report.filled), "filled_samples": gap_report.n_filled_samples,
                 "unfilled": len(gap_report.unfilled), "unfilled_samples": gap_report.n_unfilled_samples,
                 "missing_before": int(raw.missing.sum()), "missing_after": int(filled.missing.sum())},
        "stabilization_mm": _stats(stab.residual),
        "fiducials": {n: [round(float(x), 3) for x in fid[n]] for n in fid.names},
        "fiducials_source": "given: " + str(tgt.fiducials) if tgt.fiducials else "found automatically (METHOD.md §3)",
        "retarget": _json_safe(res.report),
        "rig": _json_safe({k: rig.provenance.get(k) for k in ("counts",)}),
        "folds": _fold_summary(turned_faces(rig, pos_rig, frame_numbers=res.take.frames)),
        **({} if fr_spec is None else {"lights": lights_record(fr_spec.lights)}),  # the frames' key, fill, rim
        **({} if not (job.curves or job.shapes_usd) else {"solve": _solve_summary(unit, curves)}),
        **({} if jaw is None else {"jaw": jaw_text(jaw)}),
        **({} if jaw_shapes is None else {"shapes_jaw": jaw_text(jaw_shapes)}),
        "head_space": head_space,
        "notes": notes,
    }
    man.finish(_json_safe(summary))
    return UnitResult(unit.name, True, "", tuple(written), tuple(kept), tuple(removed), tuple(notes),
                      time.perf_counter() - t0)


def _unit_jaw(spec, layout, rig, positions, kind: str, notes: list, pivot=None):
    """The jaw motion of a USD output's ``jaw`` key (``UsdSpec.jaw``) on ``positions``, or None:
    fitted to the markers of the rig among the key's (a take without some has a rig without them,
    with ``strict = false``), with a note when some or too many are missing; about the target's
    ``jaw_pivot`` where it gives one."""
    if spec is None:
        return None
    want = jaw_markers(spec, layout)
    have = tuple(x for x in want if x in rig.labels)
    if len(have) < 3:
        notes.append(f"{kind}: no jaw joint: the take has {len(have)} of its markers ({', '.join(want)}), and a fit needs 3")
        return None
    if len(have) < len(want):
        notes.append(f"{kind}: the jaw joint is fitted to {len(have)} of its {len(want)} markers (the take lacks "
                     f"{', '.join(x for x in want if x not in have)})")
    return fit_jaw(rig, positions, have, pivot=pivot)


def _solve_summary(unit: Unit, curves) -> dict:
    """The report's line on the solve (as ``mimika solve`` prints it), or why the unit has none."""
    if curves is None:
        return {"skipped": f"target {unit.target.name} has no shapes"}
    st = curves.stats()
    rounded = lambda k, nd: None if st[k] is None else round(st[k], nd)  # noqa: E731
    p = curves.parameters
    return {
        "shapes_file": Path(unit.target.shapes).name, "shapes": len(curves.names), "frames": curves.n_frames,
        "solved_frames": st["solved_frames"],
        "residual_rms_mm": rounded("residual_rms_mm", 4), "worst_mm": rounded("worst_mm", 4),
        "worst_frame": st["worst_frame"], "active_per_frame": rounded("active_per_frame", 2),
        "ridge": p["ridge"], "smooth": p["smooth"], "sparsity": p["sparsity"],
        "bounds": f"{p['lower']:g}:{p['upper']:g}", "excluded": len(p.get("exclude", ())),
        "reweighted": len(p.get("marker_weights", {})), "own_bounds": len(p.get("shape_bounds", {})),
        **({"own_ridge": len(p["shape_ridge"])} if p.get("shape_ridge") else {}),
        **({"exclusive": len(p["exclusive"]), "exclusive_held": curves.solver["exclusive_held"]} if p.get("exclusive") else {}),
        **({"calibration": dict(p["calibration"])} if p.get("calibration") else {}),
    }


def _frame_path(pattern: str, frame: int) -> str:
    """``pattern`` with its run of ``#`` replaced by the zero-padded ``frame``."""
    m = re.search(r"#+", pattern)
    return pattern[: m.start()] + f"{frame:0{len(m.group(0))}d}" + pattern[m.end():]


def _camera(spec, rig):
    """The job's camera, else a front view framed on the face's markers (not the whole scan)."""
    if spec is not None and spec.camera:
        return parse_camera(spec.camera)
    w, h = spec.size if spec is not None else (480, 480)
    lo, hi = rig.rest_markers.min(axis=0), rig.rest_markers.max(axis=0)
    return frame_bounds(lo, hi, aspect=w / h, margin=1.25)


def _spread(items: list, k: int) -> list:
    if len(items) <= k:
        return list(items)
    idx = np.unique(np.linspace(0, len(items) - 1, k).round().astype(int))
    return [items[i] for i in idx]


def _frame_image(root: Path, png: str | None, exr: str | None) -> np.ndarray:
    if png is not None:
        return read_png(root / png)
    raise JobError("a contact sheet needs PNG frames")


def _extras_lines(extras, take_out, take) -> list[str]:
    """The source C3D's analogs and events as the unit's C3D take output carries them (none for a CSV)."""
    if extras is None or not take_out or Path(take_out).suffix.lower() != ".c3d":
        return []
    return extras.lines(take)


def _fold_summary(folds) -> dict:
    """The job report's numbers of :func:`mimika.engine.turned_faces` (docs/rig.md, Known limits)."""
    frame, mm2 = folds.worst
    judged = folds.area[~np.isnan(folds.area)]
    return {"worst_frame": frame, "worst_mm2": round(mm2, 1) if judged.size or not folds.area.size else None,
            "threshold_mm2": FOLD_REPORT_MM2, "frames_over": folds.frames_over(FOLD_REPORT_MM2),
            "frames": int(len(folds.area)), "not_judged": folds.not_judged,
            "median_mm2": round(float(np.median(judged)), 2) if judged.size else (0.0 if not folds.area.size else None)}
