"""The plain-data records that flow through the engine (METHOD.md §1).

Records are frozen after construction, validated on construction, and hold read-only arrays
and read-only mappings (:mod:`mimika.engine._readonly`).
Readers in :mod:`mimika.io` build them from files; the engine computes on them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from mimika.engine._checks import case_hint, frozen_array, is_whole, unique_labels
from mimika.engine._readonly import ReadOnlyDict
from mimika.errors import LayoutError, RecordError

__all__ = ["Take", "MarkerLayout", "Fiducials", "ExampleShapes", "FIDUCIAL_NAMES", "DEFAULT_SEPARATIONS"]

#: The fiducial names the engine knows (METHOD.md §3). L and R are the subject's left and
#: right; the subject's left is +X.
FIDUCIAL_NAMES: tuple[str, ...] = (
    "pronasale",
    "nasion",
    "subnasale",
    "endocanthion_L",
    "endocanthion_R",
    "exocanthion_L",
    "exocanthion_R",
    "alare_L",
    "alare_R",
    "cheilion_L",
    "cheilion_R",
    "labrale_superius",
    "labrale_inferius",
    "pogonion",
)

#: Group pairs that no marker triangle may join (METHOD.md §5): lips and eyelids.
DEFAULT_SEPARATIONS: tuple[tuple[str, str], ...] = (
    ("upper_lip", "lower_lip"),
    ("upper_eyelid_L", "lower_eyelid_L"),
    ("upper_eyelid_R", "lower_eyelid_R"),
)


@dataclass(frozen=True, slots=True, eq=False)
class Take:
    """Marker trajectories of one capture.

    Attributes
    ----------
    labels : tuple of str, length m
        Marker labels, unique, in column order.
    positions : (F, m, 3) float64, mm
        Marker positions; a missing sample is NaN in all three coordinates, never 0.
    rate : float
        Sampling rate in Hz (> 0).
    first_frame : int
        The file's number of the first frame (C3D header ``first_frame``, 1-based as stored
        in the file; the CSV ``Frame`` column). Frame ``first_frame + i`` is ``positions[i]``.
    residuals : (F, m) float64 or None
        Per-sample residuals where the source has them; NaN where the sample is missing.
    units : str
        Always ``"mm"`` inside the engine; readers convert.
    source : str or None
        Where the take came from (a path), for provenance.
    """

    labels: tuple[str, ...]
    positions: np.ndarray
    rate: float
    first_frame: int = 1
    residuals: np.ndarray | None = None
    units: str = "mm"
    source: str | None = None

    def __post_init__(self) -> None:
        labels = unique_labels(self.labels)
        if not labels:
            raise RecordError("a take must have at least one marker, got 0")
        pos = frozen_array(self.positions, name="positions", dtype=np.float64, shape=(None, len(labels), 3))
        if pos.shape[0] == 0:
            raise RecordError("a take must have at least one frame, got 0")
        if np.isinf(pos).any():
            raise RecordError("positions must be finite or NaN, got infinite values")
        # A sample is missing as a whole: a NaN in one coordinate makes all three NaN.
        bad = np.isnan(pos).any(axis=-1)
        if bad.any() and not np.isnan(pos[bad]).all():
            pos = pos.copy()
            pos[bad] = np.nan
            pos.setflags(write=False)
        try:
            rate = float(self.rate)
        except (TypeError, ValueError):
            raise RecordError(f"rate must be a number in Hz, got {self.rate!r}") from None
        if not np.isfinite(rate) or rate <= 0:
            raise RecordError(f"rate must be a positive number of Hz, got {self.rate!r}")
        if self.units != "mm":
            raise RecordError(f"takes are held in mm inside the engine, got units {self.units!r}")
        res = None
        if self.residuals is not None:
            res = frozen_array(self.residuals, name="residuals", dtype=np.float64, shape=pos.shape[:2])
            gone = np.isnan(pos[..., 0]) & ~np.isnan(res)
            if gone.any():  # a missing sample has no residual (e.g. after take.replace(positions=...))
                res = res.copy()
                res[gone] = np.nan
                res.setflags(write=False)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "rate", rate)
        if not is_whole(self.first_frame):
            raise RecordError(f"first_frame must be a whole frame number, got {self.first_frame!r}")
        object.__setattr__(self, "first_frame", int(self.first_frame))
        object.__setattr__(self, "residuals", res)

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_markers(self) -> int:
        return len(self.labels)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last sample."""
        return (self.n_frames - 1) / self.rate

    @property
    def times(self) -> np.ndarray:
        """(F,) float64 seconds of each sample, starting at 0."""
        return np.arange(self.n_frames, dtype=np.float64) / self.rate

    @property
    def frames(self) -> np.ndarray:
        """(F,) int64 file frame numbers."""
        return np.arange(self.n_frames, dtype=np.int64) + self.first_frame

    @property
    def missing(self) -> np.ndarray:
        """(F, m) bool, True where a sample is missing."""
        return np.isnan(self.positions[..., 0])

    def index(self, label: str) -> int:
        """Column of ``label``; a clear error names the known labels when it is absent."""
        try:
            return self.labels.index(label)
        except ValueError:
            raise RecordError(f"marker {label!r} is not in the take; it has {list(self.labels)}") from None

    def select(self, labels) -> np.ndarray:
        """(F, len(labels), 3) positions of the named markers, in the given order."""
        return self.positions[:, [self.index(lab) for lab in labels]]

    def replace(self, **changes) -> "Take":
        """A new take with some fields changed (the record itself is immutable)."""
        return dataclasses.replace(self, **changes)

    def clip(self, first: int | None = None, last: int | None = None) -> "Take":
        """The frames ``first..last`` (file frame numbers, both included, as ``--frames A:B``; None:
        the take's own end), residuals with them, numbered as they were (``first_frame`` =
        ``first``). A range that leaves the take, runs backwards or is not whole numbers is a
        :class:`RecordError`."""
        lo, hi = self.first_frame, self.first_frame + self.n_frames - 1
        a = lo if first is None else first
        b = hi if last is None else last
        for name, v in (("first", a), ("last", b)):
            if not is_whole(v):
                raise RecordError(f"clip's {name} frame must be a whole number, got {v!r}")
        a, b = int(a), int(b)
        if not lo <= a <= b <= hi:
            raise RecordError(f"clip must name frames of the take ({lo}..{hi}), first <= last, got {a}..{b}")
        rows = slice(a - lo, b - lo + 1)
        return dataclasses.replace(self, positions=self.positions[rows], first_frame=a,
                                   residuals=None if self.residuals is None else self.residuals[rows])


