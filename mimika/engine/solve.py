"""Solve a take onto the shapes of a blendshape rig: one weight curve per shape (beyond the paper).

Eq. 8 moves the scan's vertices with its markers. A studio that has the actor's blendshapes (FACS
scans in the face's topology, or an artist's shapes) also wants the *controls*: per frame, how
much of each shape the markers show, as curves an animator can key over. For a take in the rig's
head space (what :func:`mimika.engine.retarget` gives), with ``d_s`` the displacement shape ``s``
implies at the rig's rest markers (:func:`mimika.engine.train.marker_displacements`) and ``b_f``
the markers' displacement from rest in frame ``f``, the weights ``w_f`` (one per shape) solve

    minimise   1/2 sum_f |sum_s w_f,s d_s - b_f|^2                  (visible markers only)
             + sigma^2 ( sum_s ridge_s/2 sum_f w_f,s^2 + smooth/2 sum_f |w_f+1 - w_f|^2 + sparsity sum_f sum_s w_f,s )
    subject to lower_s <= w_f,s <= upper_s   (one range and ridge for every shape, or a shape's own),

with ``sigma^2`` the mean of ``|d_s|^2`` over the shapes that move a marker (the squared marker
displacement of a shape at weight 1, mm^2; shapes the markers cannot see, such as a tongue or
the teeth, do not dilute it), so the three regularisers are dimensionless. ``ridge`` keeps shapes
the markers cannot tell apart near zero, ``smooth`` couples neighbouring frames (a temporal
filter defined at 60 Hz: at rate ``r`` the frame-difference term is weighted by ``(r / 60)^2``,
so it spans the same time at any rate; bare positions count as 60 Hz), and ``sparsity`` (an L1
term, for ``lower >= 0``) prefers few active shapes over many small ones.

It is one convex quadratic programme over all frames, solved exactly by a primal-dual active set
method (Hintermueller, Ito and Kunisch 2003): each round fixes the weights at a bound, solves the
others, and moves weights between the sets by their KKT multipliers; it stops when the sets
repeat, at the exact optimum. Without smoothing the frames are independent: a round solves small
dense systems for the frames whose sets changed, and after 12 rounds one weight per frame moves
a round (Murty's least-index rule, which cannot cycle). With smoothing a round is one banded
Cholesky factorisation of the whole chunk (bandwidth one frame's shapes, so linear in the number
of frames); the same one-change rule applies, and ADMM on the banded system is the last resort
(``solver["admm"]``; a warning if it stops short of its tolerance). Long takes are solved in
chunks of frames, each seeing 12 times the smoothing's reach, ``sqrt(smooth / ridge)`` frames,
on either side, so chunks agree with one solve to about 1e-6; with ``smooth = 0`` they are exact.

A frame where no marker is visible has NaN weights (NaN stays NaN); a marker missing in a frame
drops out of that frame's data term. ``neutral`` (a calibration) puts the shapes' zero at a frame
of the take, or at given positions, instead of at the rig's rest markers.
"""

from __future__ import annotations

import fnmatch
import math
import warnings
from dataclasses import dataclass, field
from collections.abc import Mapping, Sequence

import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_limits

from mimika.engine._checks import MAX_REGULARISER, as_float, check_magnitude, check_positive, check_whole, frozen_array, is_number, is_whole, short_repr, unique_labels
from mimika.engine._readonly import read_only
from mimika.engine.deform import marker_positions
from mimika.engine.records import ExampleShapes
from mimika.engine.rig import Rig
from mimika.engine.train import _check_shapes, marker_displacements
from mimika.errors import MimikaWarning, RigError

__all__ = [
    "DEFAULT_SOLVE_RIDGE", "DEFAULT_SOLVE_SMOOTH", "DEFAULT_SOLVE_SPARSITY", "MIN_SOLVE_WEIGHT", "MAX_SOLVE_WEIGHT",
    "MAX_FORCED_WEIGHT", "ShapeCurves", "calibration_text", "check_calibrate_frame", "parameters_text", "check_marker_weight", "check_solve_ridge", "check_solve_options", "excluded_shapes",
    "exclusive_groups", "marker_basis", "marker_weight_vector",
    "settings_text", "shape_bound_vectors", "shape_points", "shape_ridge_vector", "solve_shapes",
]

#: Dimensionless ridge toward 0 (module docstring): small, so an expression the markers show is
#: kept whole, yet enough to settle shapes that move no marker (eye looks) at 0.
DEFAULT_SOLVE_RIDGE = 1e-3
#: Dimensionless smoothing between neighbouring frames (per frame at the take's rate). Chosen on
#: the solve benchmark (docs/solve.md): under 0.1 to 0.6 mm of marker noise it is within 4 % of
#: the best setting swept and halves the vertex error of each frame solved alone.
DEFAULT_SOLVE_SMOOTH = 1.0
#: A bound may not force a weight beyond this magnitude (a lower bound above it, an upper bound
#: below its negative): ``--bounds=1e300:inf`` forced weights of 1e300 and an infinite residual.
#: A bound of +-1e300 on the other side is harmless (``-inf``/``inf`` are allowed).
MAX_FORCED_WEIGHT = 1e6
#: Dimensionless L1 weight (``lower >= 0`` only): 0, off.
DEFAULT_SOLVE_SPARSITY = 0.0
#: The range of the solve's dimensionless knobs: the ridge (global and per shape) and a marker's
#: weight (besides 0) lie within MIN_SOLVE_WEIGHT..MAX_SOLVE_WEIGHT, smooth and sparsity at most
#: MAX_SOLVE_WEIGHT. Beyond it the solve broke: a ridge of 1e-320 or a smoothing of 1e308
#: overflowed the smoothing's reach (an OverflowError), a smoothing of 1e20 made the banded
#: system lose positive definiteness (LinAlgError), a ridge or sparsity of 1e308 gave NaN curves,
#: and marker weights of 1e-320 ran for ever; the defaults (1e-3, 1, 0, 1) and the values swept
#: in docs/solve.md (ridge 1e-5..1e-2, smooth up to 1000) lie far inside.
MIN_SOLVE_WEIGHT = 1e-12
MAX_SOLVE_WEIGHT = MAX_REGULARISER
#: A weight counts as active above this, in the summaries ("shapes active per frame").
ACTIVE_WEIGHT = 1e-3
#: Frames per chunk of a long take. With smoothing each chunk also sees ``CONTEXT_REACHES``
#: times the smoothing's reach on either side: ``sqrt(smooth / ridge)`` frames, how far a frame's
#: pull decays by e for a shape the markers barely see. 12 reaches: e^-12, 6e-6 of the pull.
CHUNK_FRAMES = 2048
CONTEXT_REACHES = 12
#: The rate (Hz) ``smooth`` is defined at: a take at another rate is smoothed over the same time.
SMOOTH_RATE_HZ = 60.0
#: Rounds of the active-set method that move every violated weight; after them one weight per
#: frame moves a round (the lowest-numbered shape: Murty's rule, which cannot cycle).
FULL_UPDATE_ROUNDS = 12


