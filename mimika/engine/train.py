"""Fit a rig's weights to example shapes of the same mesh (beyond the paper; docs/rig.md).

The six weights of Eq. 7 come from the rest geometry alone. Where an actor's FACS scans (or a
blendshape rig's shapes) exist in the rig mesh's topology, the same influences can instead be
weighted by how this face actually moves. For each expressive vertex i, with its influence
markers k (the rig's non-zero slots) and the marker displacements ``d_k,s`` that example s
implies at the rig's rest markers:

    minimise   sum_s |sum_k w_k d_k,s - u_i,s|^2 + rho * sigma^2 * |w - w0|^2
    subject to sum_k w_k = 1,

``u_i,s`` the vertex's displacement in example s, ``w0`` the built rig's weights and
``sigma^2 = sum_s |d_s|^2 / m`` the squared marker displacement per marker, summed over the
examples like the data term, so ``rho`` is dimensionless and keeps its strength relative to the
data whatever the number and the size of the examples. One small KKT
system per vertex (seven unknowns), batched; the data enter only through the (m, m) Gram matrix
of the marker displacements and an (n, m) cross term, so memory does not grow with n x S x 6.

What is kept, by construction:

* the rig's influences and its zeros: a weight that was 0 stays 0, so the lips and eyelids rule,
  border padding and a marker vertex's weight 1 on its own marker all survive;
* partition of unity (every expressive row sums to 1) and so Eq. 8's exact translation;
* static vertices; the falloff band is rebuilt from the trained border rows with the rig's own
  width, so the border stays continuous;
* the training error does not rise (up to the float32 rounding of the stored weights): ``w0`` is
  feasible and the ridge term is 0 there.

``rho = inf`` returns the rig's weights unchanged. The default ``DEFAULT_TRAIN_RIDGE`` was chosen
by leave-one-out over the 53 ICT expressions (benchmarks/fidelity.py, docs/benchmarks-rig.md).
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

from mimika.engine._checks import check_regulariser, is_number, short_repr
from mimika.engine.falloff import falloff_band
from mimika.engine.records import ExampleShapes
from mimika.engine.rig import N_INFLUENCES, Rig
from mimika.engine.surface import closest_points
from mimika.engine.weights import negative_weight_counts, pack_influences, solve_sum_to_one
from mimika.errors import RigError

__all__ = ["DEFAULT_TRAIN_RIDGE", "MIN_TRAIN_RIDGE", "NEUTRAL_TOL_MM", "neutral_units_hint", "marker_displacements", "train_rig", "training_error", "training_summary"]

#: Dimensionless ridge toward the built weights (module docstring); leave-one-out on ICT.
DEFAULT_TRAIN_RIDGE = 0.1
#: Smallest ridge accepted: below it the per-vertex systems lose their conditioning in float64.
MIN_TRAIN_RIDGE = 1e-12
#: Largest example displacement accepted (mm): a face moves centimetres; beyond this the
#: data are in the wrong unit (and their squares would overflow the fit).
MAX_DISPLACEMENT_MM = 1e6
#: Largest distance (mm) between the shapes' neutral and the rig's vertices that still counts as
#: the same mesh (float32 storage of a 300 mm head rounds to ~1e-5 mm).
NEUTRAL_TOL_MM = 0.01


def neutral_units_hint(neutral, vertices) -> str:
    """``"; ..."`` naming the likely unit where a shapes file's ``neutral`` is the mesh's
    ``vertices`` at a tenth or a thousandth of their size (a file in cm or m read as mm), else ``""``."""
    a = float(np.ptp(np.asarray(neutral, dtype=np.float64), axis=0).max())
    b = float(np.ptp(np.asarray(vertices, dtype=np.float64), axis=0).max())
    for unit, r in (("cm", 0.1), ("m", 0.001)):
        if b > 0 and abs(a / b - r) < 0.02 * r:
            return (f"; its neutral is {a / b:.3g} times the mesh's size: a shapes file in {unit}? give it "
                    f"units = \"{unit}\" (docs/solve.md, the shapes file)")
    return ""


def _check_shapes(rig: Rig, shapes: ExampleShapes) -> np.ndarray:
    if not isinstance(shapes, ExampleShapes):
        raise RigError(f"shapes must be ExampleShapes, got {type(shapes).__name__}")
    n = rig.n_vertices
    if shapes.neutral.shape[0] != n:
        raise RigError(f"the example shapes must have the rig mesh's {n} vertices, got {shapes.neutral.shape[0]}")
    gap = np.linalg.norm(shapes.neutral - rig.vertices, axis=1)
    i = int(np.argmax(gap))
    if gap[i] > NEUTRAL_TOL_MM:
        raise RigError(
            f"the example shapes' neutral must be the rig mesh (same vertex order, mm, within {NEUTRAL_TOL_MM} mm), "
            f"got {gap[i]:.4g} mm apart at vertex {i}" + neutral_units_hint(shapes.neutral, rig.vertices)
        )
    big = float(np.abs(shapes.deltas).max())
    if big > MAX_DISPLACEMENT_MM:
        raise RigError(f"example displacements must be of a face's size (mm, at most {MAX_DISPLACEMENT_MM:g}), got {big:.3g} mm")
    return shapes.deltas


def marker_displacements(rig: Rig, deltas) -> np.ndarray:
    """(S, m, 3): each example's displacement at the rig's rest markers.

    A rest marker lies on the mesh surface (``build_rig`` snaps it there); its displacement is
    the barycentric blend of its face's vertex displacements.
    """
    d = np.asarray(deltas, dtype=np.float64)
    _, face, bary, _ = closest_points(rig.vertices, rig.faces, rig.rest_markers)
    corners = rig.faces[face]  # (m, 3)
    return np.einsum("mj,smji->smi", bary, d[:, corners])


def _recorded_falloff(rig: Rig) -> float:
    """The falloff width (mm) ``build_rig`` recorded; 0 for a rig without a band (format /1)."""
    params = rig.provenance.get("parameters", {})
    if not isinstance(params, dict):
        raise RigError(f"rig provenance 'parameters' must be a table, got {type(params).__name__}")
    f = params.get("falloff", 0.0)
    if isinstance(f, bool) or not isinstance(f, (int, float)) or not np.isfinite(f) or f < 0:
        raise RigError(f"rig provenance falloff must be a distance >= 0 mm, got {f!r}")
    return float(f)


def _solve_rows(gram_i: np.ndarray, h: np.ndarray, mu: float, act: np.ndarray, ridge: float) -> np.ndarray:
    """:func:`~mimika.engine.weights.solve_sum_to_one`, a singular system as a one-line RigError."""
    try:
        return solve_sum_to_one(gram_i, h, mu, act)
    except np.linalg.LinAlgError:  # not expected for ridge >= MIN_TRAIN_RIDGE; never a traceback
        raise RigError(f"the training systems are singular at ridge {ridge:g}; use a larger ridge") from None


def _active_slots(influences: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(k, 6) bool: slots with a non-zero weight on a marker not already in an earlier slot."""
    act = weights != 0.0
    for j in range(1, N_INFLUENCES):
        act[:, j] &= ~(influences[:, j : j + 1] == influences[:, :j]).any(axis=1)
    return act


