"""Automatic fiducial points on a face scan (METHOD.md §3; paper §3.1, Eq. 1).

The pipeline, for a scan in mm facing +Z (CONVENTIONS.md):

1. Normal orientation: vertex normals must point out of the head; inverted winding (a mirrored
   scan) is flagged, and the normals are flipped for the computation only.
2. Nose tip (Eq. 1): a sphere on the prior nose tip, radius ``r = l ||p_nt - centroid|| / 2``;
   inside it the vertex farthest along the facing direction; there a sphere of radius ``r/5``;
   inside that, curvature by paraboloid fitting (:mod:`mimika.engine.curvature`) over a
   radius of a few mm; the nose tip is the convex cap (shape index > 0.5) of largest
   Gaussian curvature.
3. Nasion: the deepest point of the mid-line profile between the nose tip and the forehead
   (the saddle of the bridge).
4. The template: scaled by nasion-pronasale, translated onto the nose tip, refined by ICP
   (similarity, Umeyama); its rotation is the orientation check (over 25 degrees is flagged,
   never applied).
5. Curvature-distinct points, each in a small region around the aligned template's point:
   inner eye corners, nose wings, mouth corners and subnasale (concave: least mean curvature),
   pogonion (most anterior point of the chin).  The remaining points (outer eye corners, lip
   mid-points) come from the template through a thin-plate map fitted on the found points,
   then snapped to the surface.
6. Sanity checks (:func:`check_fiducials`): left/right side and symmetry about the
   mid-sagittal plane, and anthropometric distance ranges.  Failures are reported as
   :class:`SanityFlag` s, lower the confidence of the points they name, and are never
   silently "fixed".
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.interpolate import RBFInterpolator
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from mimika.engine._checks import check_positive, freeze_arrays, frozen_array
from mimika.engine.curvature import paraboloid_curvature
from mimika.engine.records import FIDUCIAL_NAMES, Fiducials
from mimika.engine.rigid import umeyama
from mimika.engine.surface import closest_points, intersect_lines, vertex_normals
from mimika.errors import FiducialError, MimikaWarning, RecordError

__all__ = [
    "FiducialTemplate",
    "SanityFlag",
    "FiducialDetection",
    "find_fiducials",
    "detect_fiducials",
    "check_fiducials",
    "snap_fiducials",
    "PAIRS",
    "MIDLINE",
    "DISTANCE_RANGES",
]

#: Left/right pairs (subject's left is +X).
PAIRS: tuple[tuple[str, str], ...] = (
    ("endocanthion_L", "endocanthion_R"),
    ("exocanthion_L", "exocanthion_R"),
    ("alare_L", "alare_R"),
    ("cheilion_L", "cheilion_R"),
)
#: Points on the mid-sagittal plane.
MIDLINE: tuple[str, ...] = ("pronasale", "nasion", "subnasale", "labrale_superius", "labrale_inferius", "pogonion")
#: Anthropometric distance ranges in mm (adult faces, wide on purpose: a flag means "look").
DISTANCE_RANGES: dict[tuple[str, str], tuple[float, float]] = {
    ("endocanthion_L", "endocanthion_R"): (20.0, 45.0),
    ("exocanthion_L", "exocanthion_R"): (65.0, 115.0),
    ("alare_L", "alare_R"): (22.0, 45.0),
    ("cheilion_L", "cheilion_R"): (35.0, 70.0),
    ("nasion", "pronasale"): (30.0, 65.0),
    ("pronasale", "subnasale"): (8.0, 30.0),
}
_CURVATURE_POINTS = ("endocanthion_L", "endocanthion_R", "alare_L", "alare_R", "cheilion_L", "cheilion_R")
#: Alar crease: least principal curvature below this (1/mm) separates the nose wing from the cheek.
_ALAR_CREASE = -0.1
_REGION_MM = {"endocanthion": 6.0, "alare": 5.0, "cheilion": 6.0, "subnasale": 4.0, "pogonion": 8.0}


@dataclass(frozen=True, slots=True, eq=False)
class FiducialTemplate:
    """A neutral face with known fiducials (METHOD.md §3): the ICT neutral by default.

    Attributes
    ----------
    vertices : (n, 3) float64, mm, +Y up, facing +Z
    faces : (f, 3) int64
    names : tuple of str, fiducial names (a subset of :data:`FIDUCIAL_NAMES`, pronasale and
        nasion required)
    points : (k, 3) float64, mm, the fiducials on the template surface
    name : str, for reports
    """

    vertices: np.ndarray
    faces: np.ndarray
    names: tuple[str, ...]
    points: np.ndarray
    name: str = "template"

    def __post_init__(self) -> None:
        v = frozen_array(self.vertices, name="template vertices", dtype=np.float64, shape=(None, 3), allow_nan=False)
        f = frozen_array(self.faces, name="template faces", dtype=np.int64, shape=(None, 3))
        names = tuple(self.names)
        unknown = [n for n in names if n not in FIDUCIAL_NAMES]
        if unknown:
            raise FiducialError(f"template fiducials must be among {list(FIDUCIAL_NAMES)}, got {unknown}")
        for need in ("pronasale", "nasion"):
            if need not in names:
                raise FiducialError(f"a fiducial template needs {need!r}, got {list(names)}")
        p = frozen_array(self.points, name="template points", dtype=np.float64, shape=(len(names), 3), allow_nan=False)
        if len(f) == 0 or f.min() < 0 or f.max() >= len(v):
            raise FiducialError(f"template faces must index its {len(v)} vertices")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "points", p)

    def point(self, name: str) -> np.ndarray:
        return self.points[self.names.index(name)]


@dataclass(frozen=True, slots=True)
class SanityFlag:
    """A failed sanity check: ``code`` (``side``, ``mirrored``, ``asymmetric``, ``off_midline``,
    ``distance``, ``inward_normals``, ``orientation``, ``missing``), the fiducials it concerns,
    and a one-line message with the expected and measured values."""

    code: str
    names: tuple[str, ...]
    message: str


@dataclass(frozen=True, slots=True, eq=False)
class FiducialDetection:
    """Everything the detector found and checked.

    Attributes
    ----------
    fiducials : Fiducials, the 14 points (snapped: face + barycentric) with confidences
    methods : tuple of str, per point: ``"curvature"`` or ``"template"`` (or ``"given"``)
    flags : tuple of SanityFlag
    rotation : (3, 3) float64, the template-to-scan rotation found by ICP (identity for a scan
        facing +Z; reported, never applied)
    icp_rms : float, mm, RMS of the ICP's inlier distances
    scale : float, template-to-scan scale
    """

    fiducials: Fiducials
    methods: tuple[str, ...]
    flags: tuple[SanityFlag, ...]
    rotation: np.ndarray
    icp_rms: float
    scale: float

    def __post_init__(self) -> None:
        freeze_arrays(self, "rotation")


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(mesh, tuple):
        v, f = mesh
    else:
        v, f = getattr(mesh, "vertices", None), getattr(mesh, "faces", None)
    if v is None or f is None:
        raise FiducialError(f"expected a mesh with vertices and faces (a trimesh.Trimesh), got {type(mesh).__name__}")
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 10 or f.ndim != 2 or f.shape[1] != 3 or len(f) < 10:
        raise FiducialError(f"expected a face mesh with (n, 3) vertices and (f, 3) faces, at least 10 of each, got {v.shape} and {f.shape}")
    return v, f


def snap_fiducials(vertices, faces, names, points, *, confidence=None) -> Fiducials:
    """Snap named points to the closest surface points; a :class:`Fiducials` with face + barycentric."""
    pts = np.asarray(points, dtype=np.float64)
    cp, face, bary, _ = closest_points(vertices, faces, pts, name="fiducial points")
    return Fiducials(tuple(names), cp, face, bary, confidence)


def _nose_tip(v, nrm, curv_radius, l_factor, prior):
    """Eq. 1: sphere on the prior, farthest point along +Z, small sphere, convex cap."""
    centroid = v.mean(axis=0)
    r = l_factor * np.linalg.norm(prior - centroid) / 2.0  # Eq. 1
    inside = np.flatnonzero(np.linalg.norm(v - prior, axis=1) <= r)
    if inside.size == 0:
        raise FiducialError(f"no scan vertex within the Eq. 1 sphere (r = {r:.1f} mm) around the prior nose tip")
    h = (v[inside] - centroid) @ np.array([0.0, 0.0, 1.0])
    far = v[inside[np.argmax(h)]]  # end of the walk toward the farthest point along the facing direction
    small = np.flatnonzero(np.linalg.norm(v - far, axis=1) <= r / 5.0)
    c = paraboloid_curvature(v, None, radius=curv_radius, at=small, normals=nrm)
    cap = (c.shape_index > 0.5) & np.isfinite(c.gaussian)
    if not cap.any():
        return far, 0.4
    K = np.where(cap, c.gaussian, -np.inf)
    best = small[np.argmax(K)]
    # the tip: a Gaussian-curvature-weighted mean of the strongest caps (sub-vertex), snapped later
    strong = np.flatnonzero(cap & (K >= 0.3 * K[cap].max()))
    if strong.size == 0:
        return v[best], 0.6
    return v[small[strong[np.argmax(v[small[strong], 2])]]], 0.9  # the most prominent strong cap


def _nasion(v, f, tip, scale):
    """The nasion: the deepest mid-line profile point between the nose and the glabella (the
    front-most profile point 38-65 mm above the tip), deepest behind the chord from the tip to the
    glabella: the saddle of the bridge."""
    y, z, pts = _profile(v, f, tip[0], tip[1] + 10 * scale, tip[1] + 65 * scale)
    up = np.flatnonzero(y > tip[1] + 38 * scale)
    g = up[np.argmax(z[up])] if up.size else len(y) - 1  # the glabella: the brow's front-most point
    below = np.flatnonzero((y > tip[1] + 12 * scale) & (y < y[g]))
    if below.size == 0:
        raise FiducialError("found no nose bridge between the nose tip and the brow: is the face toward +Z and +Y up?")
    d = np.array([y[g] - tip[1], z[g] - tip[2]])
    d /= np.linalg.norm(d)
    rel = np.stack([y[below] - tip[1], z[below] - tip[2]], axis=1)
    behind = rel[:, 1] * d[0] - rel[:, 0] * d[1]  # (b,) signed distance from the chord, - behind it
    return pts[below[np.argmin(behind)]]


def _profile(v, f, x_mid, y_lo, y_hi, step=0.5):
    """The mid-line profile by ray casting along -Z at ``x = x_mid``: ``y (b,)``, ``z (b,)``, hit points ``(b, 3)``."""
    ys = np.arange(y_lo, y_hi, step)
    o = np.stack([np.full_like(ys, x_mid), ys, np.full_like(ys, v[:, 2].max() + 10.0)], axis=1)
    p, _, _, _, hit = intersect_lines(v, f, o, np.tile([0.0, 0.0, -1.0], (len(ys), 1)))
    if hit.sum() < 5:
        raise FiducialError("found no mid-line profile around the nose tip: is the face toward +Z and +Y up?")
    return p[hit, 1], p[hit, 2], p[hit]


def _midline(v, f, tip, scale):
    """Subnasale, labrale superius/inferius and pogonion from the mid-line profile below the nose tip.

    Labrale superius: the front-most profile point 12-40 mm below the tip; subnasale: the profile
    point deepest below the chord from the tip to labrale superius (the columella-lip corner);
    then alternating extrema downward: stomion (min), labrale inferius (max), the mentolabial
    sulcus (min), pogonion (max).
    """
    y, z, ids = _profile(v, f, tip[0], tip[1] - 80 * scale, tip[1] + 1.0)
    zs = np.convolve(np.pad(z, 1, mode="edge"), np.ones(3) / 3, mode="valid")  # light smoothing
    out = {}
    win = np.flatnonzero((y < tip[1] - 12 * scale) & (y > tip[1] - 40 * scale))
    if win.size == 0:
        return out
    ls = int(win[np.argmax(zs[win])])
    out["labrale_superius"] = ids[ls]
    between = np.flatnonzero((y < tip[1] - 2 * scale) & (y > y[ls] + 1.0))
    if between.size:
        d = np.array([tip[1] - y[ls], tip[2] - z[ls]])
        d /= np.linalg.norm(d)
        rel = np.stack([y[between] - y[ls], z[between] - z[ls]], axis=1)
        below = rel[:, 0] * d[1] - rel[:, 1] * d[0]  # signed distance from the chord, + behind it
        out["subnasale"] = ids[between[np.argmax(below)]]
    cur = ls
    for k, (name, span) in enumerate(((None, 10), ("labrale_inferius", 12), (None, 15), ("pogonion", 25))):
        lo = np.flatnonzero((y < y[cur] - 1.0) & (y > y[cur] - span * scale))
        if lo.size == 0:
            break
        cur = int(lo[np.argmin(zs[lo])] if k % 2 == 0 else lo[np.argmax(zs[lo])])
        if name:
            out[name] = ids[cur]
    return out


def _edges(f: np.ndarray) -> np.ndarray:
    """(3f, 2) int64, every face's three directed edges."""
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def _boundary_vertices(n: int, f: np.ndarray) -> np.ndarray:
    """(n,) bool, vertices on an edge used by one face only (a hole: an open eye or mouth)."""
    e = np.sort(_edges(f), axis=1)
    key = e[:, 0] * n + e[:, 1]
    u, c = np.unique(key, return_counts=True)
    out = np.zeros(n, dtype=bool)
    one = u[c == 1]
    out[one // n] = True
    out[one % n] = True
    return out


def _alare(v, f, nrm, k2, tip, sn, scale, crease):
    """The alare pair: the most lateral points of the nose wings (METHOD.md §3 step 3).

    The nose is the part of the surface connected to the nose tip, between the subnasale's and
    the pronasale's heights, without crossing the alar crease (vertices with ``k2 < crease``,
    strongly concave across the cheek-nose groove); each side's alare is the nose vertex
    farthest from the mid-sagittal plane (``x = tip x``).  A side whose nose region reaches the
    search ball's edge (the crease has a gap and the region leaked onto the cheek) gives None.

    Returns
    -------
    dict name -> (3,) point, mm (only the sides found)
    """
    R = 40.0 * scale
    d_tip = np.linalg.norm(v - tip, axis=1)
    lo, hi = min(sn[1], tip[1]), max(sn[1], tip[1])
    band = (v[:, 1] >= lo) & (v[:, 1] <= hi) & (d_tip < R) & (nrm[:, 2] > -0.3)
    ok = band & ~(k2 < crease)  # NaN (no estimate) does not block
    e = _edges(f)
    keep = ok[e[:, 0]] & ok[e[:, 1]]
    A = sparse.coo_matrix((np.ones(int(keep.sum())), (e[keep, 0], e[keep, 1])), shape=(len(v), len(v)))
    _, lab = connected_components(A, directed=False)
    if not ok.any():
        return {}
    t0 = int(np.argmin(np.where(ok, d_tip, np.inf)))
    nose = ok & (lab == lab[t0])
    out = {}
    for name, side in (("alare_L", 1.0), ("alare_R", -1.0)):
        idx = np.flatnonzero(nose & (side * (v[:, 0] - tip[0]) > 0))
        if idx.size == 0 or d_tip[idx].max() > 0.95 * R:
            continue
        out[name] = v[idx[np.argmax(side * (v[idx, 0] - tip[0]))]]
    return out


def _exocanthion(v, nrm, k2, boundary, endo, p0, scale, *, open_eye=True):
    """An outer eye corner: the lateral end of the palpebral fissure (METHOD.md §3 step 3).

    With ``endo`` the found outer corner and ``p0`` the template's inner corner, the same search
    gives the fissure's medial end (the endocanthion of a closed eye); ``open_eye=False`` then
    returns None where the eye is open (the inner corner lies past the rim, at the caruncle).

    Searched within 10 mm (x scale) of the template's estimate ``p0``, near the eye's axis
    (the line from the found endocanthion ``endo`` through ``p0``, within 4 mm of it).  An open
    eye is a hole: the fissure is its rim (boundary vertices).  A closed eye's fissure is the
    lid crease, a concave line: vertices whose least principal curvature ``k2`` is below half
    the region's most negative.  The exocanthion is the fissure vertex farthest along the axis.

    Returns
    -------
    (3,) point or None
    """
    axis = p0 - endo
    axis /= max(np.linalg.norm(axis), 1e-12)
    reg = np.flatnonzero((np.linalg.norm(v - p0, axis=1) < 10.0 * scale) & (nrm @ axis > -0.5) & (nrm[:, 2] > -0.2))
    if reg.size == 0:
        return None
    rel = v[reg] - endo
    along = rel @ axis
    perp = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    near = perp < 4.0 * scale
    rim = boundary[reg] & near
    if rim.sum() >= 2:
        if not open_eye:
            return None
        cand = reg[rim]
    else:
        kk = np.where(near & np.isfinite(k2[reg]), k2[reg], np.inf)
        kmin = float(kk.min())
        if not np.isfinite(kmin) or kmin >= 0:
            return None
        cand = reg[kk < 0.5 * kmin]
    return v[cand[np.argmax((v[cand] - endo) @ axis)]]


def _icp(src, v_scan, T0, iterations=20):
    """Similarity ICP (Umeyama) of template points onto scan vertices; trimmed at 2.5x median."""
    tree = cKDTree(v_scan)
    T = T0.copy()
    rms = np.inf
    for _ in range(iterations):
        moved = src @ T[:3, :3].T + T[:3, 3]
        d, j = tree.query(moved)
        keep = d <= max(2.5 * np.median(d), 1.0)
        T_new = umeyama(src[keep], v_scan[j[keep]])
        rms = float(np.sqrt(np.mean(d[keep] ** 2)))
        if np.abs(T_new - T).max() < 1e-6:
            T = T_new
            break
        T = T_new
    return T, rms


def detect_fiducials(
    mesh,
    template: FiducialTemplate,
    *,
    l_factor: float = 1.0,
    curvature_radius: float = 6.0,
    curvature_only: bool = False,
) -> FiducialDetection:
    """Find the 14 fiducials on a face scan (METHOD.md §3, Eq. 1) and check them.

    Parameters
    ----------
    mesh : trimesh.Trimesh or (vertices (n, 3), faces (f, 3))
        The scan in mm, +Y up, facing +Z.
    template : FiducialTemplate
        The neutral template (see :func:`mimika.io.load_fiducial_template`).
    l_factor : float
        ``l`` of Eq. 1 (sphere radius factor).
    curvature_radius : float, mm
        Neighbourhood radius of the paraboloid fits.
    curvature_only : bool
        Return only the points found from curvature / geometry (pronasale, nasion, the
        concave points, pogonion); the template then only places search regions.

    Returns
    -------
    FiducialDetection
    """
    check_positive(curvature_radius, name="curvature_radius (mm)", error=FiducialError)
    if not isinstance(template, FiducialTemplate):
        raise FiducialError(
            f"template must be a FiducialTemplate (mimika.io.load_fiducial_template()), got {type(template).__name__}"
        )
    v, f = _mesh_arrays(mesh)
    flags: list[SanityFlag] = []
    nrm = vertex_normals(v, f)
    outward = np.einsum("ij,ij->i", nrm, v - v.mean(axis=0))
    if np.median(outward) < 0:
        flags.append(SanityFlag("inward_normals", (), "vertex normals point into the head (inverted winding or a mirrored scan); flipped for detection"))
        nrm = -nrm
    tv = template.vertices
    t_tip, t_nas = template.point("pronasale"), template.point("nasion")
    # prior nose tip: the template placed with its nose tip on the scan's front-most point
    prior = v[np.argmax(v[:, 2])]
    tip, tip_conf = _nose_tip(v, nrm, curvature_radius, l_factor, prior)
    s0 = 1.0
    nasion = _nasion(v, f, tip, s0)
    scale = float(np.linalg.norm(nasion - tip) / np.linalg.norm(t_nas - t_tip))
    if not 0.5 < scale < 2.0:
        flags.append(SanityFlag("distance", ("nasion", "pronasale"), f"scan/template nasion-pronasale ratio {scale:.2f} is outside 0.5-2"))
        scale = float(np.clip(scale, 0.5, 2.0))
    T0 = np.eye(4)
    T0[:3, :3] *= scale
    T0[:3, 3] = tip - scale * t_tip
    near = np.flatnonzero(np.linalg.norm(tv - t_tip, axis=1) < 75.0)
    src = tv[near[:: max(1, len(near) // 4000)]]
    T, rms = _icp(src, v, T0)
    s_icp = float(np.cbrt(np.linalg.det(T[:3, :3])))
    R = T[:3, :3] / s_icp
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    if angle > 25.0:
        flags.append(SanityFlag("orientation", (), f"the template fits after a {angle:.0f} degree rotation; expected a face toward +Z, +Y up (rotate the scan)"))
    pred = template.points @ T[:3, :3].T + T[:3, 3]  # (k, 3) template fiducials on the scan
    pred, _, _, _ = closest_points(v, f, pred)
    names = list(template.names)
    found: dict[str, np.ndarray] = {"pronasale": tip, "nasion": nasion}
    conf: dict[str, float] = {"pronasale": tip_conf, "nasion": 0.85}
    for n, p in _midline(v, f, tip, s_icp).items():
        if n in names:
            found[n], conf[n] = p, 0.8
    # carry the template's lateral points by the mid-line's vertical correction (y, z as functions of y)
    mid = [n for n in MIDLINE if n in found]
    ty = np.array([pred[names.index(n)][1] for n in mid])
    order = np.argsort(ty)
    dy = np.array([found[n] - pred[names.index(n)] for n in mid])[order]
    ty = ty[order]
    corr = np.stack([np.zeros(len(pred)), np.interp(pred[:, 1], ty, dy[:, 1]), np.interp(pred[:, 1], ty, dy[:, 2])], axis=1)
    pred, _, _, _ = closest_points(v, f, pred + corr)
    # concave points: least mean curvature in a small region around the template's point
    todo = [n for n in _CURVATURE_POINTS if n in names]
    if todo:
        p_reg = np.array([pred[names.index(n)] for n in todo])
        rads = np.array([_REGION_MM[n.split("_")[0]] * s_icp for n in todo])
        tree = cKDTree(v)
        regions = tree.query_ball_point(p_reg, rads)
        allidx = np.unique(np.concatenate([np.asarray(r, dtype=np.int64) for r in regions]))
        c = paraboloid_curvature(v, f, radius=curvature_radius * 0.6, at=allidx, normals=nrm) if allidx.size else None
        H = np.full(len(v), np.nan)
        if c is not None:
            H[allidx] = c.mean
        for n, reg, p0, rad in zip(todo, regions, p_reg, rads):
            reg = np.asarray(reg, dtype=np.int64)
            ok = reg[np.isfinite(H[reg]) & (nrm[reg, 2] > -0.2)]
            if ok.size == 0:
                continue
            # prefer concavity, mildly prefer the template's position (a tie-breaker, 1/10 of the range)
            d = np.linalg.norm(v[ok] - p0, axis=1) / rad
            hv = H[ok]
            span = max(float(np.ptp(hv)), 1e-9)
            score = hv + 0.1 * span * d**2
            b = ok[np.argmin(score)]
            found[n] = v[b]
            conf[n] = 0.8 if np.linalg.norm(v[b] - p0) < 0.9 * rad else 0.5
    # nose wings and outer eye corners: anatomical definitions, regions placed by found points
    k2_at = np.flatnonzero(np.linalg.norm(v - tip, axis=1) < 90.0 * s_icp)
    ck = paraboloid_curvature(v, f, radius=curvature_radius * 0.6, at=k2_at, normals=nrm, min_neighbours=8)
    k2 = np.full(len(v), np.nan)
    k2[k2_at] = ck.k2
    if "subnasale" in found:
        for n, p in _alare(v, f, nrm, k2, tip, found["subnasale"], s_icp, _ALAR_CREASE).items():
            if n in names:
                found[n], conf[n] = p, 0.8
    boundary = _boundary_vertices(len(v), f)
    # the lid crease is a fine groove (~2 mm across): a smaller fitting radius than the nose's
    eye_at = np.flatnonzero(np.linalg.norm(v - tip, axis=1) < 90.0 * s_icp)
    ce = paraboloid_curvature(v, f, radius=curvature_radius * 0.4, at=eye_at, normals=nrm, min_neighbours=8)
    k2_eye = np.full(len(v), np.nan)
    k2_eye[eye_at] = ce.k2
    for exo, endo in (("exocanthion_L", "endocanthion_L"), ("exocanthion_R", "endocanthion_R")):
        if exo in names and endo in found:
            p = _exocanthion(v, nrm, k2_eye, boundary, found[endo], pred[names.index(exo)], s_icp)
            if p is not None:
                found[exo], conf[exo] = p, 0.7
                # a closed eye's inner corner: the lid crease's medial end, seen from the outer corner
                q = _exocanthion(v, nrm, k2_eye, boundary, p, pred[names.index(endo)], s_icp, open_eye=False)
                if q is not None:
                    found[endo] = q
    # thin-plate map on the found points carries the template's remaining points
    fn = [n for n in names if n in found]
    # the template's alare (Multi-PIE 31/35) are the nostrils' lower corners, not the found
    # most lateral wing points: they do not pair up, so they stay out of the thin-plate map
    tps_names = [n for n in fn if not n.startswith("alare")]
    methods: dict[str, str] = {n: "curvature" for n in fn}
    rest = [n for n in names if n not in found]
    out_pts = dict(found)
    if rest and not curvature_only:
        p_rest = np.array([pred[names.index(n)] for n in rest])
        src_pts = np.array([pred[names.index(n)] for n in tps_names])
        dst_pts = np.array([found[n] for n in tps_names])
        if len(tps_names) >= 5:
            tps = RBFInterpolator(src_pts, dst_pts - src_pts, kernel="thin_plate_spline", degree=1, smoothing=1.0)
            p_rest = p_rest + tps(p_rest)
        for n, p in zip(rest, p_rest):
            out_pts[n] = p
            methods[n] = "template"
            conf[n] = float(np.clip(0.8 - rms / 10.0, 0.2, 0.8))
    keep = [n for n in FIDUCIAL_NAMES if n in out_pts]
    P = np.array([out_pts[n] for n in keep])
    C = np.array([conf[n] for n in keep])
    fid = snap_fiducials(v, f, keep, P, confidence=C)
    checks = check_fiducials(fid, scale=s_icp)
    collapsed = [fl.names for fl in checks if fl.code == "side"]
    if len(collapsed) >= 2:  # not a face's left and right: detection ran on something else
        raise FiducialError(
            f"found no face in the expected pose: {len(collapsed)} of the {len(PAIRS)} left/right pairs "
            f"({', '.join(' and '.join(p) for p in collapsed)}) fall on one side of the mid-line; expected a face "
            "toward +Z with +Y up, in mm (its front-most point is taken for the nose tip): rotate the scan "
            "(a Z-up scan, front toward -Y: up_axis = \"Z\" in its <stem>.mimika.toml sidecar, docs/meshes.md)")
    flags.extend(checks)
    bad = {n for fl in flags for n in fl.names}
    if bad:
        C = np.array([c * (0.5 if n in bad else 1.0) for n, c in zip(keep, C)])
        fid = Fiducials(fid.names, fid.points, fid.faces, fid.barycentric, C)
    return FiducialDetection(fid, tuple(methods[n] for n in keep), tuple(flags), R, rms, s_icp)


def find_fiducials(mesh, *, template: FiducialTemplate | None = None, **options) -> Fiducials:
    """The 14 fiducials of a face scan (METHOD.md §3, Eq. 1); sanity failures are warned.

    Parameters
    ----------
    mesh : trimesh.Trimesh or (vertices, faces), mm, facing +Z
    template : FiducialTemplate
        Required: the engine reads no files.  ``mimika.io.load_fiducial_template()`` gives
        the default ICT neutral.
    **options
        Passed to :func:`detect_fiducials`.

    Returns
    -------
    Fiducials
        Snapped points with confidences.  Every :class:`SanityFlag` is issued as a
        :class:`~mimika.errors.MimikaWarning`; use :func:`detect_fiducials` for the flags.
    """
    if template is None:
        raise FiducialError("find_fiducials needs a template: pass template=mimika.io.load_fiducial_template()")
    det = detect_fiducials(mesh, template, **options)
    for fl in det.flags:
        warnings.warn(f"fiducials: {fl.message}", MimikaWarning, stacklevel=2)
    return det.fiducials


def check_fiducials(fiducials: Fiducials, *, scale: float = 1.0) -> tuple[SanityFlag, ...]:
    """Sanity checks on named fiducials (METHOD.md §3.5); flags, never corrections.

    Parameters
    ----------
    fiducials : Fiducials
    scale : float
        Expected face scale relative to an adult (the distance ranges are multiplied by it).

    Returns
    -------
    tuple of SanityFlag
        ``mirrored`` (the L points lie toward -X), ``side`` (a pair on the same side of the
        mid-sagittal plane), ``asymmetric`` (a pair's mirror images more than 10 mm apart),
        ``off_midline`` (a mid-line point over 8 mm from the plane), ``distance`` (outside
        :data:`DISTANCE_RANGES`), ``missing``.
    """
    if not isinstance(fiducials, Fiducials):
        raise RecordError(f"expected Fiducials, got {type(fiducials).__name__}")
    check_positive(scale, name="fiducial check scale")
    d = fiducials.as_dict()
    flags: list[SanityFlag] = []
    missing = [n for n in FIDUCIAL_NAMES if n not in d]
    if missing:
        flags.append(SanityFlag("missing", tuple(missing), f"no fiducial for {missing}"))
    pairs = [(a, b) for a, b in PAIRS if a in d and b in d]
    mids = [n for n in MIDLINE if n in d]
    if pairs and mids:
        lr = np.array([d[a] - d[b] for a, b in pairs])  # (p, 3) left minus right
        axis = lr.sum(axis=0)
        axis_n = np.linalg.norm(axis)
        if axis_n > 0:
            axis = axis / axis_n
            if axis[0] < 0:
                flags.append(SanityFlag("mirrored", tuple(n for p in pairs for n in p), f"the subject's left points lie toward -X (L-R direction {np.round(axis, 2).tolist()}): a mirrored scan or L/R swapped"))
            # mid-sagittal plane: normal along +X (the convention), through the mid-line points
            normal = np.array([1.0, 0.0, 0.0]) if axis[0] >= 0 else -np.array([1.0, 0.0, 0.0])
            normal = normal + axis
            normal /= np.linalg.norm(normal)
            origin = np.mean([d[n] for n in mids] + [0.5 * (d[a] + d[b]) for a, b in pairs], axis=0)
            sd = {n: float((d[n] - origin) @ normal) for n in d}
            for a, b in pairs:
                if not (sd[a] > 0 > sd[b]):
                    flags.append(SanityFlag("side", (a, b), f"{a} and {b} must lie on either side of the mid-sagittal plane, got {sd[a]:+.1f} and {sd[b]:+.1f} mm"))
                mirror_b = d[b] - 2 * sd[b] * normal
                gap = float(np.linalg.norm(d[a] - mirror_b))
                if gap > 10.0 * scale:
                    flags.append(SanityFlag("asymmetric", (a, b), f"{a} and the mirror image of {b} should be within {10 * scale:.0f} mm, got {gap:.1f} mm"))
            for n in mids:
                if abs(sd[n]) > 8.0 * scale:
                    flags.append(SanityFlag("off_midline", (n,), f"{n} should lie within {8 * scale:.0f} mm of the mid-sagittal plane, got {sd[n]:+.1f} mm"))
    for (a, b), (lo, hi) in DISTANCE_RANGES.items():
        if a in d and b in d:
            dist = float(np.linalg.norm(d[a] - d[b]))
            if not lo * scale <= dist <= hi * scale:
                flags.append(SanityFlag("distance", (a, b), f"{a}-{b} distance should be {lo * scale:.0f}-{hi * scale:.0f} mm, got {dist:.1f} mm"))
    return tuple(flags)