@dataclass(frozen=True, slots=True)
class MarkerLayout:
    """Which marker sits where (METHOD.md §1): fiducials, groups, rigid markers, triangles.

    Attributes
    ----------
    labels : tuple of str
        Every marker the layout knows, in file order.
    fiducials : mapping label -> fiducial name
        The markers that sit on an anthropometric fiducial (names from :data:`FIDUCIAL_NAMES`).
        Read-only, as ``groups`` (a dict whose mutators raise ``TypeError``; ``.copy()`` is an
        editable dict).
    groups : mapping group name -> tuple of labels
        Marker groups, e.g. ``upper_lip``, ``lower_lip``, ``upper_eyelid_L``, ``rigid``, ``brows``.
        The group ``rigid`` names the markers used for head stabilisation.
    separations : tuple of (group, group)
        Pairs of groups that no marker triangle may join (lips, eyelids).
    triangles : tuple of (label, label, label) or None
        A hand-made marker triangulation, or None for the automatic one.
    name : str
        A human-readable name for reports.
    """

    labels: tuple[str, ...]
    fiducials: Mapping[str, str] = field(default_factory=dict)
    groups: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    separations: tuple[tuple[str, str], ...] = DEFAULT_SEPARATIONS
    triangles: tuple[tuple[str, str, str], ...] | None = None
    name: str = "layout"

    def __post_init__(self) -> None:
        try:
            labels = unique_labels(self.labels, name="layout labels")
        except RecordError as exc:
            raise LayoutError(str(exc)) from None
        if not labels:
            raise LayoutError("a marker layout must name at least one marker, got 0")
        known = set(labels)
        try:
            fid = dict(self.fiducials or {})
        except (TypeError, ValueError):
            raise LayoutError(f"fiducials must map marker labels to fiducial names, got {self.fiducials!r:.60}") from None
        for lab, name in fid.items():
            if lab not in known:
                raise LayoutError(f"fiducial marker {lab!r} is not a layout marker")
            if name not in FIDUCIAL_NAMES:
                raise LayoutError(f"fiducial of {lab!r} must be one of {list(FIDUCIAL_NAMES)}, got {name!r}")
        names = list(fid.values())
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise LayoutError(f"each fiducial may carry one marker, got several on {dup}")
        groups: dict[str, tuple[str, ...]] = {}
        try:
            items = dict(self.groups or {}).items()
            seps_in = tuple(self.separations or ())
        except (TypeError, ValueError):
            raise LayoutError(f"groups must map names to marker lists and separations be pairs of group names, got "
                              f"{self.groups!r:.60} and {self.separations!r:.60}") from None
        for g, members in items:
            if isinstance(members, str):
                raise LayoutError(f"group {g!r} must list marker labels, got one string {members!r}")
            members = tuple(members)
            unknown = [lab for lab in members if lab not in known]
            if unknown:
                raise LayoutError(f"group {g!r} names markers not in the layout: {unknown}")
            groups[str(g)] = members
        bad = [s for s in seps_in if isinstance(s, str) or len(tuple(s)) != 2]
        if bad:
            raise LayoutError(f"each separation must be a pair of group names, got {bad[0]!r}")
        seps = tuple((str(a), str(b)) for a, b in seps_in)
        tris = None
        if self.triangles is not None:
            tris = tuple(tuple(t) for t in self.triangles)
            for t in tris:
                if len(t) != 3 or len(set(t)) != 3:
                    raise LayoutError(f"a layout triangle must name three different markers, got {list(t)}")
                unknown = [lab for lab in t if lab not in known]
                if unknown:
                    raise LayoutError(f"triangle {list(t)} names markers not in the layout: {unknown}")
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "fiducials", ReadOnlyDict(fid))
        object.__setattr__(self, "groups", ReadOnlyDict(groups))
        object.__setattr__(self, "separations", seps)
        object.__setattr__(self, "triangles", tris)

    @property
    def rigid(self) -> tuple[str, ...]:
        """The markers used for head stabilisation (the group ``rigid``)."""
        return self.groups.get("rigid", ())

    def group_of(self, label: str) -> tuple[str, ...]:
        """Names of the groups that contain ``label``."""
        return tuple(g for g, members in self.groups.items() if label in members)

    def marker_on(self, fiducial: str) -> str | None:
        """Label of the marker on ``fiducial``, or None."""
        for lab, name in self.fiducials.items():
            if name == fiducial:
                return lab
        return None

    def check_take(self, take_labels) -> None:
        """Raise :class:`LayoutError` naming the layout markers that a take lacks."""
        missing = [lab for lab in self.labels if lab not in set(take_labels)]
        if missing:
            raise LayoutError(f"the take lacks layout markers {missing}{case_hint(missing, take_labels)}")


