"""Retargeting a take onto a new actor's scan (METHOD.md §9, paper §1 and §3.1).

1. Source neutral: the head-stabilised markers of a neutral frame (METHOD §10).
2. Source fiducials: the markers that the layout puts on fiducials (or given points).
3. Target fiducials: found on the target scan (§3) or given.
4. Warp: a thin-plate spline (degree-1 polynomial part) mapping the source fiducials exactly
   onto the target fiducials, applied to every source marker, then snapped onto the target
   surface by Eq. 2 along the surface normal (§4).
5. Motion: each frame's displacement ``d = m_f - m_0`` (head space) is carried to the target
   through the warp's Jacobian at the marker, ``d' = J(m_0) d``, then scaled by per-group gains.
6. The target rig is built on the target scan from the placed markers (§5-8); Eq. 8 runs on
   ``placed + d'``. The marker triangulation is made on the SOURCE neutral (the face the
   markers were stuck on, where their neighbourhoods are known) and carried to the target by
   label: the warp can fold a far cheek marker's triangles on the target, but not their
   topology. The head motion is carried over as ``S T_f S^-1`` with ``S`` the best
   similarity from source to target fiducials, so the target's head turns about its own head.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from mimika.engine._checks import case_hint, check_magnitude, check_positive, check_whole, freeze_arrays
from mimika.engine._readonly import read_only
from mimika.engine.build import build_rig
from mimika.engine.cleanup import StabilizeReport, runs
from mimika.engine.fiducials import find_fiducials
from mimika.engine.placement import Placement, place_markers
from mimika.engine.records import Fiducials, MarkerLayout, Take
from mimika.engine.rig import Rig
from mimika.engine.stabilize import stabilize_report
from mimika.engine.surface import closest_points
from mimika.engine.triangulate import triangles_from_layout, triangulate_markers
from mimika.engine.warp import FiducialWarp
from mimika.errors import MimikaWarning, RetargetError

__all__ = ["Retarget", "retarget", "stabilization_failed_text", "group_gains", "check_gain", "MAX_GAIN", "source_fiducials_from_take", "PLACEMENT_RELATIVE"]

#: Eq. 2 placement also accepts the normal line's hit within this many times the marker's
#: closest-surface distance (see :func:`mimika.engine.place_markers`).
PLACEMENT_RELATIVE = 1.5
#: A take whose neutral markers span less or more than this (mm, largest bounding-box side) is
#: warned about: in the wrong units (the 41 AnimFace markers span about 190 mm; cm read as mm
#: would be a tenth, mm read as cm ten times).
MIN_TAKE_SPAN_MM = 30.0
MAX_TAKE_SPAN_MM = 600.0
#: The keywords ``rig_params`` may hold: :func:`build_rig`'s, read from its signature.
_RIG_KEYWORDS = frozenset(p.name for p in inspect.signature(build_rig).parameters.values() if p.kind is p.KEYWORD_ONLY)


def stabilization_failed_text(stab: StabilizeReport, rigid) -> str:
    """One line for a stabilisation that left frames without a head pose (``stab.failed``): how
    many, which file frames (the first runs), why and what to do."""
    _, start, stop = runs(stab.failed)
    shown = ", ".join(f"{stab.first_frame + a}" if b - a == 1 else f"{stab.first_frame + a}-{stab.first_frame + b - 1}"
                      for a, b in zip(start[:3], stop[:3])) + (", ..." if len(start) > 3 else "")
    return (f"head stabilisation failed in {int(stab.failed.sum())} of {len(stab.failed)} frames (file frames {shown}): "
            f"fewer than 3 of the rigid markers {list(rigid)} seen there (or those seen on one line), "
            "so those frames have no head pose and every marker in them is missing (NaN); fill the rigid markers' "
            "gaps (a longer max gap) or add a rigid marker to the layout")


@dataclass(frozen=True, eq=False)
class Retarget:
    """The result of :func:`retarget`.

    Attributes
    ----------
    take : Take
        The retargeted markers on the target face, in the target's head space (mm), the
        source's frames and rate; labels are the layout markers present in the take.
    rig : Rig or None
        The target rig built on the target scan from the placed markers (None when not asked).
    head_transforms : (F, 4, 4) float64
        Head motion in the target's space: target head space -> target capture space.
    source : Take
        The stabilised source take (head space), restricted to the retargeted labels.
    source_fiducials, target_fiducials : Fiducials
        The fiducials the warp was fitted on (same names, same order).
    warp : FiducialWarp
    placement : Placement
        Where the warped neutral markers landed on the target (Eq. 2).
    jacobians : (m, 3, 3) float64
        The warp's Jacobian at each source neutral marker.
    gains : (m,) float64
        The per-marker gain applied to ``d'``.
    report : mapping
        JSON-serialisable summary for people: counts, distances, scale, residuals. Read-only,
        nested tables and lists too, as ``Rig.provenance``.
    stabilization : StabilizeReport or None
        The source's head stabilisation (per-frame residual of the rigid fit), None with
        ``stabilized``.
    """

    take: Take
    rig: Rig | None
    head_transforms: np.ndarray
    source: Take
    source_fiducials: Fiducials
    target_fiducials: Fiducials
    warp: FiducialWarp
    placement: Placement
    jacobians: np.ndarray
    gains: np.ndarray
    report: Mapping[str, object] = field(default_factory=dict)
    stabilization: StabilizeReport | None = None

    def __post_init__(self) -> None:
        freeze_arrays(self, "head_transforms", "jacobians", "gains")
        object.__setattr__(self, "report", read_only(dict(self.report)))

    def world_positions(self) -> np.ndarray:
        """(F, m, 3) retargeted markers with the head motion applied (target capture space)."""
        p = self.take.positions
        R = self.head_transforms[:, :3, :3]
        t = self.head_transforms[:, :3, 3]
        return np.matmul(p, R.transpose(0, 2, 1)) + t[:, None, :]


#: The largest gain taken on a group's retargeted motion: 100 turns a 1 mm twitch into 10 cm.
#: A gain of 1e300 wrote markers at 1e300 mm, infinite in the C3D's float32 (a take mimika
#: itself refuses to read), and 1e30 a take 1e31 mm across.
MAX_GAIN = 100.0


def check_gain(value, *, name: str = "gain", error: type[Exception] = RetargetError) -> float:
    """A group's gain: a finite number from 0 to ``MAX_GAIN``, as a float, or a one-line
    ``error`` naming it ``name``."""
    v = check_positive(value, name=name, error=error, zero=True)
    return check_magnitude(v, name=name, maximum=MAX_GAIN, error=error, why="a factor on the group's motion")


def group_gains(layout: MarkerLayout, labels, gains: Mapping[str, float] | None) -> np.ndarray:
    """(m,) per-marker gains: the product of the gains of the named groups a marker is in.

    Raises :class:`RetargetError` for a group the layout does not have or a gain that is not a
    finite number >= 0.
    """
    g = np.ones(len(labels))
    if not gains:
        return g
    for name, value in gains.items():
        if name not in layout.groups:
            raise RetargetError(f"gain for group {name!r}: the layout has groups {sorted(layout.groups)}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise RetargetError(f"gain for group {name!r} must be a number, got {value!r}") from None
        v = check_gain(v, name=f"gain for group {name!r}")
        members = set(layout.groups[name])
        g[[i for i, lab in enumerate(labels) if lab in members]] *= v
    return g


def source_fiducials_from_take(neutral: np.ndarray, labels, layout: MarkerLayout) -> Fiducials:
    """Fiducials of the source actor: the neutral positions of the layout's fiducial markers."""
    names, pts = [], []
    for lab, fid in layout.fiducials.items():
        if lab in labels:
            p = neutral[labels.index(lab)]
            if np.isfinite(p).all():
                names.append(fid)
                pts.append(p)
    if len(names) < 4:
        raise RetargetError(
            f"retargeting needs >= 4 fiducial markers visible in the neutral frame, got {len(names)} ({names})"
        )
    return Fiducials(tuple(names), np.array(pts))


