"""Neck blend: the body below a band of the neck keeps its orientation while the head turns.

Without it every static vertex follows the one rigid head transform, so on a bust scan the
shoulders and chest turn with the head (docs/rig.md, "The body turns with the head"). A neck
blend splits the static vertices' head share between the head and a body:

* ``b_i = 1 - smoothstep((y_i - bottom) / (top - bottom))``: 0 above ``top``, 1 below
  ``bottom`` (``y`` is the rig's +Y up, head space, mm), only on static vertices;
* the body's transform in frame ``f`` is a translation: it follows the neck pivot ``c`` (where
  the head's motion moves it), and keeps the head's rest orientation:
  ``B_f = [I | T_f c - c]``;
* a vertex goes to ``(1 - b) T_f p + b B_f p``, which is ``T_f p + b (I - R_f)(p - c)`` (linear
  blend skinning of a head joint and a body joint, as UsdSkel and every DCC skin it).

The pivot ``c`` is the centre of the band's vertices (x and z) at the band's top: a head that
turns about it leaves the body where it was, and a head that moves (the actor leans) carries
the body along.

Given the mesh's faces, the band takes only the mesh's parts (connected components) that reach
down to ``bottom`` (or to the mesh's lowest vertex, where the band runs off it) or that the
markers move: the skin, and a bust modelled apart from the head.
A part that ends inside the band and moves with no marker (teeth, gums, a tongue, a beard or a
hair card modelled on its own) stays with the head.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mimika.engine._checks import is_number, short_repr
from mimika.engine.deform import apply_transforms
from mimika.engine.meshgraph import vertex_components
from mimika.engine.rig import Rig
from mimika.errors import RigError

__all__ = ["check_neck_band", "neck_weights", "head_parts", "auto_neck_band", "add_neck", "body_transforms", "pose", "neck_summary",
           "AUTO", "AUTO_MARGIN_MM", "AUTO_WIDTH_RATIO", "MAX_NECK_HEIGHT_MM"]

#: The band a neck blend takes when asked for ``"auto"`` (:func:`auto_neck_band`).
AUTO = "auto"
#: ``"auto"``: the band's top lies this far (mm) below the lowest vertex the markers move.
AUTO_MARGIN_MM = 5.0
#: ``"auto"``: the band's width as a fraction of the markers' height (forehead to chin, about
#: 160 mm on an adult: a 48 mm band, the scanned bust's neck down to its shoulders).
AUTO_WIDTH_RATIO = 0.3


#: The band's heights lie within this of the origin (mm): a band reaching 1e61 mm down gave every
#: vertex a body weight of about 1e-59, none in float32, and a neck blend that blended nothing.
MAX_NECK_HEIGHT_MM = 1e4


def check_neck_band(band, *, name: str = "neck", error: type[Exception] = RigError) -> tuple[float, float] | str:
    """``(top, bottom)``: two finite heights in mm, ``top > bottom``, or ``"auto"``; a one-line
    ``error`` otherwise."""
    if isinstance(band, str) and band == AUTO:
        return AUTO
    ok = isinstance(band, (tuple, list, np.ndarray)) and len(band) == 2 and all(is_number(x) for x in band)
    if ok:
        top, bottom = float(band[0]), float(band[1])
        ok = bool(np.isfinite([top, bottom]).all())
        if ok and not top > bottom:
            raise error(f"{name} must be (top, bottom) with top above bottom (mm, +Y up), got top {top:g} and bottom {bottom:g}")
        if ok and max(abs(top), abs(bottom)) > MAX_NECK_HEIGHT_MM:
            raise error(f"{name} must be (top, bottom) within {MAX_NECK_HEIGHT_MM:g} mm of the origin, got top {top:g} "
                        f"and bottom {bottom:g}")
    if not ok:
        raise error(f"{name} must be (top, bottom): two finite heights in mm along the rig's +Y, or \"auto\", "
                    f"got {short_repr(band)}")
    return top, bottom


def auto_neck_band(rig: Rig) -> tuple[float, float]:
    """The band ``"auto"`` gives: its top ``AUTO_MARGIN_MM`` below the lowest vertex the markers
    move, its width ``AUTO_WIDTH_RATIO`` times the height the rig's markers span (+Y, mm)."""
    y = rig.vertices[~rig.static, 1]
    if rig.static.all():
        raise RigError("an automatic neck band sits below the vertices the markers move, got a rig whose markers move none")
    top = float(y.min()) - AUTO_MARGIN_MM
    span = float(np.ptp(rig.rest_markers[:, 1]))
    return top, top - AUTO_WIDTH_RATIO * max(span, 1.0)