@dataclass(frozen=True)
class ShapeCurves:
    """The solved weight curves of a take: one column per shape of the blendshape rig.

    Attributes
    ----------
    names : tuple of str, length S
        The shapes, in the order of :class:`~mimika.engine.ExampleShapes`.
    weights : (F, S) float64
        Each frame's shape weights; NaN in a frame where no marker was visible.
    residual : (F,) float64, mm
        RMS distance between the visible markers and where the solved weights put them; NaN
        where no marker was visible.
    visible : (F,) int64
        How many of the rig's markers each frame's data term used.
    rate : float or None
        Frames per second of the take (None for bare positions).
    first_frame : int
        The take's number of the first row.
    parameters : mapping
        ``ridge``, ``smooth``, ``sparsity``, ``lower``, ``upper``: what solved them (and the
        other options where given: ``calibration`` for a ``neutral``).
    solver : mapping
        ``active_set_rounds`` (the most any chunk needed), ``admm`` (whether a chunk fell back
        to ADMM), ``converged`` (False if ADMM stopped short of its tolerance), ``chunks``,
        ``context_frames`` (the frames each chunk saw either side).

    ``parameters`` and ``solver`` are read-only, nested values too, as ``Rig.provenance``.
    """

    names: tuple[str, ...]
    weights: np.ndarray
    residual: np.ndarray
    visible: np.ndarray
    rate: float | None = None
    first_frame: int = 1
    parameters: Mapping[str, float] = field(default_factory=dict)
    solver: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        w = frozen_array(self.weights, name="shape weights", dtype=np.float64, shape=(None, len(self.names)))
        f = w.shape[0]
        object.__setattr__(self, "names", unique_labels(self.names, name="shape names"))
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "residual", frozen_array(self.residual, name="solve residual", dtype=np.float64, shape=(f,)))
        object.__setattr__(self, "visible", frozen_array(self.visible, name="visible markers", dtype=np.int64, shape=(f,)))
        object.__setattr__(self, "parameters", read_only(dict(self.parameters)))
        object.__setattr__(self, "solver", read_only(dict(self.solver)))

    @property
    def n_frames(self) -> int:
        return int(self.weights.shape[0])

    @property
    def frames(self) -> np.ndarray:
        """(F,) int: the take's frame numbers."""
        return np.arange(self.first_frame, self.first_frame + self.n_frames)

    def stats(self) -> dict:
        """What the summaries of ``mimika solve``, ``mimika info`` and a job's report say:
        ``solved_frames``; over the solved frames ``residual_rms_mm``, ``worst_mm``,
        ``worst_frame`` (the take's frame number) and ``active_per_frame`` (shapes with
        ``|w| > ACTIVE_WEIGHT``), each None when no frame is solved; ``peak`` (S,) each shape's
        largest ``|w|`` (0 when no frame is solved)."""
        ok = np.isfinite(self.residual)
        if not ok.any():
            return {"solved_frames": 0, "residual_rms_mm": None, "worst_mm": None, "worst_frame": None,
                    "active_per_frame": None, "peak": np.zeros(len(self.names))}
        r, w = self.residual[ok], np.abs(self.weights[ok])
        worst = int(np.argmax(r))
        return {"solved_frames": int(ok.sum()), "residual_rms_mm": float(np.sqrt(np.mean(r ** 2))),
                "worst_mm": float(r[worst]), "worst_frame": int(self.first_frame + np.flatnonzero(ok)[worst]),
                "active_per_frame": float((w > ACTIVE_WEIGHT).sum(axis=1).mean()), "peak": w.max(axis=0)}


def settings_text(ridge: float, smooth: float, sparsity: float, bounds: str, *, excluded: int = 0,
                  reweighted: int = 0, own_bounds: int = 0, exclusive: int = 0, held: int | None = None,
                  own_ridge: int = 0) -> str:
    """A solve's options in one line, as ``mimika solve`` and a job's report print them:
    ``ridge 0.001, smooth 1, sparsity 0, bounds 0:1[, N excluded at 0][, N markers reweighted]
    [, N with own bounds][, N with own ridge][, N exclusive groups[ holding K weights at 0]]``."""
    return (f"ridge {ridge:g}, smooth {smooth:g}, sparsity {sparsity:g}, bounds {bounds}"
            + (f", {excluded} excluded at 0" if excluded else "")
            + (f", {reweighted} markers reweighted" if reweighted else "")
            + (f", {own_bounds} with own bounds" if own_bounds else "")
            + (f", {own_ridge} with own ridge" if own_ridge else "")
            + (f", {exclusive} exclusive group{'s' * (exclusive != 1)}" if exclusive else "")
            + (f" holding {held} weights at 0" if exclusive and held is not None else ""))


def check_calibrate_frame(frames, first: int, last: int, *, key: str, take: str, error: type[Exception] = RigError) -> None:
    """Refuse a calibration frame (an int) or inclusive hold (``(first, last)``) outside a take's
    file frames ``first..last``: "``key``: expected file frame numbers of ``take`` in
    first:last, got ..." (``mimika solve --calibrate-frame`` and a job's ``calibrate_frame``,
    before any work)."""
    a, b = (frames, frames) if isinstance(frames, int) else frames
    if not first <= a <= b <= last:
        raise error(f"{key}: expected file frame numbers of {take} in {first}:{last}, got "
                    f"{a if isinstance(frames, int) else f'{a}:{b}'}")