def _rms(rig: Rig, dm: np.ndarray, deltas: np.ndarray) -> float:
    """RMS vertex error (mm) over the expressive vertices of Eq. 8 driven by ``dm`` (S, m, 3)."""
    ex = rig.expressive
    if not ex.any():
        return 0.0
    pred = np.einsum("km,smi->ski", rig.weight_matrix[ex].toarray(), dm)
    return float(np.sqrt(np.mean(np.sum((pred - deltas[:, ex]) ** 2, axis=-1))))


def training_error(rig: Rig, shapes: ExampleShapes) -> float:
    """RMS vertex error (mm) of Eq. 8 against the examples, over the rig's expressive vertices."""
    deltas = _check_shapes(rig, shapes)
    return _rms(rig, marker_displacements(rig, deltas), deltas)


def training_summary(rig: Rig) -> str | None:
    """``trained on S example shapes (ridge R[, non-negative]): RMS a -> b mm``, or None for a
    rig that was not trained; the CLI summaries and the job report end it their own way."""
    t = rig.provenance.get("training")
    if not t:
        return None
    numbers = ("shapes", "ridge", "rms_before_mm", "rms_after_mm")
    if not isinstance(t, dict) or not all(is_number(t.get(k)) for k in numbers):  # an edited or damaged rig file
        return f"trained, but its record is not readable (expected numbers {', '.join(numbers)}, got {short_repr(t)})"
    kind = ", non-negative" if t.get("nonnegative") else ""
    return (f"trained on {t['shapes']} example shapes (ridge {t['ridge']}{kind}): "
            f"RMS {t['rms_before_mm']:.3f} -> {t['rms_after_mm']:.3f} mm")