@dataclass(frozen=True, slots=True, eq=False)
class Fiducials:
    """Named surface points on a mesh (METHOD.md §1, §3).

    Attributes
    ----------
    names : tuple of str, length k
    points : (k, 3) float64, mm
    faces : (k,) int64
        Face index of each point on its mesh (-1 where not snapped to a mesh).
    barycentric : (k, 3) float64
        Barycentric coordinates of each point in its face.
    confidence : (k,) float64 in [0, 1]
        1 for a point given by hand; the detector's confidence otherwise.
    """

    names: tuple[str, ...]
    points: np.ndarray
    faces: np.ndarray | None = None
    barycentric: np.ndarray | None = None
    confidence: np.ndarray | None = None

    def __post_init__(self) -> None:
        names = unique_labels(self.names, name="fiducial names")
        k = len(names)
        pts = frozen_array(self.points, name="fiducial points", dtype=np.float64, shape=(k, 3), allow_nan=False)
        faces = np.full(k, -1) if self.faces is None else self.faces
        bary = np.full((k, 3), np.nan) if self.barycentric is None else self.barycentric
        conf = np.ones(k) if self.confidence is None else self.confidence
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "faces", frozen_array(faces, name="fiducial faces", dtype=np.int64, shape=(k,)))
        object.__setattr__(self, "barycentric", frozen_array(bary, name="fiducial barycentric", dtype=np.float64, shape=(k, 3)))
        object.__setattr__(self, "confidence", frozen_array(conf, name="fiducial confidence", dtype=np.float64, shape=(k,)))

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.points[self.names.index(name)]
        except ValueError:
            raise KeyError(f"no fiducial {name!r}; have {list(self.names)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self):
        return iter(self.names)

    def as_dict(self) -> dict[str, np.ndarray]:
        return {n: self.points[i] for i, n in enumerate(self.names)}


@dataclass(frozen=True, slots=True, eq=False)
class ExampleShapes:
    """Example poses of one mesh: its neutral and S posed copies with the same vertices.

    What a studio has for an actor besides the take: FACS scans brought into one topology, or
    the shapes of a blendshape rig. :func:`mimika.engine.train_rig` fits a rig's weights to them.

    Attributes
    ----------
    neutral : (n, 3) float64, mm
        The rest mesh's vertices, in the vertex order and head space of the mesh the rig is
        built on.
    deltas : (S, n, 3) float64, mm
        Each example's vertex displacement from ``neutral``. Finite: a missing vertex has no
        meaning for a training example, so NaN is refused rather than read as 0.
    names : tuple of str, length S
    """

    neutral: np.ndarray
    deltas: np.ndarray
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        neutral = frozen_array(self.neutral, name="shapes neutral", dtype=np.float64, shape=(None, 3), allow_nan=False)
        n = neutral.shape[0]
        deltas = frozen_array(self.deltas, name="shape deltas", dtype=np.float64, shape=(None, n, 3), allow_nan=False)
        if deltas.shape[0] < 1:
            raise RecordError("example shapes must hold at least one shape, got 0")
        names = unique_labels(self.names, name="shape names")
        if len(names) != deltas.shape[0]:
            raise RecordError(f"shape names must number the {deltas.shape[0]} shapes, got {len(names)}")
        object.__setattr__(self, "neutral", neutral)
        object.__setattr__(self, "deltas", deltas)
        object.__setattr__(self, "names", names)

    @property
    def n_shapes(self) -> int:
        return int(self.deltas.shape[0])

    def subset(self, index) -> "ExampleShapes":
        """The shapes at ``index`` (ints or a bool mask), for hold-out checks."""
        sel = np.asarray(index)
        if sel.dtype == bool and sel.shape != (self.n_shapes,):
            raise RecordError(f"a shape mask must be ({self.n_shapes},), got {sel.shape}")
        if sel.dtype != bool:
            if sel.ndim != 1 or sel.dtype.kind not in "iu" or sel.size == 0:
                raise RecordError(f"shape indices must be a non-empty 1-D list of ints, got {index!r}")
            if sel.min() < -self.n_shapes or sel.max() >= self.n_shapes:
                raise RecordError(f"shape indices must lie in [-{self.n_shapes}, {self.n_shapes}), got {sel.tolist()}")
        idx = np.arange(self.n_shapes)[sel]
        if idx.size == 0:
            raise RecordError("a shape subset needs at least one shape, got an empty mask")
        return ExampleShapes(self.neutral, self.deltas[idx], tuple(self.names[i] for i in np.atleast_1d(idx)))
