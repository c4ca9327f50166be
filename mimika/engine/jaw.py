"""The jaw as a rigid body: its rotation about a pivot per frame, from the markers on it (beyond the paper).

Eq. 8 moves the skin with every marker; a character rig in a DCC tool or a game engine has a jaw
*bone* that animators key and retargeters drive. The markers on the chin and jaw line (a layout's
``jaw`` group) move nearly rigidly with the mandible, so each frame's motion of those markers from
the rig's rest is a rigid fit, :func:`~mimika.engine.rigid.kabsch`: ``x -> R_f x + t_f`` in head
space. That motion is the same whatever point it is told about; the **pivot** ``p`` only splits
it into a rotation about ``p`` and the pivot's own travel ``d_f = R_f p + t_f - p`` (the
temporomandibular joint slides forward as the mouth opens wide, so ``d_f`` is not 0 even about the
best pivot). The pivot is the point that travels least over the take (the least-squares fixed
point of the frames' motions, as functional joint centres are found in gait analysis: minimise
``sum_f |(R_f - I) p + t_f|^2``). A jaw that opens about one axis fixes the pivot only across
that axis; along it, and wherever the take rotates too little to tell (eigenvalues of the normal
matrix below :data:`PIVOT_DIRECTION_FRACTION` of the largest, or whose standard error exceeds
:data:`PIVOT_MAX_ERROR_MM`; every direction in a take that never turns the jaw by
:data:`PIVOT_MIN_TURN_DEG`), the pivot keeps the rest centroid of the jaw markers, so it stays in
the face's mid-plane.

The rotation is read in head-space axes (+X the subject's left, +Y up, +Z where the face looks):
``R_f = Rz(roll) Ry(lateral) Rx(open)``, so ``open`` (degrees) is the turn about +X that drops
the chin, ``lateral`` about +Y (toward the subject's left is positive) and ``roll`` about +Z.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from mimika.engine._checks import frozen_array, real_array, short_repr
from mimika.engine._readonly import read_only
from mimika.engine.deform import marker_positions
from mimika.engine.rig import Rig
from mimika.engine.rigid import kabsch
from mimika.errors import RigError

__all__ = ["JawMotion", "fit_jaw", "jaw_text", "PIVOT_DIRECTION_FRACTION", "PIVOT_MAX_ERROR_MM", "PIVOT_MIN_TURN_DEG",
           "MIN_JAW_SPREAD_MM", "MAX_PIVOT_MM", "valid_pivot"]

#: A direction of the pivot is fitted from the motion when its eigenvalue of the normal matrix
#: ``sum_f (R_f - I)' (R_f - I)`` is at least this fraction of the largest; along the others the
#: pivot keeps the jaw markers' rest centroid. The eigenvalues are ``2 (1 - cos)``-weighted sums of
#: the turns: a jaw that opens by 30 degrees and moves sideways by 3 has the lateral direction at
#: about 1 % of the opening's.
PIVOT_DIRECTION_FRACTION = 0.05
#: No direction of the pivot is fitted unless some frame turns the jaw by at least this (degrees)
#: from rest: a take that never opens the mouth says nothing of where the jaw turns.
PIVOT_MIN_TURN_DEG = 5.0
#: A fitted direction of the pivot whose standard error (the frames' misfit of the fixed point over
#: the turn they show along it) exceeds this (mm) keeps the prior instead: a take whose jaw
#: hardly turns says little about where it turns.
PIVOT_MAX_ERROR_MM = 10.0
#: A given pivot lies within this of the origin (mm): the joint's translation is float32 in USD.
MAX_PIVOT_MM = 1e6
#: The jaw markers at rest must span at least this much (mm) across their best-fit line: three
#: markers on one line fix no rotation about it.
MIN_JAW_SPREAD_MM = 1.0


def valid_pivot(value) -> np.ndarray | None:
    """``value`` as a (3,) float64 pivot (mm) when it is three finite real numbers within
    :data:`MAX_PIVOT_MM` of the origin, else None: for each caller to refuse in its own words."""
    p = real_array(value)  # None for text, None or ragged values
    if p is None or p.shape != (3,) or not np.isfinite(p).all() or np.abs(p).max() > MAX_PIVOT_MM:
        return None
    return p


@dataclass(frozen=True)
class JawMotion:
    """The jaw's rigid motion per frame (module docstring), in the rig's head space, mm.

    Attributes
    ----------
    labels : tuple of str
        The jaw markers, as given.
    pivot : (3,) float64
        The point the jaw turns about (head space, mm).
    transforms : (F, 4, 4) float64
        Each frame's rigid motion of the jaw from rest (``x' = R x + t``, column vectors); NaN in a
        frame where fewer than 3 jaw markers are seen.
    angles : (F, 3) float64, degrees
        ``open``, ``lateral`` and ``roll`` (module docstring), NaN where ``transforms`` is.
    translation : (F, 3) float64, mm
        The pivot's travel ``d_f``, head axes.
    residual : (F,) float64, mm
        RMS distance between the seen jaw markers and where the rigid motion puts them (how far
        the skin slides on the bone); NaN where no fit.
    visible : (F,) int64
        Jaw markers seen per frame.
    rate : float or None
    first_frame : int
    pivot_fitted : int
        How many of the pivot's three directions the motion fixed (the rest keep the centroid).
    summary : mapping
        ``fitted_frames``, ``pivot_error_mm`` (the largest standard error of a fitted direction),
        and over the fitted frames ``open_max_deg``, ``open_min_deg``, ``lateral_max_abs_deg``,
        ``travel_max_mm`` (the pivot's) and ``residual_rms_mm``.
    """

    labels: tuple[str, ...]
    pivot: np.ndarray
    transforms: np.ndarray
    angles: np.ndarray
    translation: np.ndarray
    residual: np.ndarray
    visible: np.ndarray
    rate: float | None = None
    first_frame: int = 1
    pivot_fitted: int = 0
    summary: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        T = frozen_array(self.transforms, name="jaw transforms", dtype=np.float64, shape=(None, 4, 4))
        f = T.shape[0]
        object.__setattr__(self, "labels", tuple(self.labels))
        object.__setattr__(self, "pivot", frozen_array(self.pivot, name="jaw pivot", dtype=np.float64, shape=(3,)))
        object.__setattr__(self, "transforms", T)
        object.__setattr__(self, "angles", frozen_array(self.angles, name="jaw angles", dtype=np.float64, shape=(f, 3)))
        object.__setattr__(self, "translation", frozen_array(self.translation, name="jaw translation", dtype=np.float64, shape=(f, 3)))
        object.__setattr__(self, "residual", frozen_array(self.residual, name="jaw residual", dtype=np.float64, shape=(f,)))
        object.__setattr__(self, "visible", frozen_array(self.visible, name="jaw markers seen", dtype=np.int64, shape=(f,)))
        object.__setattr__(self, "summary", read_only(dict(self.summary)))

    @property
    def n_frames(self) -> int:
        return int(self.transforms.shape[0])

    def local(self) -> tuple[np.ndarray, np.ndarray]:
        """(F, 3, 3) rotations and (F, 3) translations of a jaw joint bound at the pivot, relative
        to the head: the joint's matrix is ``[R_f | p + d_f]`` and its bind ``[I | p]``, so it
        moves a point ``x`` of the jaw at rest to ``R_f (x - p) + p + d_f = R_f x + t_f``."""
        return self.transforms[:, :3, :3].copy(), self.pivot + self.translation


def fit_jaw(rig: Rig, take, labels: Sequence[str], *, pivot=None) -> JawMotion:
    """The jaw's rigid motion from the markers on it (module docstring).

    Parameters
    ----------
    rig : Rig
        Its rest markers are the jaw at rest (the take's neutral for a retargeted take).
    take : Take, or (m, 3) / (F, m, 3) positions in the rig's label order (mm)
        Marker positions in the rig's head space, as :func:`mimika.engine.deform` takes them;
        NaN marks a missing marker.
    labels : sequence of str
        Three or more of the rig's markers that move with the mandible (a layout's ``jaw``
        group: the chin and the jaw line, not the lower lip), not all on one line at rest.
    pivot : (3,) float, optional
        The point the jaw turns about (head space, mm); by default the one fitted from the motion.

    Raises
    ------
    RigError
        Labels that are not the rig's, fewer than three, or on one line; a bad pivot or positions.
    """
    labels = tuple(labels) if not isinstance(labels, str) else (labels,)
    unknown = [lab for lab in labels if lab not in rig.labels]
    if unknown:
        raise RigError(f"jaw markers must be rig markers, got {', '.join(map(repr, unknown[:5]))} (the rig has "
                       f"{len(rig.labels)}: {', '.join(rig.labels[:6])}, ...)")
    if len(set(labels)) != len(labels) or len(labels) < 3:
        raise RigError(f"jaw markers must be three or more distinct labels, got {short_repr(list(labels))}")
    idx = np.array([rig.labels.index(lab) for lab in labels])
    rest = rig.rest_markers[idx]
    c0 = rest.mean(axis=0)
    spread = np.linalg.svd(rest - c0, compute_uv=False)
    if spread[1] / np.sqrt(len(labels)) < MIN_JAW_SPREAD_MM:
        raise RigError(f"jaw markers must not lie on one line at rest (they fix no turn about it), got {', '.join(labels)} "
                       f"within {spread[1] / np.sqrt(len(labels)):.3g} mm of one")
    pos, rate, first = marker_positions(rig, take)
    P = pos[:, idx]  # (F, k, 3)
    F = len(P)
    seen = np.isfinite(P).all(axis=2)
    visible = seen.sum(axis=1)
    ok = visible >= 3
    T = np.full((F, 4, 4), np.nan)
    if ok.any():
        src = np.where(seen[ok, :, None], rest, np.nan)
        T[ok] = kabsch(src, P[ok])
    R, t = T[:, :3, :3], T[:, :3, 3]
    fitted, pivot_error = 0, 0.0
    if pivot is None:
        p, fitted, pivot_error = _pivot(R[ok], t[ok], c0)
    else:
        p = valid_pivot(pivot)
        if p is None:
            raise RigError(f"the jaw pivot must be three finite numbers within {MAX_PIVOT_MM:g} mm of the origin (head "
                           f"space, mm), got {short_repr(pivot)}")
    d = np.einsum("fij,j->fi", R, p) + t - p  # the pivot's travel
    angles = np.full((F, 3), np.nan)
    if ok.any():
        angles[ok] = Rotation.from_matrix(R[ok]).as_euler("xyz", degrees=True)  # extrinsic: Rz Ry Rx
    moved = np.einsum("fij,kj->fki", R, rest) + t[:, None, :]
    sq = np.where(seen, ((moved - np.where(seen[..., None], P, 0.0)) ** 2).sum(axis=2), 0.0)
    residual = np.where(ok, np.sqrt(sq.sum(axis=1) / np.maximum(visible, 1)), np.nan)
    summary = {"fitted_frames": int(ok.sum()), "pivot_error_mm": pivot_error, **({"given_pivot": True} if pivot is not None else {})}
    if ok.any():
        a = angles[ok]
        summary.update(open_max_deg=float(a[:, 0].max()), open_min_deg=float(a[:, 0].min()),
                       lateral_max_abs_deg=float(np.abs(a[:, 1]).max()), travel_max_mm=float(np.linalg.norm(d[ok], axis=1).max()),
                       residual_rms_mm=float(np.sqrt(np.mean(residual[ok] ** 2))))
    return JawMotion(labels, p, T, angles, d, residual, visible, rate, first, fitted, summary)


def jaw_text(jaw: JawMotion) -> str:
    """A jaw fit in one line, as ``mimika export-usd`` prints it: ``jaw joint from 5 markers:
    pivot (x, y, z) mm (2 of 3 directions from the motion), open -8.7..27.8 deg, side up to 4.0
    deg, pivot travel up to 6.0 mm, markers off the rigid fit 2.17 mm RMS``."""
    s = jaw.summary
    where = (f"{jaw.pivot_fitted} of 3 directions from the motion" if jaw.pivot_fitted else
             "the markers' centroid" if "given_pivot" not in s else "given")
    line = (f"jaw joint from {len(jaw.labels)} markers: pivot ({', '.join(f'{x:.1f}' for x in jaw.pivot)}) mm ({where})")
    if s.get("fitted_frames"):
        line += (f", open {s['open_min_deg']:.1f}..{s['open_max_deg']:.1f} deg, side up to {s['lateral_max_abs_deg']:.1f} deg, "
                 f"pivot travel up to {s['travel_max_mm']:.1f} mm, markers off the rigid fit {s['residual_rms_mm']:.2f} mm RMS")
    return line


def _pivot(R: np.ndarray, t: np.ndarray, prior: np.ndarray) -> tuple[np.ndarray, int, float]:
    """The least-squares fixed point of the motions ``x -> R_f x + t_f``, in the directions the
    motions fix; ``prior`` along the others. Returns the pivot, how many directions were fitted
    and the largest standard error (mm) among them (0 when none)."""
    A = R - np.eye(3)
    M = np.einsum("fji,fjk->ik", A, A)  # (3, 3) normal matrix, symmetric >= 0
    b = -np.einsum("fji,fj->i", A, t)
    w, V = np.linalg.eigh(M)
    turn = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)))  # (F,)
    enough = turn.size and turn.max() >= PIVOT_MIN_TURN_DEG and w.max() > 1e-12
    keep = w >= PIVOT_DIRECTION_FRACTION * w.max() if enough else np.zeros(3, bool)
    while True:  # at most three rounds: each drops a direction or stops
        Vk = V[:, keep]
        # minimise over p = prior + V_keep c: (V_keep' M V_keep) c = V_keep' (b - M prior)
        p = prior + Vk @ ((Vk.T @ (b - M @ prior)) / w[keep])
        if not keep.any():
            return p, 0, 0.0
        r = np.einsum("fij,j->fi", A, p) + t  # where each frame's motion takes the pivot from itself
        sigma2 = float((r ** 2).sum()) / max(r.size - int(keep.sum()), 1)  # per coordinate
        err = np.sqrt(sigma2 / np.where(keep, w, np.inf))  # the standard error along each direction
        worse = keep & (err > PIVOT_MAX_ERROR_MM)
        if not worse.any():
            return p, int(keep.sum()), float(err[keep].max())
        keep = keep & ~(err == err[worse].max())  # the least certain direction goes to the prior
