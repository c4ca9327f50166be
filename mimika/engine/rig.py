"""The ``Rig`` record: everything computed for one mesh and one marker set (METHOD.md §1).

A rig is plain data. :func:`mimika.engine.build_rig` computes one; :func:`mimika.engine.deform`
runs Eq. 8 with it. It is saved as one ``.npz`` (no pickle) and loaded with checks that it
fits the mesh and the markers it is used with.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from mimika._atomic import atomic_path
from mimika.engine._checks import case_hint, frozen_array, unique_labels
from mimika.engine._readonly import read_only
from mimika.errors import NPZ_READ_ERRORS, RecordError, RigError

__all__ = ["Rig", "mesh_hash", "RIG_FORMAT", "N_INFLUENCES"]

#: Format tag written into every rig file; bump on incompatible changes.
RIG_FORMAT = "mimika-rig/2"
#: The tag of a rig with a neck blend (``body_weight`` and ``neck_pivot`` members): a reader
#: of /2 alone would drop the blend, so it is refused there. A rig without one is still /2.
RIG_FORMAT_NECK = "mimika-rig/3"
#: Formats this version reads: /1 rigs (no falloff band) are valid /2 rigs.
_READABLE_FORMATS = ("mimika-rig/1", "mimika-rig/2", RIG_FORMAT_NECK)
#: Influences per vertex (the paper's six weights A..F).
N_INFLUENCES = 6

#: Tolerance on a row sum of float32 weights (an expressive row must be 1 within it).
SUM_TOL = 1e-5

_ARRAYS = ("rest_markers", "vertices", "faces", "triangles", "owner", "influences", "weights", "static")
#: The members of a rig with a neck blend (:data:`RIG_FORMAT_NECK`).
_NECK_ARRAYS = ("body_weight", "neck_pivot")


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _frozen_csr(mat: sp.csr_matrix) -> sp.csr_matrix:
    """``mat`` with read-only arrays: a cached matrix that deform reads cannot be edited in place."""
    for a in (mat.data, mat.indices, mat.indptr):
        a.setflags(write=False)
    return mat


def _mesh_difference(rig: "Rig", vertices, faces) -> str:
    """What differs between the rig's mesh and another, in words (for the mismatch error)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.shape != rig.vertices.shape:
        return f"{v.shape[0] if v.ndim == 2 else v.shape} vertices"
    if f.shape != rig.faces.shape or not np.array_equal(f, rig.faces):
        return f"{v.shape[0]} vertices, other faces"
    d = np.linalg.norm(v - rig.vertices, axis=1)
    i = int(np.argmax(d))
    return f"{v.shape[0]} vertices, up to {d[i]:.3g} mm from the rig's (vertex {i}): another export of the mesh?"


#: How far (mm) a mesh given for a rig's appearance (UVs, texture) may lie from the rig's own:
#: round-off of another export of the same scan passes; other units or another scan do not.
APPEARANCE_TOLERANCE_MM = 0.01