def parameters_text(parameters: Mapping) -> str:
    """:func:`settings_text` of a solve's ``ShapeCurves.parameters`` (the counts of its
    per-shape and per-marker options)."""
    p = parameters
    return settings_text(p["ridge"], p["smooth"], p["sparsity"], f"{p['lower']:g}:{p['upper']:g}",
                         excluded=len(p.get("exclude", ())), reweighted=len(p.get("marker_weights", {})),
                         own_bounds=len(p.get("shape_bounds", {})), exclusive=len(p.get("exclusive", ())),
                         own_ridge=len(p.get("shape_ridge", {})))


def calibration_text(calibration: Mapping) -> str:
    """A solve's ``calibration`` in one line, as ``mimika solve`` and a job's report print it:
    ``calibrated on frame 12: its markers sit 1.84 mm RMS from the rig's rest (largest 4.10 mm,
    Nose)``."""
    c = calibration
    f = c["frame"]
    on = "the given neutral" if f is None else f"frame {f}" if isinstance(f, int) else f"frames {f[0]}:{f[1]}"
    return (f"calibrated on {on}: its markers sit {c['offset_rms_mm']:.2f} mm RMS from the rig's rest "
            f"(largest {c['offset_max_mm']:.2f} mm, {c['offset_max_marker']})")


def marker_basis(rig: Rig, shapes: ExampleShapes) -> np.ndarray:
    """(3m, S): column ``s`` is shape ``s``'s displacement at the rig's rest markers, flattened
    marker by marker (x, y, z). Checks that the shapes belong to the rig's mesh."""
    d = marker_displacements(rig, _check_shapes(rig, shapes))  # (S, m, 3)
    return d.reshape(d.shape[0], -1).T


def shape_points(shapes: ExampleShapes, weights) -> np.ndarray:
    """The blendshape rig's vertices: ``neutral + sum_s w_s delta_s``, (n, 3) for (S,) weights or
    (F, n, 3) for (F, S). A NaN weight row gives a NaN frame."""
    w = np.asarray(weights, dtype=np.float64)
    one = w.ndim == 1
    w2 = np.atleast_2d(w)
    if w2.ndim != 2 or w2.shape[1] != shapes.n_shapes:
        raise RigError(f"weights must be (S,) or (F, S) with S = {shapes.n_shapes} shapes, got shape {w.shape}")
    n = shapes.neutral.shape[0]
    pts = (w2 @ shapes.deltas.reshape(shapes.n_shapes, -1)).reshape(-1, n, 3) + shapes.neutral
    return pts[0] if one else pts


def check_solve_options(ridge=DEFAULT_SOLVE_RIDGE, smooth=DEFAULT_SOLVE_SMOOTH, sparsity=DEFAULT_SOLVE_SPARSITY,
                        lower=0.0, upper=1.0, *, error: type[Exception] = RigError, key=None) -> dict:
    """:func:`solve_shapes`' options checked, as floats: ``ridge`` > 0; ``smooth``, ``sparsity``
    >= 0 and finite; ``lower < upper``, each a number or +-inf; ``sparsity`` only with ``lower >= 0``.
    ``key(name)`` names an option in a message (a job file's key); ``error`` is raised."""
    name = key or (lambda k: k)
    p = {
        "ridge": check_solve_ridge(ridge, name=name("ridge"), error=error),
        "smooth": check_magnitude(check_positive(smooth, name=name("smooth"), error=error, zero=True),
                                  name=name("smooth"), maximum=MAX_SOLVE_WEIGHT, error=error),
        "sparsity": check_magnitude(check_positive(sparsity, name=name("sparsity"), error=error, zero=True),
                                    name=name("sparsity"), maximum=MAX_SOLVE_WEIGHT, error=error),
    }
    for k, v in (("lower", lower), ("upper", upper)):
        p[k] = as_float(v) if is_number(v) else float("nan")
        if np.isnan(p[k]):
            raise error(f"{name(k)} must be a number (or +-inf), got {short_repr(v)}")
    if not p["lower"] < p["upper"]:
        raise error(f"the weight bounds must have lower < upper, got {name('lower')} {p['lower']:g}, {name('upper')} {p['upper']:g}")
    if p["lower"] > MAX_FORCED_WEIGHT or p["upper"] < -MAX_FORCED_WEIGHT:
        raise error(f"the weight bounds must allow a weight within {MAX_FORCED_WEIGHT:g} of 0 (lower <= {MAX_FORCED_WEIGHT:g}, "
                    f"upper >= {-MAX_FORCED_WEIGHT:g}), got {name('lower')} {p['lower']:g}, {name('upper')} {p['upper']:g}")
    if p["sparsity"] > 0 and p["lower"] < 0:
        raise error(f"{name('sparsity')} (an L1 term on the weights) needs lower >= 0, got {name('lower')} {p['lower']:g}")
    return p


def check_solve_ridge(value, *, name: str = "ridge", error: type[Exception] = RigError) -> float:
    """A ridge of the solve (global or a shape's): a number from ``MIN_SOLVE_WEIGHT`` to
    ``MAX_SOLVE_WEIGHT``, as a float, or a one-line ``error`` naming it ``name``."""
    return check_magnitude(check_positive(value, name=name, error=error), name=name, minimum=MIN_SOLVE_WEIGHT,
                           maximum=MAX_SOLVE_WEIGHT, error=error)


def check_marker_weight(value, *, name: str = "marker weight", error: type[Exception] = RigError) -> float:
    """A marker's relative weight in the solve: 0 (the marker dropped) or a number from
    ``MIN_SOLVE_WEIGHT`` to ``MAX_SOLVE_WEIGHT``, as a float, or a one-line ``error``."""
    return check_magnitude(check_positive(value, name=name, error=error, zero=True), name=name, minimum=MIN_SOLVE_WEIGHT,
                           maximum=MAX_SOLVE_WEIGHT, zero=True, error=error)