def _vertex_normals_at(mesh, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    vn = np.asarray(mesh.vertex_normals, dtype=np.float64)  # (n, 3)
    tri = np.asarray(mesh.faces)[face]  # (q, 3)
    n = np.einsum("qk,qkj->qj", bary, vn[tri])  # barycentric blend of corner normals
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def retarget(
    take: Take,
    layout: MarkerLayout,
    target_mesh,
    *,
    target_fiducials: Fiducials | None = None,
    neutral_frame: int = 0,
    gains: Mapping[str, float] | None = None,
    source_fiducials: Fiducials | None = None,
    template=None,
    build: bool = True,
    rig_params: Mapping[str, object] | None = None,
    stabilized: bool = False,
    placement_tolerance: float | None = None,
    strict: bool = False,
    neutral_take: Take | None = None,
) -> Retarget:
    """Retarget ``take`` onto ``target_mesh`` through fiducials (METHOD.md §9).

    Parameters
    ----------
    take : Take
        The source capture (gaps already filled where wanted), capture space, mm.
    layout : MarkerLayout
        Fiducial markers, the ``rigid`` group for stabilisation, groups for gains.
    target_mesh : trimesh.Trimesh
        The target scan in mm, +Y up, face toward +Z (CONVENTIONS.md).
    target_fiducials : Fiducials, optional
        Given target fiducials; default: found by :func:`find_fiducials` (with ``template``).
    neutral_frame : int
        0-based index of the neutral sample (frame ``take.first_frame + neutral_frame``), of
        ``neutral_take`` when it is given.
    gains : mapping group -> float, optional
        Per-group gains on the retargeted displacements (product over a marker's groups).
    source_fiducials : Fiducials, optional
        The source actor's fiducials in the take's head space (e.g. from the source's own
        scan); default: the neutral positions of the layout's fiducial markers.
    build : bool
        Build the target rig (default True).
    rig_params : mapping, optional
        Keyword arguments for :func:`build_rig` (method, lam_fit, lam_affine, ...). Without
        ``triangles`` the layout's hand triangulation is used, else the automatic one made on
        the source neutral (see step 6 of the module docstring).
    stabilized : bool
        The take is already in head space: skip stabilisation (head transforms identity).
    placement_tolerance : float, optional
        Eq. 2 line-hit tolerance in mm; default 5 % of the source fiducials' RMS radius times the
        warp's similarity scale (the target fiducials' radius where the target is a similarity of
        the source; about 2 mm on an adult face): a warped marker further off the surface than that
        along its normal takes the closest surface point instead. Larger tolerances let the
        line reach the other lip or eyelid across a gap (measured on ICT: 7 mm errors at 25 %).
    neutral_take : Take, optional
        Another take of the same session (the same markers on the same face) whose neutral
        frame is this one's: its rigid markers there define head space, and its markers there
        build the warp, the placement and the rig. Every take retargeted with the same
        ``neutral_take`` and frame gets the same rig and one head space, so that their outputs
        share a rest pose (one rig per actor and session, not per take). It must have every
        marker of the take that the layout has, all seen in that frame; in capture space like
        ``take`` (or head space with ``stabilized``).
    strict : bool
        Refuse a take that lacks any of the layout's markers (:class:`LayoutError` naming them,
        and any take labels that differ from them only in case or spaces). Default False: the
        target rig is built without them, with a :class:`MimikaWarning`, as a marker that fell
        off in the session would need.

    Returns
    -------
    Retarget

    Notes
    -----
    Missing samples stay NaN: a NaN displacement gives a NaN retargeted marker.
    With identical source and target fiducials the warp is the identity (its degree-1 part is
    exact), so a take retargeted onto a mesh through its own neutral markers comes back
    unchanged; a uniformly scaled target scales the displacements uniformly.
    """
    if not isinstance(take, Take):
        raise RetargetError(f"take must be a Take (mimika.io.read_take), got {type(take).__name__}")
    if not isinstance(layout, MarkerLayout):
        raise RetargetError(f"layout must be a MarkerLayout (mimika.io.read_layout), got {type(layout).__name__}")
    if not (hasattr(target_mesh, "vertices") and hasattr(target_mesh, "faces")):
        raise RetargetError(f"target_mesh must be a trimesh.Trimesh (mimika.io.read_mesh), got {type(target_mesh).__name__}")
    if placement_tolerance is not None:
        check_positive(placement_tolerance, name="placement_tolerance (mm)", error=RetargetError, zero=True)
    if gains is not None and not isinstance(gains, Mapping):
        raise RetargetError(f"gains must map group names to numbers, got {type(gains).__name__}")
    if rig_params is not None:
        if not isinstance(rig_params, Mapping):
            raise RetargetError(f"rig_params must be a mapping of build_rig keywords, got {type(rig_params).__name__}")
        unknown = sorted(set(rig_params) - _RIG_KEYWORDS)
        if unknown:
            raise RetargetError(f"rig_params must be build_rig keywords {sorted(_RIG_KEYWORDS)}, got {unknown}")
    if neutral_take is not None and not isinstance(neutral_take, Take):
        raise RetargetError(f"neutral_take must be a Take (mimika.io.read_take), got {type(neutral_take).__name__}")
    ref_take = take if neutral_take is None else neutral_take
    check_whole(neutral_frame, name="neutral frame index", error=RetargetError)
    if not 0 <= int(neutral_frame) < ref_take.n_frames:
        raise RetargetError(f"neutral frame index must be in [0, {ref_take.n_frames}), got {neutral_frame}"
                            + (" (a row of the neutral take)" if neutral_take is not None else ""))
    nf = int(neutral_frame)
    labels = tuple(lab for lab in layout.labels if lab in take.labels)
    absent = [lab for lab in layout.labels if lab not in take.labels]
    extra = [lab for lab in take.labels if lab not in layout.labels]
    if absent and strict:
        layout.check_take(take.labels)
    if absent and len(labels) >= 3:
        warnings.warn(
            f"the take lacks {len(absent)} of the layout's {len(layout.labels)} markers, which the target rig will not "
            f"have: {', '.join(absent)}" + (f" (the take has labels the layout does not know: {', '.join(extra)})" if extra else "")
            + case_hint(absent, take.labels),
            MimikaWarning, stacklevel=2)
    if extra and not absent:  # (with absent ones, the warning above names them)
        warnings.warn(f"the take's markers that the layout does not name are left out of the rig and the retargeted "
                      f"take: {', '.join(extra)} (add them to the layout to keep them)", MimikaWarning, stacklevel=2)
    if len(labels) < 3:
        raise RetargetError(f"the take has {len(labels)} of the layout's markers; a rig needs >= 3")
    if neutral_take is not None:
        lacking = [lab for lab in labels if lab not in neutral_take.labels]
        if lacking:
            raise RetargetError(f"the neutral take must have every layout marker the take has, got it without "
                                f"{', '.join(lacking)}{case_hint(lacking, neutral_take.labels, 'the neutral take has')}")
    stab = None
    if stabilized:
        head = take
        T = np.broadcast_to(np.eye(4), (take.n_frames, 4, 4)).copy()
    elif neutral_take is not None:  # head space is the neutral take's at its neutral frame
        missing_rigid = [lab for lab in layout.rigid if lab not in neutral_take.labels]
        if missing_rigid:
            raise RetargetError(f"the neutral take lacks the rigid markers {missing_rigid}"
                                + case_hint(missing_rigid, neutral_take.labels, "the neutral take has"))
        head, T, stab = stabilize_report(take, layout, reference=neutral_take.select(layout.rigid)[nf])
    else:
        head, T, stab = stabilize_report(take, layout, neutral_frame=nf)
    if stab is not None and stab.failed.any():
        # every marker of such a frame is NaN and so is its head transform: said here, not first by
        # render or export-usd refusing the whole take, or a job's unit blaming "no visible marker"
        warnings.warn(stabilization_failed_text(stab, layout.rigid), MimikaWarning, stacklevel=2)
    if not stabilized:
        ok = np.isfinite(T).all(axis=(1, 2))
        if take.n_frames > 1 and ok.any():
            # still to float32 rounding (a C3D written after stabilising), where marker noise alone moves 0.1 mm;
            # measured against the first frame: with a neutral take the head transform of a still take is
            # constant but not the identity (the two sessions' head spaces differ)
            Tok = T[ok]
            move = float(np.abs(Tok[:, :3, 3] - Tok[0, :3, 3]).max())
            turn = float(np.abs(Tok[:, :3, :3] - Tok[0, :3, :3]).max())
            if move < 0.01 and turn < 1e-4:
                warnings.warn(
                    f"the take's rigid markers do not move (head translation at most {move:.1g} mm): it looks "
                    "stabilised already, so the retargeted take has no head motion; retarget the raw take to keep it",
                    MimikaWarning, stacklevel=2)
    src_pos = head.select(labels)  # (F, m, 3) head space
    # the neutral take's capture space at its neutral frame is the head space (its transform there is I)
    ref_pos = src_pos if neutral_take is None else neutral_take.select(labels)  # the take the neutral frame is of
    neutral = ref_pos[nf]  # (m, 3)
    if not np.isfinite(neutral).all():
        bad = [lab for lab, ok in zip(labels, np.isfinite(neutral).all(1)) if not ok]
        never = [lab for lab, seen in zip(labels, np.isfinite(ref_pos).all(-1).any(0)) if not seen]
        if never:  # no frame would do: the marker has to go
            raise RetargetError(f"the neutral frame must have every marker, and {never} "
                                f"{'is' if len(never) == 1 else 'are'} never seen in "
                                f"{'the neutral take' if neutral_take is not None else 'the take'}: leave "
                                f"{'it' if len(never) == 1 else 'them'} out of the layout")
        raise RetargetError(f"the neutral frame must have every marker; missing {bad} (fill gaps or pick another frame)"
                            + (" of the neutral take" if neutral_take is not None else ""))
    # the warp does not care about scale, so the run would succeed and hide a units mistake; with a
    # neutral take, the take's own frames are checked too (its neutral frame is the other take's)
    spans = [("the neutral take" if neutral_take is not None else "the take", "its neutral frame",
              float(np.ptp(neutral, axis=0).max()))]
    if neutral_take is not None:
        own = take.select(labels)  # (F, m, 3) capture space
        seen = np.isfinite(own).all(-1)  # (F, m)
        k = int(seen.sum(axis=1).argmax())  # the frame with the most markers seen
        if seen[k].sum() >= 2:
            spans.append(("the take", f"frame {take.first_frame + k}", float(np.ptp(own[k][seen[k]], axis=0).max())))
    for who, where, span in spans:
        if not MIN_TAKE_SPAN_MM <= span <= MAX_TAKE_SPAN_MM:
            warnings.warn(
                f"{who}'s markers span {span:.3g} mm in {where}, where a face's markers span "
                f"{MIN_TAKE_SPAN_MM:g}-{MAX_TAKE_SPAN_MM:g} mm: check its units (a C3D's POINT:UNITS; "
                "mimika clean --units or read_take(..., units=...) reads it in others)", MimikaWarning, stacklevel=2)

    src_fid = source_fiducials if source_fiducials is not None else source_fiducials_from_take(neutral, labels, layout)
    tgt_fid = target_fiducials if target_fiducials is not None else find_fiducials(target_mesh, template=template)
    shared = [n for n in src_fid.names if n in tgt_fid.names]
    if len(shared) < 4:
        raise RetargetError(f"source and target share {len(shared)} fiducials ({shared}); the warp needs >= 4")
    S = np.array([src_fid[n] for n in shared])
    D = np.array([tgt_fid[n] for n in shared])
    warp = FiducialWarp(S, D)

    # Step 4: warp the neutral markers, then Eq. 2 along the target's surface normal.
    V = np.asarray(target_mesh.vertices, dtype=np.float64)
    Fc = np.asarray(target_mesh.faces, dtype=np.int64)
    predicted = warp(neutral)  # (m, 3)
    _, cf, cb, _ = closest_points(V, Fc, predicted)
    normals = _vertex_normals_at(target_mesh, cf, cb)
    tol = 0.05 * warp.size * warp.scale if placement_tolerance is None else float(placement_tolerance)
    placement = place_markers(V, Fc, predicted, normals, tolerance=tol, relative=PLACEMENT_RELATIVE)

    # Step 5: displacements through the Jacobian, then gains.
    J = warp.jacobian(neutral)  # (m, 3, 3)
    det = np.linalg.det(J)
    if (det <= 0).any():  # the warp turns space inside out there: the fiducials do not match
        folded = [lab for lab, x in zip(labels, det) if x <= 0]
        raise RetargetError(
            f"the fiducial warp must keep space oriented at every marker, got it folded (Jacobian determinant <= 0) at "
            f"{len(folded)} of {len(labels)} ({', '.join(folded[:8])}{', ...' if len(folded) > 8 else ''}): the target's "
            f"fiducials do not match the source face's (is the target a face, toward +Z, +Y up, in mm?)"
        )
    d = src_pos - neutral  # (F, m, 3), NaN stays NaN
    d_t = np.einsum("mab,fmb->fma", J, d)  # d' = J d per marker
    g = group_gains(layout, labels, gains)
    target_pos = placement.points[None] + g[None, :, None] * d_t
    out = Take(labels, target_pos, take.rate, first_frame=take.first_frame, source=take.source)
    src_take = Take(labels, src_pos, take.rate, first_frame=take.first_frame, source=take.source)

    # Head motion in the target's space: S T_f S^-1 (rigid: the scale cancels).
    Sim = warp.similarity
    T_t = Sim @ T @ np.linalg.inv(Sim)

    rig = None
    if build:
        params = dict(rig_params or {})
        if "triangles" not in params:
            if layout.triangles is not None:
                tri = triangles_from_layout(layout, labels, positions=neutral)
            else:
                tri = triangulate_markers(neutral, labels, layout)
            params["triangles"] = tri
        rig = build_rig(target_mesh, dict(zip(labels, placement.points)), layout, **params)
    fit = np.linalg.norm(warp(S) - D, axis=1)
    report = {
        "markers": len(labels),
        "absent_markers": absent,
        "frames": take.n_frames,
        "neutral_frame": ref_take.first_frame + nf,
        "neutral_take": None if neutral_take is None else (neutral_take.source or "given"),
        "fiducials_shared": shared,
        "fiducials_source": list(src_fid.names),
        "fiducials_target": {n: float(c) for n, c in zip(tgt_fid.names, tgt_fid.confidence)},
        "warp_scale": warp.scale,
        "warp_fit_max_mm": float(fit.max()),
        "placement_tolerance_mm": tol,
        "placement_fallbacks": [lab for lab, fb in zip(labels, placement.fallback) if fb],
        "placement_distance_mm": {"mean": float(placement.distance.mean()), "max": float(placement.distance.max())},
        "jacobian_scale": {"min": float(np.cbrt(det).min()), "max": float(np.cbrt(det).max())},
        "gains": {k: float(v) for k, v in (gains or {}).items()},
        "missing_samples": int(np.isnan(target_pos[..., 0]).sum()),
    }
    if rig is not None:
        report["rig"] = {k: rig.provenance[k] for k in ("counts",) if k in rig.provenance}
    return Retarget(out, rig, T_t, src_take, Fiducials(tuple(shared), S), Fiducials(tuple(shared), D), warp, placement, J, g, report, stab)