def mesh_hash(vertices, faces) -> str:
    """SHA-256 of a mesh's rest vertices (float64, mm) and faces (int64), as hex."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(faces, dtype="<i8").tobytes())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class Rig:
    """Six-weight rig of one mesh driven by m markers.

    Attributes
    ----------
    labels : tuple of str, length m
        Marker labels, in the column order ``deform`` expects.
    rest_markers : (m, 3) float64, mm
        Marker rest (neutral) positions on the mesh, head space.
    vertices : (n, 3) float64, mm
        The rest mesh's vertices, head space (``p_{i,0}`` of Eq. 8).
    faces : (f, 3) int64
        The rest mesh's triangles.
    triangles : (T, 3) int32
        Marker triangles, indices into ``labels``.
    owner : (n,) int32
        The marker triangle that owns each vertex (METHOD.md §6); -1 for a vertex outside the
        expressive area (a band or a static vertex).
    influences : (n, 6) int32
        Marker indices per vertex, sorted by weight, largest first; padding repeats the
        first marker with weight 0. Static vertices have all zeros. Band rows use five slots
        (sorted) and leave the sixth at weight 0: the head joint's slot in a UsdSkel export.
    weights : (n, 6) float32
        Eq. 7 weights. Three kinds of row (docs/rig.md):

        * expressive (``owner >= 0``): the row sums to 1;
        * band (``owner == -1``, not static; the falloff band of :func:`~mimika.engine.build_rig`):
          the row sums to ``s`` in (0, 1], the head takes ``1 - s`` (:attr:`head_weight`);
        * static: all zeros (the head alone).
    static : (n,) bool
        Vertices with no marker weight at all: they follow the head alone. Always ``owner == -1``.
    provenance : mapping
        JSON-serialisable facts: ``mesh_hash``, ``layout``, ``parameters``, ``version``, ...
        Read-only, nested tables and lists too (a dict whose mutators raise ``TypeError``);
        ``json.dumps`` writes it as a plain dict, ``.copy()`` gives an editable one.
    body_weight : (n,) float32 in [0, 1], or None
        The neck blend (:mod:`mimika.engine.neck`): each static vertex's share of the body
        joint, which keeps its orientation while the head turns; the head takes the rest. Zero
        off the static vertices. None (the default): the whole head share follows the head.
    neck_pivot : (3,) float64, mm, or None
        The neck blend's pivot in head space: the body follows where the head's motion takes it.
        Given exactly when ``body_weight`` is.
    """

    labels: tuple[str, ...]
    rest_markers: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    triangles: np.ndarray
    owner: np.ndarray
    influences: np.ndarray
    weights: np.ndarray
    static: np.ndarray
    provenance: Mapping[str, object] = field(default_factory=dict)
    body_weight: np.ndarray | None = None
    neck_pivot: np.ndarray | None = None

    def __post_init__(self) -> None:
        labels = unique_labels(self.labels, name="rig labels")
        m = len(labels)
        if m < 3:
            raise RigError(f"a rig needs at least 3 markers, got {m}")
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("labels", labels)
        set_("rest_markers", frozen_array(self.rest_markers, name="rest_markers", dtype=np.float64, shape=(m, 3), allow_nan=False))
        verts = frozen_array(self.vertices, name="vertices", dtype=np.float64, shape=(None, 3), allow_nan=False)
        n = verts.shape[0]
        set_("vertices", verts)
        faces = frozen_array(self.faces, name="faces", dtype=np.int64, shape=(None, 3))
        if faces.size and (faces.min() < 0 or faces.max() >= n):
            raise RigError(f"faces must index the {n} vertices, got range [{faces.min()}, {faces.max()}]")
        set_("faces", faces)
        tris = frozen_array(self.triangles, name="triangles", dtype=np.int32, shape=(None, 3))
        if tris.size and (tris.min() < 0 or tris.max() >= m):
            raise RigError(f"triangles must index the {m} markers, got range [{tris.min()}, {tris.max()}]")
        set_("triangles", tris)
        owner = frozen_array(self.owner, name="owner", dtype=np.int32, shape=(n,))
        if owner.size and (owner.min() < -1 or owner.max() >= max(len(tris), 1)):
            raise RigError(f"owner must be -1 or a triangle index below {len(tris)}, got range [{owner.min()}, {owner.max()}]")
        set_("owner", owner)
        infl = frozen_array(self.influences, name="influences", dtype=np.int32, shape=(n, N_INFLUENCES))
        if infl.size and (infl.min() < 0 or infl.max() >= m):
            raise RigError(f"influences must index the {m} markers, got range [{infl.min()}, {infl.max()}]")
        set_("influences", infl)
        w = frozen_array(self.weights, name="weights", dtype=np.float32, shape=(n, N_INFLUENCES), allow_nan=False)
        set_("weights", w)
        static = frozen_array(self.static, name="static", dtype=bool, shape=(n,))
        set_("static", static)
        if (owner[static] >= 0).any():
            i = int(np.flatnonzero(static & (owner >= 0))[0])
            raise RigError(f"static vertices must have owner -1, got owner {int(owner[i])} at vertex {i}")
        sums = w.astype(np.float64).sum(axis=1)
        expressive = owner >= 0
        band = ~static & ~expressive
        bad = expressive & (np.abs(sums - 1.0) > SUM_TOL)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise RigError(f"expressive vertex weights must sum to 1, got {sums[i]:.6g} at vertex {i} ({int(bad.sum())} rows off)")
        bad = band & ~((sums > 0.0) & (sums <= 1.0 + SUM_TOL))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise RigError(
                f"band vertex weights (owner -1, not static) must sum to s in (0, 1], got {sums[i]:.6g} "
                f"at vertex {i} ({int(bad.sum())} rows off)"
            )
        if (np.abs(w[static]) > 0).any():
            raise RigError("static vertices must carry no marker weight")
        if (self.body_weight is None) != (self.neck_pivot is None):
            raise RigError("a neck blend needs both body_weight and neck_pivot, got "
                           + ("body_weight alone" if self.neck_pivot is None else "neck_pivot alone"))
        if self.body_weight is not None:
            body = frozen_array(self.body_weight, name="body_weight", dtype=np.float32, shape=(n,), allow_nan=False)
            if body.size and (body.min() < 0 or body.max() > 1):
                raise RigError(f"body_weight must lie in [0, 1], got range [{body.min():.6g}, {body.max():.6g}]")
            if (body[~static] != 0).any():
                i = int(np.flatnonzero(~static & (body != 0))[0])
                raise RigError(f"body_weight must be 0 off the static vertices (the markers move those), got "
                               f"{body[i]:.6g} at vertex {i}")
            set_("body_weight", body)
            set_("neck_pivot", frozen_array(self.neck_pivot, name="neck_pivot", dtype=np.float64, shape=(3,), allow_nan=False))
        try:
            prov = json.loads(json.dumps(dict(self.provenance)))
        except (TypeError, ValueError) as exc:
            raise RigError(f"provenance must be JSON-serialisable, got {exc}") from None
        own = mesh_hash(verts, faces)
        if prov.setdefault("mesh_hash", own) != own:
            raise RigError(f"the rig's provenance names mesh {str(prov['mesh_hash'])[:12]} but its own vertices and faces "
                           f"hash to {own[:12]} (an edited or damaged rig)")
        set_("provenance", read_only(prov))

    # ------------------------------------------------------------------ derived data
    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_markers(self) -> int:
        return len(self.labels)

    @property
    def mesh_hash(self) -> str:
        return str(self.provenance["mesh_hash"])

    @cached_property
    def expressive(self) -> np.ndarray:
        """(n,) bool: vertices owned by a marker triangle (rows sum to 1)."""
        return _frozen(self.owner >= 0)

    @cached_property
    def band(self) -> np.ndarray:
        """(n,) bool: falloff-band vertices, outside the expressive area but with marker weight."""
        return _frozen((self.owner < 0) & ~self.static)

    @cached_property
    def head_weight(self) -> np.ndarray:
        """(n,) float32: the head's share ``1 - sum_k w_ik``, clipped to [0, 1].

        0 on expressive vertices, 1 on static ones, ``1 - s`` in the falloff band; with a neck
        blend a static vertex's ``1 - body_weight``. Eq. 8 needs no head term (``p0 + sum_k w_k
        d_k`` in head space, then the head transform); a skinning export binds this weight to the
        head joint (and ``body_weight`` to the body's) so that every vertex's weights sum to 1.
        """
        s = self.weights.astype(np.float64).sum(axis=1)
        h = np.where(self.expressive, 0.0, np.clip(1.0 - s, 0.0, 1.0))
        if self.body_weight is not None:
            h = h - self.body_weight
        return _frozen(h.astype(np.float32))

    @property
    def has_neck(self) -> bool:
        """Whether the rig has a neck blend (:attr:`body_weight`, :attr:`neck_pivot`)."""
        return self.body_weight is not None

    @cached_property
    def weight_matrix(self) -> sp.csr_matrix:
        """(n, m) float64 CSR matrix of Eq. 8 weights; zero weights are not stored. Read-only
        (its ``data``, ``indices`` and ``indptr``): :func:`~mimika.engine.deform` uses this one
        matrix; :meth:`weight_matrix_as` gives a copy to edit."""
        return _frozen_csr(self.weight_matrix_as(np.float64))

    @cached_property
    def weight_matrix32(self) -> sp.csr_matrix:
        """(n, m) float32 CSR matrix of Eq. 8 weights, read-only as :attr:`weight_matrix`."""
        return _frozen_csr(self.weight_matrix_as(np.float32))

    def weight_matrix_as(self, dtype) -> sp.csr_matrix:
        """A new (n, m) CSR matrix of Eq. 8 weights of ``dtype``, the caller's own."""
        n, k = self.influences.shape
        rows = np.repeat(np.arange(n, dtype=np.int32), k)  # (n*6,)
        vals = self.weights.reshape(-1).astype(dtype)
        keep = vals != 0
        mat = sp.csr_matrix(
            (vals[keep], (rows[keep], self.influences.reshape(-1)[keep])),
            shape=(n, self.n_markers),
            dtype=dtype,
        )
        mat.sum_duplicates()
        mat.sort_indices()
        return mat

    def mesh_mismatch(self, vertices, faces, *, tolerance: float = APPEARANCE_TOLERANCE_MM) -> str | None:
        """None when (vertices, faces) is this rig's mesh (the same faces, every vertex within
        ``tolerance`` mm of the rig's, by distance); otherwise what differs, in words, for an
        error message."""
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
        if v.shape == self.vertices.shape and f.shape == self.faces.shape and np.array_equal(f, self.faces):
            if np.isfinite(v).all() and float(np.linalg.norm(v - self.vertices, axis=1).max(initial=0.0)) <= tolerance:
                return None
        return _mesh_difference(self, v, f)

    def index(self, label: str) -> int:
        try:
            return self.labels.index(label)
        except ValueError:
            raise RigError(f"marker {label!r} is not in the rig; it has {list(self.labels)}") from None

    def order_of(self, labels) -> np.ndarray:
        """(m,) int: for each rig label, its column in ``labels`` (a take's label order).

        Raises :class:`RigError` naming the rig markers that ``labels`` lacks.
        """
        pos = {lab: i for i, lab in enumerate(labels)}
        missing = [lab for lab in self.labels if lab not in pos]
        if missing:
            raise RigError(f"the markers lack rig markers {missing}{case_hint(missing, pos, 'the markers have')}")
        return np.array([pos[lab] for lab in self.labels], dtype=np.int64)

    # ------------------------------------------------------------------ file format
    def save(self, path: str | os.PathLike) -> Path:
        """Write the rig to ``path`` (``.npz``, no pickle), atomically. Returns the path."""
        path = Path(path)
        if path.suffix.lower() != ".npz":
            raise RigError(f"a rig file must end in .npz, got {path.name!r}")
        names = _ARRAYS + (_NECK_ARRAYS if self.has_neck else ())
        meta = {"format": RIG_FORMAT_NECK if self.has_neck else RIG_FORMAT, "labels": list(self.labels),
                "provenance": self.provenance}
        arrays = {k: np.ascontiguousarray(getattr(self, k)) for k in names}
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, *, vertices=None, faces=None, labels=None) -> "Rig":
        """Read a rig written by :meth:`save`.

        With ``vertices``/``faces`` (the mesh the rig will drive), a rig built for another mesh
        is refused: one with other faces, or a vertex more than ``APPEARANCE_TOLERANCE_MM``
        (0.01 mm) from the rig's, as :meth:`mesh_mismatch` (and so ``Renderer(mesh=)`` and the USD
        exports) judge it. The same mesh re-read from a file that printed its coordinates with
        fewer decimals passes; other units, another scan, vertex order or preprocessing do not.
        Eq. 8 runs on the rig's own vertices either way; ``rig.mesh_hash == mesh_hash(vertices,
        faces)`` asks for the exact mesh. With ``labels`` (the take's markers), a rig whose markers
        the take lacks is refused. Both errors say what differs.
        """
        path = Path(path)
        with open(path, "rb") as fh:  # FileNotFoundError propagates: the CLI names the file
            magic = fh.read(4)
        if magic != b"PK\x03\x04":
            raise RigError(f"{path}: not a mimika rig file (expected a .npz zip archive, got {magic!r}...)")
        try:
            with np.load(path, allow_pickle=False) as z:
                members = {k: z[k] for k in ("meta", *_ARRAYS, *(k for k in _NECK_ARRAYS if k in z.files))}
            bad = sorted(k for k, v in members.items() if not isinstance(v, np.ndarray))
            if bad:  # NpzFile hands over a member that is not .npy data as raw bytes
                raise ValueError(f"members {bad} are not .npy arrays")
            meta = json.loads(str(members.pop("meta")[()]))
            arrays = members
        except FileNotFoundError:
            raise
        except (*NPZ_READ_ERRORS, KeyError, json.JSONDecodeError, RecursionError) as exc:
            raise RigError(f"{path}: not a mimika rig file, or a damaged one ({exc})") from None
        if not isinstance(meta, dict):
            raise RigError(f"{path}: rig metadata must be a JSON object, got {type(meta).__name__}")
        if meta.get("format") not in _READABLE_FORMATS:
            raise RigError(f"{path}: rig format must be one of {list(_READABLE_FORMATS)}, got {meta.get('format')!r}")
        has_neck = [k for k in _NECK_ARRAYS if k in arrays]
        if (meta["format"] == RIG_FORMAT_NECK) != bool(has_neck) or 0 < len(has_neck) < len(_NECK_ARRAYS):
            raise RigError(f"{path}: a {meta['format']} rig must have {'both' if meta['format'] == RIG_FORMAT_NECK else 'none'} "
                           f"of the neck members {list(_NECK_ARRAYS)}, got {has_neck or 'none'} (a damaged rig file)")
        names = meta.get("labels")
        if not isinstance(names, list) or not all(isinstance(lab, str) for lab in names):
            raise RigError(f"{path}: rig metadata must list the marker labels as strings, got {names!r}")
        prov = meta.get("provenance", {})
        if not isinstance(prov, dict):
            raise RigError(f"{path}: rig provenance must be a JSON object, got {type(prov).__name__}")
        try:
            rig = cls(labels=tuple(names), provenance=prov, **arrays)
        except (RigError, RecordError) as exc:  # a field that fails the record's checks
            raise RigError(f"{path}: {exc}") from None
        if vertices is not None or faces is not None:
            v = rig.vertices if vertices is None else vertices
            f = rig.faces if faces is None else faces
            problem = rig.mesh_mismatch(v, f)
            if problem is not None:
                raise RigError(f"{path}: rig was built for mesh {rig.mesh_hash[:12]} ({rig.n_vertices} vertices), "
                               f"got mesh {mesh_hash(v, f)[:12]} ({problem})")
        if labels is not None:
            rig.order_of(tuple(labels))
        return rig