def _matching(names: tuple, pat, what: str, error: type[Exception], among: str | None = None) -> np.ndarray:
    """(len(names),) bool: the names shell pattern ``pat`` matches (case-sensitive); a pattern
    that matches none (a typo) is refused, as ``"<what> pattern 'x' matches none of <among>"``."""
    hit = np.array([isinstance(pat, str) and fnmatch.fnmatchcase(n, pat) for n in names], bool)
    if not hit.any():
        raise error(f"{what} pattern {pat!r} matches none of {among or f'the {len(names)} shapes'} "
                    f"({', '.join(names[:4])}, ...)")
    return hit


def excluded_shapes(names, exclude, *, error: type[Exception] = RigError) -> np.ndarray:
    """(S,) bool: the shapes ``exclude`` names, by name or shell pattern (``"eyeLook*"``,
    case-sensitive). A pattern that matches no shape is refused (a typo would exclude nothing),
    and so is excluding every shape."""
    if isinstance(exclude, str):
        exclude = (exclude,)
    pats = tuple(exclude)
    if any(not isinstance(p, str) or not p for p in pats):
        raise error(f"exclude must be shape names or patterns (strings), got {short_repr(list(pats))}")
    names = tuple(names)
    out = np.zeros(len(names), bool)
    for pat in pats:  # a few patterns, not frames or vertices
        out |= _matching(names, pat, "exclude", error)
    if names and out.all():
        raise error(f"exclude must leave at least one shape to solve, got all {len(names)} excluded by {list(pats)}")
    return out


def shape_bound_vectors(names, lower: float, upper: float, shape_bounds, *,
                        error: type[Exception] = RigError) -> tuple[np.ndarray, np.ndarray]:
    """(S,) lower and upper bounds of each shape: ``lower``/``upper`` for every shape, then
    ``shape_bounds`` (shape name or shell pattern -> ``(lo, hi)``, later entries win). Each pair
    needs lo < hi (numbers or +-inf); a pattern that matches no shape is refused."""
    names = tuple(names)
    lo, hi = np.full(len(names), float(lower)), np.full(len(names), float(upper))
    if shape_bounds is None:
        return lo, hi
    if not isinstance(shape_bounds, Mapping):
        raise error(f"shape bounds must map shape names or patterns to (lower, upper) pairs, got "
                    f"{type(shape_bounds).__name__}")
    for pat, pair in shape_bounds.items():  # a few entries, not frames or vertices
        what = f"shape bounds {pat!r}"
        if isinstance(pair, (str, bytes)) or not isinstance(pair, Sequence) or len(pair) != 2:
            raise error(f"{what} must be a (lower, upper) pair, got {short_repr(pair)}")
        a, b = (as_float(v) if is_number(v) else float("nan") for v in pair)
        if np.isnan(a) or np.isnan(b) or not a < b:
            raise error(f"{what} must be two numbers (or +-inf) with lower < upper, got {short_repr(list(pair))}")
        if a > MAX_FORCED_WEIGHT or b < -MAX_FORCED_WEIGHT:
            raise error(f"{what} must allow a weight within {MAX_FORCED_WEIGHT:g} of 0 (lower <= {MAX_FORCED_WEIGHT:g}, "
                        f"upper >= {-MAX_FORCED_WEIGHT:g}), got {short_repr(list(pair))}")
        hit = _matching(names, pat, "shape bounds", error)
        lo[hit], hi[hit] = a, b
    return lo, hi


def exclusive_groups(names, groups, lower=None, upper=None, *, error: type[Exception] = RigError) -> list[np.ndarray]:
    """The shapes of each group of ``groups`` (sequences of shape names or shell patterns) as
    index arrays into ``names``: at most one shape of a group may be non-zero in a frame
    (:func:`solve_shapes`' ``exclusive``). A pattern that matches no shape is refused (a typo), so
    is a group that names fewer than two shapes, and, given the bounds ``lower``/``upper`` (S,),
    a shape whose range leaves out 0 (it could never be the one held at 0)."""
    names = tuple(names)
    if groups is None:
        return []
    if isinstance(groups, (str, bytes)) or not isinstance(groups, Sequence):
        raise error(f"exclusive must be a list of groups of shape names, got {short_repr(groups)}")
    out = []
    for group in groups:  # a few groups, not frames or vertices
        if isinstance(group, (str, bytes)) or not isinstance(group, Sequence) or any(
                not isinstance(p, str) or not p for p in group):
            raise error(f"an exclusive group must be a list of shape names or patterns, got {short_repr(group)}")
        hit = np.zeros(len(names), bool)
        for pat in group:
            hit |= _matching(names, pat, "exclusive", error)
        idx = np.flatnonzero(hit)
        if idx.size < 2:
            raise error(f"an exclusive group needs two or more shapes, got {list(group)}"
                        + (f" naming only {names[idx[0]]!r}" if idx.size else ""))
        if lower is not None and upper is not None:
            bad = idx[(np.asarray(lower)[idx] > 0) | (np.asarray(upper)[idx] < 0)]
            if bad.size:
                k = int(bad[0])
                raise error(f"exclusive shapes must be allowed weight 0 (the losers of a frame are held there), got "
                            f"{names[k]!r} bounded {lower[k]:g}:{upper[k]:g}")
        out.append(idx)
    return out


def _exclusive_losers(W: np.ndarray, groups, pin: np.ndarray) -> np.ndarray:
    """(F, S) bool: in each frame and group with two or more non-zero weights, every one but the
    largest in magnitude (the first on a tie), to be held at 0 from now on. A shape in two groups
    is taken largest first: a member kept beats its non-zero partners, a member that lost beats
    none (``(a, b), (b, c)`` with ``a > b > c``: only ``b`` is held, ``c`` no longer mixes)."""
    new = np.zeros_like(pin)
    if not groups:
        return new
    members = np.unique(np.concatenate(groups))
    partner = np.zeros((members.size, members.size), bool)  # members that share a group
    for cols in groups:  # a few groups
        k = np.searchsorted(members, cols)
        partner[np.ix_(k, k)] = True
    np.fill_diagonal(partner, False)
    a = np.abs(W[:, members])
    order = np.argsort(-a, axis=1, kind="stable")  # largest first, the first member on a tie
    open_ = a > 0  # non-zero and not beaten yet
    lose = np.zeros_like(open_)
    frames = np.arange(W.shape[0])
    for r in range(members.size):  # a loop over the group members, each vectorised over the frames
        k = order[:, r]
        keep = open_[frames, k]  # the largest member left open in each frame is kept ...
        beaten = partner[k] & open_ & keep[:, None]  # ... and beats its open partners
        lose |= beaten
        open_ &= ~beaten
    new[:, members] = lose
    return new & ~pin


