"""``build_rig``: from a mesh, marker positions and a layout to a six-weight :class:`Rig`.

The pipeline of METHOD.md §4-8, each step a pure function elsewhere in the engine:

1. snap each marker onto the surface (closest point) and find its nearest mesh vertex;
2. triangulate the markers (§5: the layout's triangles, given ones, or automatic);
3. associate each mesh vertex with a marker triangle or mark it static (§6);
4. Eq. 3-5: project each vertex into its triangle and take barycentric coordinates (§7);
5. Eq. 6-7: fit the shared Bezier control points and turn them into six weights (§8);
6. optional continuity steps beyond METHOD (docs/rig.md, :mod:`mimika.engine.falloff`): weight
   smoothing inside the area, then the falloff band outside it;
7. pack the Rig with its provenance.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from mimika import __version__
from mimika.engine._checks import check_regulariser, index_array, short_repr
from mimika.engine.associate import associate
from mimika.engine.falloff import check_falloff_width, check_smooth_iterations, falloff_band, smooth_weights
from mimika.engine.marker_mesh import MarkerMesh
from mimika.engine.meshgraph import nearest_vertices
from mimika.engine.neck import AUTO, add_neck, check_neck_band
from mimika.engine.records import MarkerLayout
from mimika.engine.rig import Rig, mesh_hash
from mimika.engine.surface import closest_points
from mimika.engine.triangulate import triangles_from_layout, triangulate_markers
from mimika.engine.weights import (
    edge_expressions,
    linear_weights,
    negative_weight_counts,
    project_barycentric,
    separation_matrix,
    six_weights,
)
from mimika.errors import RigError

__all__ = ["build_rig", "check_rig_options", "RIG_OPTIONS", "RIG_OPTION_NAMES", "SIX_ONLY_OPTIONS", "unused_six_options", "DEFAULT_LAM_FIT", "DEFAULT_LAM_AFFINE", "DEFAULT_FALLOFF_RATIO", "DEFAULT_SMOOTH_ITERATIONS", "METHODS", "WEIGHT_KINDS"]

#: Default regularisation of the Bezier fit toward the edge midpoints (dimensionless, see
#: :func:`mimika.engine.weights.fit_control_points`) and of the affine edge coefficients toward
#: (1/2, 1/2, 0, 0) (dimensionless, see :func:`mimika.engine.weights.edge_coefficients`).
#: Chosen from the log-grid sweep of benchmarks/fidelity.py (docs/benchmarks-rig.md): on the ICT
#: expressions every finite setting is slightly worse than linear barycentric and approaches it
#: from above as the regularisers grow; (1, 3) is within 0.1 % of linear on the 53 shapes and the
#: random mixes, with the seam metric within 0.1 % of linear's, minimum weight -0.004, and it
#: still carries an affine marker motion 1.4 % closer than linear weights.
DEFAULT_LAM_FIT = 1.0
DEFAULT_LAM_AFFINE = 3.0
#: Default falloff band width as a fraction of the median marker edge length (``falloff=None``);
#: see docs/rig.md for the measurement behind it.
DEFAULT_FALLOFF_RATIO = 1.0
#: Default weight-smoothing iterations (docs/rig.md: measured on the ICT fidelity benchmark).
DEFAULT_SMOOTH_ITERATIONS = 5
#: build_rig refuses markers whose median distance to the mesh's surface exceeds this (mm): they
#: are in another space (a capture-space take, another unit), not on this face.
MAX_MEDIAN_SNAP_MM = 20.0
METHODS = ("combined", "geometric", "graph")
WEIGHT_KINDS = ("six", "linear")


#: The build options of :func:`build_rig` that a CLI or a job may set, with their defaults
#: (``triangles`` and ``projection`` shape the triangulation and stay with ``mimika rig``).
RIG_OPTIONS = {
    "method": "combined",
    "weights": "six",
    "lam_fit": DEFAULT_LAM_FIT,
    "lam_affine": DEFAULT_LAM_AFFINE,
    "falloff": None,
    "smooth_iterations": DEFAULT_SMOOTH_ITERATIONS,
    "neck": None,
}


#: The short name of each of :data:`RIG_OPTIONS` for users: a job's ``[target.rig]`` key, and with
#: ``--`` and hyphens a command's flag (``lam_fit``: ``--lam-fit``).
RIG_OPTION_NAMES = {"method": "method", "weights": "weights", "lam_fit": "lam_fit", "lam_affine": "lam_affine",
                    "falloff": "falloff", "smooth_iterations": "smooth", "neck": "neck_band"}
#: The options that only the six weights use (linear weights ignore them).
SIX_ONLY_OPTIONS = ("lam_fit", "lam_affine")


def unused_six_options(options: Mapping) -> list[str]:
    """The six weights' regularisers that ``options`` sets (not None) beside other weights,
    which ignore them: what a command line or a job file gave by mistake."""
    if options.get("weights", "six") == "six":
        return []
    return [k for k in SIX_ONLY_OPTIONS if options.get(k) is not None]


def check_rig_options(options: Mapping, *, error: type[Exception] = RigError, prefix: str = "",
                      names: Mapping[str, str] | None = None) -> dict:
    """``options`` (any of :data:`RIG_OPTIONS`' keys) checked as :func:`build_rig` checks them,
    without building: ``method`` one of :data:`METHODS`, ``weights`` one of
    :data:`WEIGHT_KINDS`, ``lam_fit``/``lam_affine`` > 0 and at most ``MAX_REGULARISER`` or inf,
    ``falloff`` None or a finite distance >= 0 mm, ``smooth_iterations`` an integer in
    0..``MAX_SMOOTH_ITERATIONS``, ``neck`` None, ``"auto"`` or ``(top, bottom)`` heights in mm, top above
    bottom (:func:`~mimika.engine.neck.check_neck_band`). Returns them with every default filled in; a bad or unknown one
    is a one-line ``error`` naming it as ``prefix`` + its key (a job's ``target[0].rig.``), or as
    ``names[key]`` (a CLI's ``--lam-fit``)."""
    unknown = sorted(str(k) for k in options if k not in RIG_OPTIONS)
    if unknown:
        raise error(f"{prefix}{', '.join(unknown)}: unknown rig option{'s' * (len(unknown) > 1)} (expected {', '.join(RIG_OPTIONS)})")

    def name(k: str) -> str:
        return (names or {}).get(k, prefix + k)

    o = dict(RIG_OPTIONS, **options)
    if o["method"] not in METHODS:
        raise error(f"{name('method')} must be one of {list(METHODS)}, got {short_repr(o['method'])}")
    if o["weights"] not in WEIGHT_KINDS:
        raise error(f"{name('weights')} must be one of {list(WEIGHT_KINDS)}, got {short_repr(o['weights'])}")
    for k in ("lam_fit", "lam_affine"):
        o[k] = check_regulariser(o[k], name=name(k), error=error)
    if o["falloff"] is not None:
        o["falloff"] = check_falloff_width(o["falloff"], name=name("falloff"), error=error)
    o["smooth_iterations"] = check_smooth_iterations(o["smooth_iterations"], name=name("smooth_iterations"), error=error)
    if o["neck"] is not None:
        o["neck"] = check_neck_band(o["neck"], name=name("neck"), error=error)
    return o


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    try:
        v = np.asarray(mesh.vertices, dtype=np.float64)
        f = np.asarray(mesh.faces, dtype=np.int64)
    except AttributeError:
        raise RigError(f"mesh must be a trimesh.Trimesh (vertices, faces), got {type(mesh).__name__}") from None
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise RigError(f"mesh must have (n, 3) vertices and (f, 3) faces, got {v.shape} and {f.shape}")
    if not np.isfinite(v).all():
        bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
        raise RigError(f"mesh vertices must be finite, got {bad.size} non-finite vertices (first: vertex {int(bad[0])}, "
                       f"{v[bad[0]].tolist()}); check the mesh's scale or units")
    return v, f


def _marker_positions(markers: Mapping, layout: MarkerLayout) -> tuple[tuple[str, ...], np.ndarray]:
    if not isinstance(layout, MarkerLayout):
        raise RigError(f"layout must be a MarkerLayout, got {type(layout).__name__}")
    if not isinstance(markers, Mapping):
        raise RigError(f"markers must be a mapping label -> (3,) position, got {type(markers).__name__}")
    labels = tuple(lab for lab in layout.labels if lab in markers)
    if len(labels) < 3:
        raise RigError(
            f"a rig needs at least 3 layout markers with positions, got {len(labels)} "
            f"(layout {layout.name!r} has {len(layout.labels)}, markers given {len(markers)})"
        )
    pos = np.empty((len(labels), 3))
    for i, lab in enumerate(labels):  # m markers, not vertices
        try:
            p = np.asarray(markers[lab], dtype=np.float64) if not np.iscomplexobj(markers[lab]) else np.full(3, np.nan)
        except (TypeError, ValueError):
            p = np.full(0, np.nan)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise RigError(f"marker {lab!r} must be a finite (3,) position in mm, got {np.asarray(markers[lab]).tolist()!r}")
        pos[i] = p
    return labels, pos


def _refuse_shared_vertices(labels, rest, marker_vertices) -> None:
    """Two markers on one mesh vertex cannot both have weight 1 there (METHOD §8, property 3),
    and the triangulation would silently leave one of them driving nothing."""
    order = np.argsort(marker_vertices, kind="stable")
    same = np.flatnonzero(np.diff(marker_vertices[order]) == 0)
    if same.size:
        i, j = order[same[0]], order[same[0] + 1]
        raise RigError(
            f"each marker needs its own mesh vertex, got {labels[i]!r} and {labels[j]!r} both nearest vertex "
            f"{int(marker_vertices[i])} ({float(np.linalg.norm(rest[i] - rest[j])):.2f} mm apart); check for a "
            "duplicated marker, or use a denser mesh"
        )


def _triangles(triangles, labels, positions, layout, mesh, projection) -> tuple[np.ndarray, str]:
    if triangles is None:
        if layout.triangles is not None:
            return np.asarray(triangles_from_layout(layout, labels), dtype=np.int64), "layout"
        tris = triangulate_markers(positions, labels, layout, projection=projection, mesh=mesh)
        return np.asarray(tris, dtype=np.int64), "auto"
    arr = list(triangles)
    if arr and all(isinstance(x, str) for t in arr for x in t):
        index = {lab: i for i, lab in enumerate(labels)}
        unknown = sorted({x for t in arr for x in t if x not in index})
        if unknown:
            raise RigError(f"given triangles name markers without positions: {unknown}")
        return np.array([[index[x] for x in t] for t in arr], dtype=np.int64).reshape(-1, 3), "given"
    tris = index_array(arr, name="triangles", error=RigError)
    if tris.ndim != 2 or tris.shape[1] != 3:
        raise RigError(f"triangles must be (T, 3) marker indices or label triples, got shape {tris.shape}")
    return tris, "given"


def _fix_marker_owners(mm: MarkerMesh, owner: np.ndarray, marker_vertices: np.ndarray, vertices: np.ndarray) -> int:
    """Give each marker's own vertex to a triangle that has that marker as a corner.

    Property 3 of METHOD.md §8 (weight 1 at a marker) needs the vertex under marker k to be owned
    by a triangle with corner k. Where association gave it another triangle (a tie on an edge),
    it goes to the incident triangle whose centroid is nearest. Returns how many were moved.
    """
    tris = mm.triangles
    moved = 0
    for k, vk in enumerate(marker_vertices):  # m markers, not vertices
        inc = np.flatnonzero((tris == k).any(axis=1))
        if inc.size == 0 or (owner[vk] >= 0 and k in tris[owner[vk]]):
            continue
        d = np.linalg.norm(mm.centroids[inc] - vertices[vk], axis=1)
        owner[vk] = inc[np.argmin(d)]
        moved += 1
    return moved


def build_rig(
    mesh,
    markers: Mapping[str, Sequence[float]],
    layout: MarkerLayout,
    *,
    method: str = "combined",
    triangles=None,
    lam_fit: float = DEFAULT_LAM_FIT,
    lam_affine: float = DEFAULT_LAM_AFFINE,
    weights: str = "six",
    projection: str = "planar",
    falloff: float | None = None,
    smooth_iterations: int = DEFAULT_SMOOTH_ITERATIONS,
    neck: tuple[float, float] | str | None = None,
) -> Rig:
    """Rig a mesh with the six-weight method of Peszor et al. (METHOD.md §4-8, Eq. 3-7).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The welded face mesh in mm (head space: +Y up, face toward +Z).
    markers : mapping label -> (3,) float, mm
        Marker rest positions on or near the mesh. Each is snapped to the closest surface point
        (that point is the rig's rest marker); its nearest mesh vertex is the marker's vertex
        for the graph association. Labels not in the layout are ignored. Markers a median of
        more than ``MAX_MEDIAN_SNAP_MM`` (20 mm) from the surface are refused: they are not in
        the mesh's space.
    layout : MarkerLayout
        The labels used are the layout's labels present in ``markers``, in layout order. Its
        groups and separations drive the triangulation and the lips and eyelids rule.
    method : ``"combined"`` (default), ``"geometric"`` or ``"graph"`` (METHOD.md §6).
    triangles : (T, 3) int indices into the used labels, or label triples, optional
        A marker triangulation; default the layout's, else the automatic one (§5).
    lam_fit, lam_affine : float > 0 (or inf)
        Dimensionless regularisers of the Bezier fit and the affine edge expressions
        (:func:`~mimika.engine.weights.fit_control_points`,
        :func:`~mimika.engine.weights.edge_coefficients`). ``inf`` for both gives linear weights.
    weights : ``"six"`` (Eq. 7, default) or ``"linear"`` (plain barycentric on the same
        triangles, the benchmark peer).
    projection : ``"planar"`` or ``"cylindrical"``, for the automatic triangulation.
    falloff : float >= 0, mm, or None
        Width of the falloff band outside the expressive area (geodesic, along mesh edges;
        :func:`~mimika.engine.falloff.falloff_band`): static vertices within it take their
        nearest border vertex's weights times a smoothstep of the distance, the head the rest.
        ``None`` (default): ``DEFAULT_FALLOFF_RATIO`` x the median marker edge length. ``0``:
        METHOD's hard border (the previous weights exactly).
    smooth_iterations : int >= 0
        Laplacian weight-smoothing steps inside the expressive area, marker vertices fixed
        (:func:`~mimika.engine.falloff.smooth_weights`); default 5 (docs/rig.md), 0 is off.
    neck : (top, bottom) float, mm, ``"auto"``, or None
        A neck blend (:func:`~mimika.engine.neck.add_neck`): static vertices below ``top`` (+Y,
        head space) share the head's motion with a body that keeps its orientation, all of it
        below ``bottom``. The band must lie below the vertices the markers move; ``"auto"``
        puts it just below them (:func:`~mimika.engine.neck.auto_neck_band`). None (default):
        every static vertex follows the head.

    Returns
    -------
    Rig
        With ``provenance``: mesh hash, layout name, parameters (``falloff`` in mm as used),
        version and counts (expressive, band and static vertices, triangles, clamped, orthogonal projections, negative weights and
        the smallest weight, association's n_multi and n_none, snap distances).

    Raises
    ------
    RigError
        Bad arguments (what was expected and what came), fewer than three markers, markers
        not in the mesh's space, a triangulation that does not fit the markers.

    Notes
    -----
    Deterministic: the same inputs give the same rig. Nothing given is mutated.
    """
    check_rig_options({"method": method, "weights": weights, "lam_fit": lam_fit, "lam_affine": lam_affine,
                       "falloff": falloff, "smooth_iterations": smooth_iterations, "neck": neck})  # all of them, before the work
    v, f = _mesh_arrays(mesh)
    labels, given = _marker_positions(markers, layout)
    # 1. snap onto the surface (closest point), nearest vertex for the graph method
    rest, _, _, snap_dist = closest_points(v, f, given, name="marker positions")
    med = float(np.median(snap_dist))
    if med > MAX_MEDIAN_SNAP_MM:
        k = int(np.argmax(snap_dist))
        raise RigError(
            f"markers must lie on or near the mesh (its space, mm), got a median distance of {med:.0f} mm to its "
            f"surface (largest {float(snap_dist[k]):.0f} mm, {labels[k]!r}); align them to the mesh first "
            f"(mimika retarget for a take of the actor) or check the mesh's units"
        )
    marker_vertices = np.asarray(nearest_vertices(v, rest), dtype=np.int64)
    _refuse_shared_vertices(labels, rest, marker_vertices)
    # 2. marker triangles (§5)
    tris, tri_source = _triangles(triangles, labels, rest, layout, mesh, projection)
    mm = MarkerMesh(rest, tris)
    # 3. association (§6)
    assoc = associate(v, f, mm, marker_vertices, method=method, labels=labels)
    owner = np.array(assoc.owner, dtype=np.int64)  # a private copy
    if owner.shape != (len(v),):
        raise RigError(f"association must give ({len(v)},) owners, got {owner.shape}")
    moved = _fix_marker_owners(mm, owner, marker_vertices, v)
    # 4. Eq. 3-5 (§7)
    proj = project_barycentric(mm, v, owner)
    # 5. Eq. 6-7 (§8)
    if weights == "six":
        em, ec = edge_expressions(mm, v, owner, proj, lam_fit=lam_fit, lam_affine=lam_affine,
                                  separated=separation_matrix(labels, layout))
        influences, w = six_weights(mm, owner, proj.barycentric, em, ec)
    else:
        influences, w = linear_weights(mm, owner, proj.barycentric)
    expressive = owner >= 0
    # 6. continuity beyond METHOD: smoothing inside, then the falloff band outside
    sep = separation_matrix(labels, layout)
    tri_markers_sep = sep[tris].any(axis=1)  # (T, m): markers separated from a corner of T
    if smooth_iterations:
        tri_sep = tri_markers_sep[:, tris].any(axis=2)  # (T, T): T2 has a marker separated from T1
        fixed = np.zeros(len(v), dtype=bool)
        fixed[marker_vertices] = True
        influences, w = smooth_weights(
            f, influences, w, expressive, fixed, smooth_iterations,
            edge_ok=lambda i, j: ~(tri_sep[owner[i], owner[j]] | tri_sep[owner[j], owner[i]]),
            allowed_markers=np.where(expressive[:, None], ~tri_markers_sep[np.maximum(owner, 0)], False),
        )
    if falloff is None:
        e = mm.edges
        falloff = DEFAULT_FALLOFF_RATIO * float(np.median(np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1)))
    influences, w, band, band_facts = falloff_band(v, f, influences, w, expressive, falloff)
    static = ~expressive & ~band
    counts = {
        "vertices": int(len(v)),
        "expressive": int(expressive.sum()),
        "band": int(band.sum()),
        "static": int(static.sum()),
        "band_dropped_max": band_facts["dropped_max"],
        "band_distance_max_mm": band_facts["distance_max_mm"],
        "markers": len(labels),
        "triangles": int(mm.n_triangles),
        "clamped": int(proj.clamped.sum()),
        "orthogonal": int((proj.orthogonal & expressive).sum()),
        **negative_weight_counts(w, expressive),
        "n_multi": int(getattr(assoc, "n_multi", 0)),
        "n_none": int(getattr(assoc, "n_none", 0)),
        "marker_owners_moved": int(moved),
        "snap_max_mm": float(np.max(snap_dist)),
    }
    provenance = {
        "mesh_hash": mesh_hash(v, f),
        "layout": layout.name,
        "parameters": {
            "method": method,
            "weights": weights,
            "lam_fit": float(lam_fit),
            "lam_affine": float(lam_affine),
            "projection": projection,
            "triangles": tri_source,
            "falloff": float(falloff),
            "smooth_iterations": int(smooth_iterations),
        },
        "version": __version__,
        "counts": counts,
    }
    rig = Rig(
        labels=labels,
        rest_markers=rest,
        vertices=v,
        faces=f,
        triangles=tris.astype(np.int32),
        owner=owner.astype(np.int32),
        influences=influences,
        weights=w,
        static=static,
        provenance=provenance,
    )
    if neck is None:
        return rig
    return add_neck(rig, AUTO) if isinstance(neck, str) else add_neck(rig, *neck)