def neck_weights(vertices, static, top: float, bottom: float, *, faces=None) -> tuple[np.ndarray, np.ndarray]:
    """Body weights and the neck pivot for a band ``[bottom, top]`` of +Y (mm, head space).

    Parameters
    ----------
    vertices : (n, 3) float, mm
    static : (n,) bool
        The vertices that follow the head alone; only these take body weight.
    top, bottom : float, mm
        Above ``top`` the head alone, below ``bottom`` the body alone, a smoothstep between.
    faces : (f, 3) int, optional
        The mesh's triangles: only its parts that reach ``bottom`` or hold a moving vertex take
        body weight (:func:`head_parts`). Without them the band is a cut in height alone.

    Returns
    -------
    body : (n,) float32 in [0, 1], pivot : (3,) float64

    Raises
    ------
    RigError
        A band that reaches a vertex the markers move (the blend would cut through the face), or
        one that holds no vertex.
    """
    return _neck_weights(vertices, static, top, bottom, faces)[:2]


def _neck_weights(vertices, static, top, bottom, faces) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`neck_weights`, and how many parts below ``top`` stay with the head (0 without faces)."""
    top, bottom = check_neck_band((top, bottom))
    v = np.asarray(vertices, dtype=np.float64)
    static = np.asarray(static, dtype=bool)
    y = v[:, 1]
    if not static.any():
        raise RigError("a neck blend needs static vertices below the face (the markers move every vertex of this mesh), got none")
    moving = ~static & (y < top)
    if moving.any():
        i = int(np.flatnonzero(~static)[np.argmin(y[~static])])
        raise RigError(f"the neck band's top ({top:g} mm) must lie below the vertices the markers move, got {int(moving.sum())} "
                       f"of them below it (the lowest, vertex {i}, at {y[i]:.1f} mm): give a top below {y[i]:.1f}")
    left, n_left = (np.zeros(len(v), bool), 0) if faces is None else head_parts(v, static, faces, top, bottom)
    takes = static & ~left
    inside = takes & (y < top) & (y > bottom)
    if not inside.any() and n_left:  # vertices in the band, all on parts that stay with the head
        raise RigError(f"the neck band ({bottom:g} to {top:g} mm) must hold vertices to blend, got only those of {n_left} "
                       f"mesh part{'' if n_left == 1 else 's'} that stay with the head (ending above its bottom, moved by no "
                       "marker): give a band that holds static vertices of the skin or of a part that reaches its bottom")
    if not inside.any():
        raise RigError(f"the neck band ({bottom:g} to {top:g} mm) must hold vertices to blend, got none (the mesh spans "
                       f"{y.min():.1f} to {y.max():.1f} mm along +Y)")
    t = np.clip((y - bottom) / (top - bottom), 0.0, 1.0)
    body = np.where(takes, 1.0 - t * t * (3.0 - 2.0 * t), 0.0)
    pivot = np.array([v[inside, 0].mean(), top, v[inside, 2].mean()])
    return body.astype(np.float32), pivot, n_left


def head_parts(vertices, static, faces, top: float, bottom: float) -> tuple[np.ndarray, int]:
    """The vertices below ``top`` that a neck blend leaves to the head, as a mask ``(n,)``, and
    how many parts (with a face) they make: the mesh's parts (connected through ``faces``) that
    end above ``bottom`` (no vertex at or below it; where the band runs off the mesh's bottom, no
    vertex at the mesh's lowest) and hold no moving vertex (none off ``static``), such as teeth,
    gums, a tongue or a beard modelled on its own."""
    v = np.asarray(vertices, dtype=np.float64)
    static = np.asarray(static, dtype=bool)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n_parts, part = vertex_components(len(v), f)
    used = np.zeros(len(v), dtype=bool)
    used[f.reshape(-1)] = True
    # a band that runs off the mesh's bottom (a head cropped at the neck): the parts at its lowest vertex reach it
    floor = max(bottom, float(v[used, 1].min())) if used.any() else bottom
    reaches = np.zeros(n_parts, dtype=bool)
    reaches[part[v[:, 1] <= floor]] = True  # the part goes down to the body
    reaches[part[~static]] = True  # the markers move it: the skin
    left = ~reaches[part] & (v[:, 1] < top)
    return left, int(np.unique(part[left & used]).size)  # a vertex in no face is no part to speak of


def add_neck(rig: Rig, top, bottom: float | None = None) -> Rig:
    """``rig`` with a neck blend over ``[bottom, top]`` (:func:`neck_weights` on the rig's parts),
    or the band of :func:`auto_neck_band` for ``top="auto"``; its provenance records the band
    (and whether it was chosen automatically) and how many parts below ``top`` stay with the
    head. A rig's face weights are unchanged."""
    auto = isinstance(top, str) and top == AUTO and bottom is None
    top, bottom = auto_neck_band(rig) if auto else check_neck_band((top, bottom))
    body, pivot, n_left = _neck_weights(rig.vertices, rig.static, top, bottom, rig.faces)
    prov = rig.provenance.copy()  # a plain dict of one's own, nested tables too
    prov.setdefault("parameters", {})["neck"] = [top, bottom]
    if auto:
        prov["parameters"]["neck_auto"] = True
    else:
        prov["parameters"].pop("neck_auto", None)
    counts = prov.setdefault("counts", {})
    counts["neck_blend"] = int(((body > 0) & (body < 1)).sum())
    counts["body"] = int((body == 1).sum())
    counts["neck_head_parts"] = n_left
    return dataclasses.replace(rig, body_weight=body, neck_pivot=pivot, provenance=prov)


def body_transforms(rig: Rig, head_transforms) -> np.ndarray:
    """Body transforms ``[I | T_f c - c]``, (F, 4, 4) for (F, 4, 4) head transforms, (4, 4) for one;
    the rig must have a neck blend."""
    if rig.neck_pivot is None:
        raise RigError("body transforms need a rig with a neck blend (build_rig(neck=...)), got one without")
    T = np.asarray(head_transforms, dtype=np.float64)
    if T.shape[-2:] != (4, 4) or T.ndim not in (2, 3):
        raise RigError(f"body transforms need (4, 4) or (F, 4, 4) head transforms, got {T.shape}")
    c = rig.neck_pivot
    B = np.tile(np.eye(4), T.shape[:-2] + (1, 1))
    B[..., :3, 3] = T[..., :3, :3] @ c + T[..., :3, 3] - c
    return B


def pose(rig: Rig, points, head_transforms) -> np.ndarray:
    """Head-space points of the rig's mesh (Eq. 8's ``(n, 3)`` or ``(F, n, 3)``) in capture space:
    ``T_f p``, plus ``b (I - R_f)(p - c)`` where the rig has a neck blend.

    Parameters
    ----------
    rig : Rig
    points : (n, 3) or (F, n, 3) float, head space, mm
    head_transforms : (4, 4) or (F, 4, 4) float, rigid, column-vector convention

    Returns
    -------
    Same shape and float dtype as ``points`` (float64 for other dtypes).
    """
    p = np.asarray(points)
    dt = p.dtype if p.dtype.kind == "f" else np.float64
    p = p.astype(dt, copy=False)
    T = np.asarray(head_transforms, dtype=dt)
    if T.shape[-2:] != (4, 4) or T.ndim not in (2, 3) or p.shape[-2:] != (rig.n_vertices, 3):
        raise RigError(f"pose needs ({rig.n_vertices}, 3) or (F, {rig.n_vertices}, 3) points and (4, 4) or (F, 4, 4) "
                       f"transforms, got {p.shape} and {T.shape}")
    out = apply_transforms(p, T)
    if rig.body_weight is None:
        return out
    b = rig.body_weight
    rows = np.flatnonzero(b)  # only the neck and body rows move off the head
    q = p[..., rows, :] - rig.neck_pivot.astype(dt)  # (r, 3) or (F, r, 3) about the pivot
    Rq = apply_transforms(q, _rotations(T))  # R q
    out[..., rows, :] += b[rows, None].astype(dt) * (q - Rq)  # b (I - R)(p - c)
    return out


def _rotations(T: np.ndarray) -> np.ndarray:
    """(4, 4) or (F, 4, 4) transforms with their translations zeroed."""
    R = T.copy()
    R[..., :3, 3] = 0.0
    return R


def neck_summary(rig: Rig) -> str | None:
    """One line on the rig's neck blend for summaries (None without one)."""
    if not rig.has_neck:
        return None
    params = rig.provenance.get("parameters")
    params = params if isinstance(params, dict) else {}
    try:
        given = check_neck_band(params.get("neck"))
    except RigError:
        given = None
    if isinstance(given, tuple):
        top, bottom = given
        auto = bool(params.get("neck_auto"))
        band = f" from {top:.1f} to {bottom:.1f} mm (+Y, auto)" if auto else f" from {top:g} to {bottom:g} mm (+Y)"
    else:  # a rig file whose provenance does not say (or not in numbers, or not a table): no band text
        band = ""
    b = rig.body_weight
    c = rig.neck_pivot
    counts = rig.provenance.get("counts")
    kept = counts.get("neck_head_parts") if isinstance(counts, dict) else None
    parts = ""
    if is_number(kept) and kept > 0:  # a rig made before parts were told apart says nothing
        parts = f"; {kept:g} mesh part{'' if kept == 1 else 's'} below the top stay{'s' if kept == 1 else ''} with the head"
    return (f"neck blend: {int(((b > 0) & (b < 1)).sum())} vertices{band}, {int((b == 1).sum())} on the body; "
            f"pivot ({c[0]:.1f}, {c[1]:.1f}, {c[2]:.1f}) mm{parts}")