def marker_weight_vector(labels, weights, *, error: type[Exception] = RigError) -> np.ndarray:
    """(m,) float: each marker's weight from ``weights`` (label or shell pattern -> number >= 0,
    later entries win; others 1). A pattern that matches no marker, or weights that leave no
    marker with weight > 0, are refused."""
    labels = tuple(labels)
    out = np.ones(len(labels))
    if weights is None:
        return out
    if not isinstance(weights, Mapping):
        raise error(f"marker weights must map marker labels or patterns to numbers, got {type(weights).__name__}")
    for pat, w in weights.items():  # a few entries, not frames or vertices
        v = check_marker_weight(w, name=f"marker weight {pat!r}", error=error)
        out[_matching(labels, pat, "marker weight", error, f"the rig's {len(labels)} markers")] = v
    if not (out > 0).any():
        raise error("marker weights must leave at least one marker with weight > 0, got all 0")
    return out


def shape_ridge_vector(names, ridge: float, shape_ridge, *, error: type[Exception] = RigError) -> np.ndarray:
    """(S,) float: each shape's ridge, ``ridge`` for every shape, then ``shape_ridge`` (shape name
    or shell pattern -> number > 0, later entries win). A pattern that matches no shape is refused."""
    names = tuple(names)
    out = np.full(len(names), float(ridge))
    if shape_ridge is None:
        return out
    if not isinstance(shape_ridge, Mapping):
        raise error(f"shape ridge must map shape names or patterns to numbers > 0, got {type(shape_ridge).__name__}")
    for pat, r in shape_ridge.items():  # a few entries, not frames or vertices
        out[_matching(names, pat, "shape ridge", error)] = check_solve_ridge(r, name=f"shape ridge {pat!r}", error=error)
    return out