def train_rig(rig: Rig, shapes: ExampleShapes, *, ridge: float = DEFAULT_TRAIN_RIDGE, nonnegative: bool = False) -> Rig:
    """Fit the rig's expressive weights to example shapes (module docstring).

    Parameters
    ----------
    rig : Rig
        Built by :func:`~mimika.engine.build_rig` on the mesh the shapes belong to.
    shapes : ExampleShapes
        Its neutral must be the rig's vertices (within ``NEUTRAL_TOL_MM``).
    ridge : float >= ``MIN_TRAIN_RIDGE``, or ``inf`` (the rig's weights unchanged)
    nonnegative : bool
        Keep every trained weight >= 0 (for DCCs and game engines that refuse or clamp negative
        skin weights): slots that come out negative are dropped and the row is solved again,
        until none is negative (at most six rounds). A feasible, near-optimal fit, not the exact
        non-negative optimum.

    Returns
    -------
    Rig
        Same labels, mesh, triangles, owners and influences' markers; new weights (sorted again,
        largest first), the falloff band rebuilt from them, and ``provenance["training"]``: the
        number and names' hash of the shapes, ``ridge``, and the training RMS before and after.

    Raises
    ------
    RigError
        Shapes of another mesh, a bad ridge, examples that move no marker or too large to
        square in float64, a rig whose provenance lacks a usable falloff width.
    """
    r = check_regulariser(ridge, name="ridge", error=RigError, minimum=MIN_TRAIN_RIDGE)
    falloff = _recorded_falloff(rig)
    deltas = _check_shapes(rig, shapes)
    S = deltas.shape[0]
    ex = np.flatnonzero(rig.expressive)
    dm = marker_displacements(rig, deltas)  # (S, m, 3), for the fit and both errors
    before = _rms(rig, dm, deltas)
    infl = rig.influences.astype(np.int64)
    w = rig.weights.astype(np.float64)
    if np.isfinite(r) and ex.size:
        m = dm.shape[1]
        fm = dm.transpose(1, 0, 2).reshape(m, 3 * S)  # (m, 3S)
        gram = fm @ fm.T  # (m, m)
        sigma2 = float(np.trace(gram)) / m
        if not sigma2 > 0:
            raise RigError(f"the {S} example shapes move none of the rig's markers: nothing to train on")
        mu = r * sigma2
        I = infl[ex]  # (k, 6)
        w0 = w[ex]
        act = _active_slots(I, w0)
        cross = deltas[:, ex].transpose(1, 0, 2).reshape(ex.size, 3 * S) @ fm.T  # (k, m)
        gram_i = gram[I[:, :, None], I[:, None, :]]  # (k, 6, 6)
        h = np.take_along_axis(cross, I, axis=1) + mu * w0  # (k, 6)
        wt = _solve_rows(gram_i, h, mu, act, r)
        if nonnegative:  # active set: drop the slots that came out negative, solve again
            for _ in range(N_INFLUENCES):
                neg = act & (wt < 0.0)
                if not neg.any():
                    break
                act = act & ~neg
                wt = _solve_rows(gram_i, h, mu, act, r)
        slots = np.full(infl.shape, -1, dtype=np.int64)
        slots[ex] = np.where(act, I, -1)
        full = np.zeros(w.shape)
        full[ex] = wt
        new_infl, new_w = pack_influences(slots, full, ~rig.expressive)
    else:
        new_infl, new_w = rig.influences.copy(), rig.weights.copy()
    # the band copies the border rows: rebuild it from the trained ones (build_rig's order)
    base_w = np.where(rig.expressive[:, None], new_w, np.float32(0.0))
    base_i = np.where(rig.expressive[:, None], new_infl, 0).astype(np.int32)
    new_infl, new_w, band, band_facts = falloff_band(rig.vertices, rig.faces, base_i, base_w, rig.expressive, falloff)
    if not np.array_equal(band, rig.band):
        raise RigError("the rig's falloff band does not match its recorded width; rebuild the rig before training")
    trained = dataclasses.replace(rig, influences=new_infl, weights=new_w)
    prov = dict(rig.provenance)
    counts = dict(prov.get("counts", {}))
    counts.update(negative_weight_counts(new_w, rig.expressive))
    if "band_dropped_max" in counts:
        counts["band_dropped_max"] = band_facts["dropped_max"]
    prov["counts"] = counts
    prov["training"] = {
        "shapes": S,
        "names_sha256": hashlib.sha256("\n".join(shapes.names).encode()).hexdigest()[:16],
        "ridge": r if np.isfinite(r) else "inf",
        "nonnegative": bool(nonnegative),
        "rms_before_mm": before,
        "rms_after_mm": _rms(trained, dm, deltas),
    }
    return dataclasses.replace(trained, provenance=prov)