def solve_shapes(
    rig: Rig,
    shapes: ExampleShapes,
    take,
    *,
    ridge: float = DEFAULT_SOLVE_RIDGE,
    smooth: float = DEFAULT_SOLVE_SMOOTH,
    sparsity: float = DEFAULT_SOLVE_SPARSITY,
    lower: float = 0.0,
    upper: float = 1.0,
    exclude=(),
    marker_weights=None,
    shape_bounds=None,
    exclusive=None,
    shape_ridge=None,
    neutral=None,
    chunk: int = CHUNK_FRAMES,
    _solver: Mapping | None = None,
) -> ShapeCurves:
    """Solve the shape weights of every frame (module docstring).

    Parameters
    ----------
    rig : Rig
        The rig of the mesh the shapes belong to; its rest markers carry the shapes to the
        markers.
    shapes : ExampleShapes
        The blendshape rig: its neutral is the rig's mesh (within 0.01 mm).
    take : Take, or (m, 3) / (F, m, 3) positions in the rig's label order (mm), F >= 1
        Marker positions in the rig's space (head space for a retargeted take). NaN marks a
        missing marker.
    ridge : float > 0
    smooth, sparsity : float >= 0
    lower, upper : float
        Bounds on every weight (``-inf``/``inf`` for none); ``lower < upper``.
    shape_bounds : mapping of str to (float, float), optional
        Bounds of some shapes instead, by name or shell pattern (``{"jawOpen": (0, 0.8)}``;
        later entries win): an actor's range, or a signed shape (``(-1, 1)``). With
        ``sparsity > 0`` every solved shape's lower bound must be >= 0.
    exclude : sequence of str
        Shapes held at weight 0, by name or shell pattern (``"eyeLook*"``): shapes the markers
        do not capture (eyes, tongue) or that a TD keys by hand. Their curves are 0 in solved
        frames (NaN in unsolved ones); the others are solved without them.
    marker_weights : mapping of str to float, optional
        Relative trust in markers, by label or shell pattern (``{"Chin*": 0.5}``; later entries
        win); others weigh 1. Weight 0 drops a marker from the solve (from ``sigma^2`` too);
        scaling every weight alike changes nothing (``sigma^2`` is weighted likewise). The
        residual stays unweighted, over the markers used.
    exclusive : sequence of sequences of str, optional
        Groups of shapes of which at most one may be non-zero in a frame, by name or shell
        pattern (``[("jawLeft", "jawRight"), ("mouthLeft", "mouthRight")]``): shapes that
        contradict each other, which a least-squares fit mixes to explain noise or a pose the
        shapes lack. Solved in rounds: where a group has two or more non-zero weights in a
        frame, all but the largest are held at 0 in that frame, and the chunks holding new
        zeros are solved again, until no frame has two (``solver["exclusive_rounds"]``,
        ``solver["exclusive_held"]`` the frame-shape weights held). A frame where no marker is
        visible holds none (its weights are NaN; with smoothing they only bridge the gap). Each
        round is the exact optimum with the weights held so far; the whole is a heuristic, not
        the optimum over every choice of winners.
    shape_ridge : mapping of str to float, optional
        The ridge of some shapes instead of ``ridge``, by name or shell pattern
        (``{"cheekPuff": 0.05}``; later entries win; each > 0): a stronger pull toward 0 damps a
        shape that flickers on noise or that the markers barely see; a weaker one lets a shape
        the markers see well reach its full weight.
    neutral : int, (int, int) or (m, 3) array, optional
        The markers' neutral pose, where every shape is at 0 (a calibration): by default the
        rig's rest markers. An int is a file frame number of ``take`` (bare positions count
        from 1); two ints ``(first, last)`` a hold of neutral frames, inclusive, whose mean pose
        it is (each marker over the frames it is seen in: the marker noise averages out); an
        array gives the positions, in the rig's label order and space (mm). Each
        frame's ``b_f`` is then its markers' displacement from this pose, so the actor's neutral
        in this take (markers put on again another day, a rig built from another take's frame)
        solves to 0 rather than to the shapes that explain its offset from the rig's. Every
        marker the solve uses must be seen in it (``marker_weights`` 0 drops one). The
        parameters record it: ``calibration`` holds ``frame`` (the frame, ``[first, last]``,
        or None for an array) and the
        neutral's offset from the rest markers (``offset_rms_mm``, ``offset_max_mm`` and
        ``offset_max_marker``).
    chunk : int
        Frames solved at once (memory); with ``smooth > 0`` each chunk also sees
        ``CONTEXT_REACHES * sqrt(smooth / ridge)`` frames either side (the smallest ridge's).

    Raises
    ------
    RigError
        Shapes of another mesh, positions of the wrong shape, bad parameters.
    """
    params = check_solve_options(ridge, smooth, sparsity, lower, upper)
    _solver = dict(_solver or {})  # tests only: full_rounds, max_rounds
    chunk = check_whole(chunk, name="chunk", minimum=1, error=RigError)
    off = excluded_shapes(shapes.names, exclude)
    lo_all, hi_all = shape_bound_vectors(shapes.names, params["lower"], params["upper"], shape_bounds)
    ridge_all = shape_ridge_vector(shapes.names, params["ridge"], shape_ridge)
    if params["sparsity"] > 0 and (lo_all[~off] < 0).any():
        k = int(np.flatnonzero(~off & (lo_all < 0))[0])
        raise RigError(f"sparsity (an L1 term on the weights) needs every lower bound >= 0, got {shapes.names[k]!r} "
                       f"bounded {lo_all[k]:g}:{hi_all[k]:g}")
    groups_all = exclusive_groups(shapes.names, exclusive, lo_all, hi_all)
    col = np.cumsum(~off) - 1  # each solved shape's column among the solved ones
    groups = [col[g[~off[g]]] for g in groups_all]
    groups = [g for g in groups if g.size >= 2]  # excluded shapes are 0 already
    A_all = marker_basis(rig, shapes)  # (3m, S)
    A = A_all[:, ~off]  # the shapes solved for
    pos, rate, first = marker_positions(rig, take)
    wm = marker_weight_vector(rig.labels, marker_weights)  # (m,) relative trust in each marker
    zero, calibration = _neutral_pose(rig, pos, first, neutral, wm)
    b, bw, vis = _marker_data(zero, pos, wm)
    n_frames, m = vis.shape
    S = A.shape[1]
    seen = np.repeat(wm, 3) @ (A * A)  # (S,) each shape's (weighted) squared marker motion at weight 1
    moving = seen > 1e-12 * seen.max(initial=0.0)
    if not moving.any():
        raise RigError("the shapes move none of the rig's markers, so no weight can be solved from them")
    sigma2 = float(seen[moving].mean())  # shapes the markers cannot see do not dilute the regularisers
    # smooth is defined at SMOOTH_RATE_HZ: the same time span at any rate (the frame-difference
    # penalty over the data term scales as 1/rate^2); bare positions are taken at that rate
    smooth = params["smooth"] * ((rate or SMOOTH_RATE_HZ) / SMOOTH_RATE_HZ) ** 2
    gram = np.einsum("jcs,jct->jst", A.reshape(m, 3, S), A.reshape(m, 3, S)).reshape(m, S * S)  # per marker
    W = np.empty((n_frames, S))
    rounds = []
    ridge_vec = ridge_all[~off]  # (S,) each solved shape's ridge
    # a scalar where every shape has the global ridge: the solve is bit for bit the one without shape_ridge
    ridge_arg = params["ridge"] if (ridge_vec == params["ridge"]).all() else ridge_vec
    ctx = min(n_frames, math.ceil(CONTEXT_REACHES * math.sqrt(smooth / float(ridge_vec.min(initial=params["ridge"]))))) \
        if smooth > 0 else 0
    spans = [(start, min(start + chunk, n_frames)) for start in range(0, n_frames, chunk)]
    pin = np.zeros((n_frames, S), bool)  # weights held at 0 by the exclusive groups
    new = np.ones((n_frames, S), bool)  # the first round solves every chunk
    exclusive_rounds = -1
    W_ctx = np.zeros((n_frames, S)) if groups else None  # the last solution of every frame, context too
    solved = vis.any(axis=1)
    while new.any():  # one pass without exclusive groups
        exclusive_rounds += 1
        for start, stop in spans:  # a few chunks per take: each is one vectorised solve
            a, z = max(0, start - ctx), min(n_frames, stop + ctx)
            if not new[a:z].any():
                continue  # nothing newly held within its reach: its solution stands
            H = ((vis[a:z] * wm) @ gram).reshape(z - a, S, S)
            c = bw[a:z] @ A - params["sparsity"] * sigma2
            # one BLAS thread: LAPACK's banded Cholesky (smooth > 0) is 5x faster so on an idle 2-core
            # machine and 20x under load, where OpenBLAS's spinning threads fight other work
            with threadpool_limits(limits=1, user_api="blas"):
                X, r = _box_qp(H, c, sigma2 * ridge_arg, sigma2 * smooth, lo_all[~off], hi_all[~off],
                               pin=pin[a:z], start=None if exclusive_rounds == 0 else W_ctx[a:z], **_solver)
            W[start:stop] = X[start - a : stop - a]
            if groups:
                W_ctx[a:z] = np.where(np.arange(a, z)[:, None] < start, W_ctx[a:z], X)  # the next round's start
            rounds.append(r)
        # a frame no marker sees holds nothing: its weights are NaN, the smoothing's bridge across a gap
        new = _exclusive_losers(W, groups, pin) & solved[:, None] if groups else np.zeros_like(new)
        pin |= new
    residual, n_vis = _residual(W, A, b, vis)
    W_all = np.zeros((n_frames, len(shapes.names)))
    W_all[:, ~off] = W
    W_all[n_vis == 0] = np.nan
    admm = [r for r in rounds if r < 0]
    converged = all(r != -2 for r in rounds)
    if not converged:
        warnings.warn("the shape solve's ADMM fallback stopped before its tolerance; the weights are near, not at, "
                      "the optimum (a larger ridge or less smoothing conditions the problem better)", MimikaWarning, stacklevel=2)
    solver = {"active_set_rounds": max((r for r in rounds if r > 0), default=0), "admm": bool(admm), "converged": converged,
              "chunks": len(spans), "context_frames": ctx}
    if groups_all:
        params["exclusive"] = [[shapes.names[k] for k in g] for g in groups_all]
        solver["exclusive_rounds"] = exclusive_rounds
        solver["exclusive_held"] = int(pin.sum())
    if off.any():
        params["exclude"] = [n for n, o in zip(shapes.names, off) if o]
    if marker_weights:
        params["marker_weights"] = {lab: float(w) for lab, w in zip(rig.labels, wm) if w != 1.0}
    own_ridge = ~off & (ridge_all != params["ridge"])
    if own_ridge.any():
        params["shape_ridge"] = {n: float(ridge_all[k]) for k, n in enumerate(shapes.names) if own_ridge[k]}
    own = ~off & ((lo_all != params["lower"]) | (hi_all != params["upper"]))
    if own.any():
        params["shape_bounds"] = {n: [float(lo_all[k]), float(hi_all[k])] for k, n in enumerate(shapes.names) if own[k]}
    if calibration is not None:
        params["calibration"] = calibration
    return ShapeCurves(shapes.names, W_all, residual, n_vis, rate, first, params, solver)


def _neutral_pose(rig: Rig, pos: np.ndarray, first: int, neutral, wm: np.ndarray):
    """The (m, 3) pose every shape is 0 at (``solve_shapes``' ``neutral``: the rig's rest
    markers by default) and its ``calibration`` record (None by default)."""
    if neutral is None:
        return rig.rest_markers, None
    n = len(pos)
    span = None
    if is_number(neutral):
        span = (neutral, neutral)
    elif isinstance(neutral, (tuple, list)) and len(neutral) == 2 and all(is_number(v) for v in neutral):
        span = tuple(neutral)
    if span is not None:
        a, b = span
        if not (is_whole(a) and is_whole(b)) or not first <= int(a) <= int(b) < first + n:
            raise RigError(f"neutral must be a frame number of the take in {first}:{first + n - 1} (or a range of "
                           f"them, first <= last), got {short_repr(neutral)}")
        a, b = int(a), int(b)
        frame = a if a == b else [a, b]
        hold = pos[a - first : b - first + 1]
        seen = np.isfinite(hold).all(axis=2)  # (k, m)
        count = seen.sum(axis=0)[:, None]  # a marker seen in none of the frames is missing (said below)
        total = np.where(seen[:, :, None], hold, 0.0).sum(axis=0)
        zero = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    else:
        frame = None
        try:
            zero = np.array(neutral, dtype=np.float64)
        except (TypeError, ValueError):
            raise RigError(f"neutral must be a frame number or ({len(rig.labels)}, 3) marker positions, "
                           f"got {short_repr(neutral)}") from None
        if zero.shape != rig.rest_markers.shape:
            raise RigError(f"neutral positions must be ({len(rig.labels)}, 3), one per rig marker in its label order, "
                           f"got shape {zero.shape}")
        if np.isinf(zero).any():
            raise RigError(f"neutral positions must be finite or NaN (missing), got {int(np.isinf(zero).sum())} infinite values")
    unseen = (~np.isfinite(zero).all(axis=1)) & (wm > 0)
    if unseen.any():
        names = [rig.labels[k] for k in np.flatnonzero(unseen)]
        where = ("the neutral" if frame is None else f"the neutral frame {frame}" if isinstance(frame, int)
                 else f"at least one of the neutral frames {frame[0]}:{frame[1]}")
        raise RigError(f"every marker the solve uses must be seen in {where}, got {len(names)} missing: "
                       f"{', '.join(names[:8])}{' ...' if len(names) > 8 else ''} (fill the gap, pick another frame, "
                       "or drop the marker with a marker weight of 0)")
    off = np.linalg.norm(zero - rig.rest_markers, axis=1)
    used = np.flatnonzero(wm > 0)
    worst = int(used[np.argmax(off[used])])
    calibration = {"frame": frame, "offset_rms_mm": float(np.sqrt(np.mean(off[used] ** 2))),
                   "offset_max_mm": float(off[worst]), "offset_max_marker": rig.labels[worst]}
    return np.where(np.isfinite(zero), zero, rig.rest_markers), calibration


def _marker_data(zero: np.ndarray, pos: np.ndarray, wm: np.ndarray):
    """The data term's inputs: ``b`` (F, 3m) the markers' displacement from ``zero`` (the
    neutral pose; 0 where not used), ``bw`` the same weighted by ``wm``, and ``vis`` (F, m) the
    markers each frame uses (visible, weight > 0)."""
    b = pos - zero
    vis = np.isfinite(b).all(axis=2) & (wm > 0)
    b = np.where(vis[:, :, None], b, 0.0)
    n = len(b)
    return b.reshape(n, -1), (b * wm[:, None]).reshape(n, -1), vis


def _residual(W: np.ndarray, A: np.ndarray, b: np.ndarray, vis: np.ndarray):
    """(F,) RMS distance (mm) between the used markers and where ``W`` puts them (NaN where a
    frame used none), and (F,) how many markers each frame used."""
    n, m = vis.shape
    sq = np.where(vis, ((W @ A.T - b).reshape(n, m, 3) ** 2).sum(axis=2), 0.0).sum(axis=1)
    n_vis = vis.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n_vis == 0, np.nan, np.sqrt(sq / np.maximum(n_vis, 1))), n_vis


# --------------------------------------------------------------------------- the box-constrained QP
def _matvec(H, X, ridge, smooth):
    """K x for the take's system: per-frame Gram, ridge, and the frame-difference Laplacian."""
    y = np.einsum("fst,ft->fs", H, X) + ridge * X
    if smooth and X.shape[0] > 1:
        d = np.diff(X, axis=0)
        y[:-1] -= smooth * d
        y[1:] += smooth * d
    return y


def _band(H, ridge, smooth):
    """The whole system K in LAPACK's upper band storage, bandwidth S (one frame's shapes):
    ``ab[S + i - j, j] = K[i, j]`` for frame-major ``i = f S + s``."""
    F, S, _ = H.shape
    ab = np.zeros((S + 1, F * S))
    i, j = np.triu_indices(S)
    col = (np.arange(F)[:, None] * S + j).ravel()
    ab[np.broadcast_to(S - (j - i), (F, i.size)).ravel(), col] = H[:, i, j].ravel()
    diag = np.full((F, S), ridge)
    if smooth and F > 1:
        deg = np.full(F, 2.0)
        deg[[0, -1]] = 1.0
        diag += smooth * deg[:, None]
        ab[0, S:] = -smooth
    ab[S] += diag.ravel()
    return ab


def _restricted(ab, free):
    """``ab`` with the fixed weights' rows and columns replaced by the identity."""
    S = ab.shape[0] - 1
    fr = free.ravel().astype(np.float64)
    out = ab * fr  # column j
    for k in range(S):  # row k holds K[j - (S - k), j]: the row's weight too (a loop over shapes, not frames)
        o = S - k
        out[k, o:] *= fr[:-o]
        out[k, :o] = 0.0
    out[S] = ab[S] * fr + (1.0 - fr)
    return out


def _box_qp(H, c, ridge, smooth, lo, hi, *, pin=None, start=None, full_rounds: int = FULL_UPDATE_ROUNDS,
            max_rounds: int | None = None):
    """argmin 1/2 x'Kx - c'x subject to lo <= x <= hi, K = blockdiag(H_f + diag(ridge)) + smooth L
    (``ridge`` a number, or (S,) one per shape),
    and x = 0 where ``pin`` (F, S) is set (lo <= 0 <= hi there). ``start`` (F, S), a solution of
    a nearby problem, gives the first active sets (the weights at its bounds).

    Returns the weights and the rounds taken (-1: ADMM finished it, -2: ADMM stopped short of
    its tolerance). Without smoothing the
    frames are independent: a round solves only the frames whose sets changed, one small dense
    system each; with it, one banded system over all frames.
    """
    F, S, _ = H.shape
    max_rounds = full_rounds + 4 * S if max_rounds is None else max_rounds
    coupled = bool(smooth) and F > 1
    ab = _band(H, ridge, smooth) if coupled else None
    at_lo = np.zeros((F, S), bool)
    at_hi = np.zeros((F, S), bool)
    pin = np.zeros((F, S), bool) if pin is None else pin
    if start is not None:
        at_lo = ~pin & (start <= lo)
        at_hi = ~pin & ~at_lo & (start >= hi)
    X = np.zeros((F, S))
    todo = np.ones(F, bool)  # frames to solve this round
    scale = max(float(np.abs(c).max(initial=0.0)), float(np.max(ridge)))
    tol = 1e-12 * scale  # on the multipliers (mm^2 per unit weight)
    xtol = 1e-10  # on the weights: a free weight this close to its bound stays free
    eye = np.eye(S, dtype=bool)
    for rounds in range(max_rounds):
        fixed = at_lo | at_hi | pin  # a pinned weight is fixed at 0, never at a bound, never released
        xf = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
        if coupled:
            rhs = np.where(fixed, xf, c - _matvec(H, xf, ridge, smooth))
            X = sla.solveh_banded(_restricted(ab, ~fixed), rhs.ravel(), check_finite=False).reshape(F, S)
        else:
            fx, fr = fixed[todo], ~fixed[todo]
            K = H[todo] + ridge * eye
            rhs = np.where(fx, xf[todo], c[todo] - np.einsum("fst,ft->fs", K, xf[todo]))
            K = np.where(fr[:, :, None] & fr[:, None, :], K, 0.0) + (fx[:, :, None] & eye)
            X[todo] = np.linalg.solve(K, rhs[:, :, None])[:, :, 0]
        g = _matvec(H, X, ridge, smooth) - c  # the KKT multipliers on the fixed weights
        new_lo = (~fixed & (X < lo - xtol)) | (at_lo & (g > -tol))
        new_hi = (~fixed & (X > hi + xtol)) | (at_hi & (g < tol))
        change = (new_lo != at_lo) | (new_hi != at_hi)
        if not change.any():
            return np.clip(X, lo, hi), rounds + 1
        if rounds >= full_rounds:  # Murty's least-index rule, frame by frame: finite where frames are independent
            first = change & (np.cumsum(change, axis=1) == 1)
            new_lo, new_hi = np.where(first, new_lo, at_lo), np.where(first, new_hi, at_hi)
        at_lo, at_hi = new_lo, new_hi & ~new_lo
        todo = np.ones(F, bool) if coupled else change.any(axis=1)
    lo, hi = np.where(pin, 0.0, lo), np.where(pin, 0.0, hi)
    Z, ok = _admm(H, c, ridge, smooth, lo, hi, np.clip(X, lo, hi), g)
    return Z, (-1 if ok else -2)


def _admm(H, c, ridge, smooth, lo, hi, Z, g, *, rounds: int = 5000, rtol: float = 1e-10):
    """ADMM on the same system (always converges; the active-set method's fallback), started
    from the last active-set iterate ``Z`` and its multipliers ``g``."""
    F, S, _ = H.shape
    rho = max(float(np.mean(np.trace(H, axis1=1, axis2=2))) / S, float(np.max(ridge)), 1e-12)
    cb = sla.cholesky_banded(_band(H, ridge + rho, smooth), check_finite=False)
    U = -g / rho
    for _ in range(rounds):
        X = sla.cho_solve_banded((cb, False), (c + rho * (Z - U)).ravel(), check_finite=False).reshape(F, S)
        Z_old = Z
        Z = np.clip(X + U, lo, hi)
        U += X - Z
        big = max(1.0, float(np.abs(Z).max()))
        if np.abs(X - Z).max() <= rtol * big and np.abs(Z - Z_old).max() <= rtol * big:
            return Z, True
    return Z, False
