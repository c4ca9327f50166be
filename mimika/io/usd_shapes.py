"""UsdSkel blend-shape export of solved shape curves (:func:`mimika.engine.solve.solve_shapes`).

:func:`write_blendshapes` writes the blendshape rig and its solved weight curves as one
``.usd``/``.usda``/``.usdc``/``.usdz`` that DCC tools import as a mesh with shape keys (morph
targets) animated by the curves, on a one-joint skeleton that carries the head motion::

    /Face                  SkelRoot (defaultPrim, kind component); extent per frame
      Skeleton             one joint "head"; bind = rest = identity; skel:animationSource
                           (jaw=: and "head/jaw", binding no vertex, as write_skel's)
      Animation            SkelAnimation: joints ["head"], translations/rotations (the head
                           transform per frame, or identity), scales (1), blendShapes (the
                           shapes' USD names), blendShapeWeights per solved frame
      Head                 Mesh: neutral points, faces, faceVarying primvars:st (with a mesh);
                           every vertex bound to "head" with weight 1; skel:blendShapes,
                           skel:blendShapeTargets -> the BlendShape children;
                           mimika:shapeNames (the original names, in skel:blendShapes order)
        <shape>            BlendShape: pointIndices + offsets, only the vertices it moves
                           (one zero offset for a shape that moves none)
      Looks/Material       UsdPreviewSurface (+ texture), as :func:`mimika.io.usd.write_skel`

UsdSkel's blend shapes then its skinning give ``H_f (neutral + sum_s w_f,s delta_s)``, i.e.
:func:`~mimika.engine.solve.shape_points` followed by the head transform (float32). A frame
whose weights are NaN (no marker visible) gets no weight sample: USD interpolates the weights
between its neighbours there (held beyond the first and last solved frame), and the report says
how many frames that was. Stage metadata follows :func:`~mimika.io.usd.write_skel`: ``upAxis`` Y,
``metersPerUnit`` 0.001 (mm; ``stage_units`` writes cm or m instead), ``timeCodesPerSecond`` = ``framesPerSecond`` = the rate,
start/end time codes the curves' first and last frame numbers.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, Vt

from mimika._atomic import check_not_input
from mimika.engine._checks import real_array, short_repr
from mimika.engine.deform import apply_transforms
from mimika.engine.neck import pose
from mimika.engine.records import ExampleShapes
from mimika.engine.rig import APPEARANCE_TOLERANCE_MM, Rig
from mimika.engine.solve import shape_points
from mimika.errors import ExportError
from mimika.io.usd import (
    ROOT,
    SHAPE_NAMES_ATTR,
    SOLVE_PARAMETERS_ATTR,
    SUFFIXES,
    _author_jaw_attributes,
    _check_jaw,
    _matrices,
    _scale_translations,
    _stage_metadata,
    _write_stage,
    stage_scale,
)
from mimika.io.usd_mesh import appearance_of, define_material, define_mesh, extents
from mimika.io.usd_skel import BODY_JOINT, HEAD_JOINT, JAW_JOINT, _unique_identifiers, check_head_transforms, jaw_joint, neck_bind_rest, neck_translations, quats_from_matrices

__all__ = ["write_blendshapes", "BlendShapeExportReport", "shape_identifiers", "usd_weights", "SHAPE_NAMES_ATTR"]

#: Frames per chunk of the per-frame bounds (memory: chunk x n x 3 float64).
_CHUNK = 64


@dataclass(frozen=True)
class BlendShapeExportReport:
    """What :func:`write_blendshapes` wrote.

    Attributes
    ----------
    path : Path
    n_frames : int
        Frames of the curves (time codes ``start_frame..end_frame``).
    n_samples : int
        Frames with a ``blendShapeWeights`` sample (solved weights).
    n_skipped : int
        Frames whose weights are NaN: no sample (USD interpolates between its neighbours).
    n_vertices, n_shapes : int
    shape_names : tuple of str
        The shapes' USD names (valid, unique identifiers), in the shapes' order.
    original_names : tuple of str
        The names as given (``shapes.names``), also written as ``mimika:shapeNames``.
    renamed : int
        How many names had to change to become valid, unique USD identifiers.
    empty_shapes : int
        Shapes that move no vertex (written as vertex 0 with a zero offset, so that importers
        keep them and their curves: Blender drops a blend shape without offsets).
    sparse_points : int
        Offsets written over all shapes (the vertices each shape moves, summed).
    head_motion : bool
        Whether the head joint carries head transforms (else identity).
    rate : float
    start_frame, end_frame : int
    texture : Path or None
    seconds : float
    bytes : int
    stage_units : str
        The file's length unit (``stage_units=``).
    """

    path: Path
    n_frames: int
    n_samples: int
    n_skipped: int
    n_vertices: int
    n_shapes: int
    shape_names: tuple[str, ...]
    original_names: tuple[str, ...]
    renamed: int
    empty_shapes: int
    sparse_points: int
    head_motion: bool
    rate: float
    start_frame: int
    end_frame: int
    texture: Path | None
    seconds: float
    bytes: int
    stage_units: str = "mm"


def shape_identifiers(names) -> tuple[str, ...]:
    """Valid, unique USD prim names for shape names: ``Tf.MakeValidIdentifier``, de-duplicated
    with ``_2``, ``_3``, ... ignoring case (Blender keys shape keys by name; a DCC on a
    case-insensitive file system or with case-blind lookups must not merge two)."""
    return _unique_identifiers(names, fallback="shape")


class _Surface:
    """The shapes' neutral mesh in the form :func:`~mimika.io.usd_mesh.appearance_of` checks a
    contract mesh against (a rig's ``vertices``, ``faces``, ``n_vertices``, ``mesh_mismatch``)."""

    mesh_mismatch = Rig.mesh_mismatch

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices = vertices
        self.faces = faces
        self.n_vertices = vertices.shape[0]


# ---------------------------------------------------------------------------- inputs
def _check_faces(faces, n: int) -> np.ndarray:
    try:
        f = np.asarray(faces)
    except (TypeError, ValueError):
        f = np.zeros(0)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1 or f.dtype.kind not in "iu":
        raise ExportError(f"faces must be (f, 3) vertex indices (integers, f >= 1), got {f.dtype} of shape {f.shape}")
    if f.min() < 0 or f.max() >= n:
        raise ExportError(f"faces must index the shapes' {n} vertices, got indices {int(f.min())}..{int(f.max())}")
    return f.astype(np.int64)


def _check_curves(curves, shapes: ExampleShapes) -> tuple[np.ndarray, np.ndarray, float]:
    """(weights (F, S) float64, frame numbers (F,), rate) of ShapeCurves that match the shapes."""
    if not all(hasattr(curves, a) for a in ("names", "weights", "rate", "first_frame")):
        raise ExportError(f"curves must be ShapeCurves (mimika.engine.solve.solve_shapes), got {type(curves).__name__}")
    names = tuple(curves.names)
    if names != shapes.names:
        if len(names) != len(shapes.names):
            raise ExportError(f"curves must be of the {shapes.n_shapes} shapes, got {len(names)} curves")
        i = next(i for i, (a, b) in enumerate(zip(names, shapes.names)) if a != b)
        raise ExportError(f"curves names must equal the shapes' names in order, got {names[i]!r} where the shapes have {shapes.names[i]!r} (shape {i})")
    W = np.asarray(curves.weights, dtype=np.float64)
    if W.ndim != 2 or W.shape[0] < 1 or W.shape[1] != shapes.n_shapes:
        raise ExportError(f"curves weights must be (F, {shapes.n_shapes}) with F >= 1, got {W.shape}")
    nan = np.isnan(W)
    bad = np.isinf(W).any(axis=1) | (nan.any(axis=1) & ~nan.all(axis=1))
    if bad.any():
        raise ExportError(f"curves weights must be finite, or NaN across a whole frame (not solved), got {int(bad.sum())} "
                          f"frames with inf or some NaN (first: frame index {int(np.flatnonzero(bad)[0])})")
    if nan.all():
        raise ExportError(f"curves hold no solved frame (all {W.shape[0]} are NaN: no marker was visible)")
    rate = curves.rate
    if rate is None or not np.isfinite(float(rate)) or float(rate) <= 0:
        raise ExportError(f"curves must have a rate (Hz, a positive number; solved from a take), got {rate!r}")
    frames = np.asarray(curves.first_frame + np.arange(W.shape[0]), dtype=np.float64)
    return W, frames, float(rate)


def _sparse(deltas: np.ndarray, scale: float = 1.0) -> tuple[list[tuple[np.ndarray, np.ndarray]], int]:
    """Per shape, (point indices (k,) int32, offsets (k, 3) float32, times ``scale``, the
    stage's units): the vertices whose offset, as written (float32), is non-zero; and how many
    shapes move no vertex. Such a shape gets vertex 0 with a zero offset: Blender 5.0.1 drops a
    blend shape with no offsets ("No offsets for blend shape"), and its curve with it."""
    out, empty = [], 0
    for d in deltas:
        d32 = (d if scale == 1.0 else d * scale).astype(np.float32)
        idx = np.flatnonzero((d32 != 0).any(axis=1)).astype(np.int32)
        if idx.size == 0:
            idx, empty = np.zeros(1, dtype=np.int32), empty + 1
        out.append((idx, np.ascontiguousarray(d32[idx])))
    return out, empty


def usd_weights(weights, frames) -> np.ndarray:
    """(F, S) float64: a solve's ``weights`` (F, S) as USD (and Blender) play the blend-shape
    export of :func:`write_blendshapes` at ``frames`` (F,), the curves' frame numbers: an
    unsolved row (NaN, no weight sample in the file) takes the linear interpolation of the solved
    rows beside it, and the first or last solved row's weights before or after it. A new array.

    Raises :class:`ExportError` for weights that are not (F, S) numbers, frames that are not (F,)
    and increasing, or no solved row.
    """
    W, t = real_array(weights), real_array(frames)
    if W is None or W.ndim != 2 or t is None or t.shape != (W.shape[0],):
        raise ExportError(f"weights must be (F, S) numbers and frames (F,) frame numbers, got "
                          f"{np.shape(weights)} and {np.shape(frames)}")
    if not (np.isfinite(t).all() and (np.diff(t) > 0).all()):
        raise ExportError(f"frames must be finite and increasing, got {short_repr(frames)}")
    ok = ~np.isnan(W).any(axis=1)
    if not ok.any():
        raise ExportError("weights must have at least one solved (not NaN) row, got none")
    if ok.all():
        return W  # real_array's copy
    return np.stack([np.interp(t, t[ok], W[ok, s]) for s in range(W.shape[1])], axis=1)


# ---------------------------------------------------------------------------- authoring
def _author(stage, shapes: ExampleShapes, faces, W, frames, rate, H, idents, sparse, appearance, texture_asset, rig,
            jaw=None, settings: str | None = None, units=(1.0, 0.001)) -> None:
    s, mpu = units  # usd.stage_scale: lengths in mm until authored, then times s
    _stage_metadata(stage, mpu, rate, frames, "UsdSkel blend-shape export of solved shape curves")
    root_path = f"/{ROOT}"
    root = UsdSkel.Root.Define(stage, root_path)
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)
    n = shapes.neutral.shape[0]

    mesh = define_mesh(stage, f"{root_path}/Head", shapes.neutral * s, faces, appearance, normals=False)
    if appearance.uv is not None:
        UsdGeom.Scope.Define(stage, f"{root_path}/Looks")
        mat = define_material(stage, f"{root_path}/Looks/Material", texture_asset)
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)

    # the head joint; with a neck blend a body joint above it, both bound at the pivot (usd_skel)
    neck = rig is not None and rig.has_neck
    joints = [BODY_JOINT, f"{BODY_JOINT}/{HEAD_JOINT}"] if neck else [HEAD_JOINT]
    K = len(joints)  # the joints the mesh is bound to (a jaw joint binds nothing)
    names = [BODY_JOINT, HEAD_JOINT] if neck else [HEAD_JOINT]
    bind, rest = neck_bind_rest(rig.neck_pivot) if neck else (np.eye(4)[None], np.eye(4)[None])
    if jaw is not None:  # the head's child, bound at the jaw's pivot (usd_skel.jaw_joint)
        jb, jr, T_jaw, Q_jaw = jaw_joint(jaw, rig.neck_pivot if neck else None)
        joints, names = joints + [f"{joints[-1]}/{JAW_JOINT}"], names + [JAW_JOINT]
        bind, rest = np.concatenate([bind, jb[None]]), np.concatenate([rest, jr[None]])
    J = len(joints)
    skel = UsdSkel.Skeleton.Define(stage, f"{root_path}/Skeleton")
    skel.CreateJointsAttr(Vt.TokenArray(joints))
    skel.CreateJointNamesAttr(Vt.TokenArray(names))
    skel.CreateBindTransformsAttr(_matrices(_scale_translations(bind, s)))
    skel.CreateRestTransformsAttr(_matrices(_scale_translations(rest, s)))
    if jaw is not None:
        _author_jaw_attributes(skel, jaw, s)
    anim = UsdSkel.Animation.Define(stage, f"{root_path}/Animation")
    anim.CreateJointsAttr(Vt.TokenArray(joints))
    if settings is not None:  # what solved the curves (ShapeCurves.parameters), for mimika info
        anim.GetPrim().CreateAttribute(SOLVE_PARAMETERS_ATTR, Sdf.ValueTypeNames.String, custom=True,
                                       variability=Sdf.VariabilityUniform).Set(settings)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    anim.CreateScalesAttr(Vt.Vec3hArray.FromNumpy(np.ones((J, 3), dtype=np.float16)))  # Blender needs them
    tr, rot = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr()
    times = [Usd.TimeCode(float(t)) for t in frames]
    quat_id = np.zeros((J, 4), dtype=np.float32)
    quat_id[:, 3] = 1.0  # (x, y, z, w)
    still = neck_translations(rig.neck_pivot, None, 1)[0] if neck else np.zeros((1, 3), dtype=np.float32)
    if H is None and jaw is None:
        tr.Set(Vt.Vec3fArray.FromNumpy((still * s).astype(np.float32)))
        rot.Set(Vt.QuatfArray.FromNumpy(quat_id))
    else:
        T = np.zeros((len(frames), J, 3), dtype=np.float64)
        Q = np.broadcast_to(quat_id, (len(frames), J, 4)).copy()
        if H is None:
            T[:, :K] = still
        else:
            T[:, :K] = neck_translations(rig.neck_pivot, H, len(frames)) if neck else H[:, None, :3, 3].astype(np.float32)
            Q[:, K - 1] = quats_from_matrices(H[:, :3, :3])[:, [1, 2, 3, 0]]  # the head's: (w, x, y, z) -> (x, y, z, w)
        if jaw is not None:
            T[:, K], Q[:, K] = T_jaw, Q_jaw
        T = (T * s).astype(np.float32)  # in mm until here: one rounding (float32 inputs stay exact at s = 1)
        with Sdf.ChangeBlock():
            for i, t in enumerate(times):  # the head transform is known on every frame, solved or not
                tr.Set(Vt.Vec3fArray.FromNumpy(T[i]), t)
                rot.Set(Vt.QuatfArray.FromNumpy(Q[i]), t)

    tokens = Vt.TokenArray(list(idents))
    anim.CreateBlendShapesAttr(tokens)
    bw = anim.CreateBlendShapeWeightsAttr()
    W32 = W.astype(np.float32)
    with Sdf.ChangeBlock():
        for i, t in enumerate(times):
            if not np.isnan(W[i, 0]):  # an unsolved frame gets no sample: neither NaN nor 0
                bw.Set(Vt.FloatArray.FromNumpy(W32[i]), t)

    targets = []
    for ident, (idx, off) in zip(idents, sparse):
        bs = UsdSkel.BlendShape.Define(stage, f"{root_path}/Head/{ident}")
        bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(off))
        bs.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(idx))
        targets.append(bs.GetPath())

    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    if neck:  # every vertex: the head (1) with 1 - b, the body (0) with b
        ji = np.tile(np.array([1, 0], dtype=np.int32), n)
        b = rig.body_weight.astype(np.float64)
        jw = np.stack([1.0 - b, b], axis=1).astype(np.float32).reshape(-1)
    else:
        ji, jw = np.zeros(n, dtype=np.int32), np.ones(n, dtype=np.float32)
    binding.CreateJointIndicesPrimvar(False, K).Set(Vt.IntArray.FromNumpy(ji))
    binding.CreateJointWeightsPrimvar(False, K).Set(Vt.FloatArray.FromNumpy(jw))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    binding.CreateBlendShapesAttr(tokens)
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    names = mesh.GetPrim().CreateAttribute(SHAPE_NAMES_ATTR, Sdf.ValueTypeNames.StringArray, custom=True,
                                           variability=Sdf.VariabilityUniform)
    names.Set(Vt.StringArray(list(shapes.names)))

    # the face's bounds per frame on the SkelRoot, as USD plays the file (unsolved frames:
    # interpolated weights), from shape_points and the head motion, which UsdSkel reproduces
    Wu = usd_weights(W, frames)
    ext = root.CreateExtentAttr()
    E = np.empty((len(frames), 2, 3), dtype=np.float32)
    for f0 in range(0, len(frames), _CHUNK):
        P = shape_points(shapes, Wu[f0 : f0 + _CHUNK])
        if H is not None:
            P = apply_transforms(P, H[f0 : f0 + _CHUNK]) if rig is None else pose(rig, P, H[f0 : f0 + _CHUNK])
        E[f0 : f0 + P.shape[0]] = extents(P if s == 1.0 else P * s)
    with Sdf.ChangeBlock():
        for i, t in enumerate(times):
            ext.Set(Vt.Vec3fArray.FromNumpy(E[i]), t)


def write_blendshapes(path, shapes: ExampleShapes, faces, curves, *, head_transforms=None, mesh=None,
                      rig: Rig | None = None, jaw=None, stage_units: str = "mm") -> BlendShapeExportReport:
    """Write a blendshape rig and its solved weight curves as UsdSkel blend shapes, atomically.

    Parameters
    ----------
    path : str or PathLike
        ``.usd`` (binary), ``.usda``, ``.usdc`` or ``.usdz`` (a texture goes inside a usdz,
        otherwise beside the file as ``<stem>_basecolor.png``).
    shapes : ExampleShapes
        The blendshape rig: neutral (n, 3) mm and deltas (S, n, 3) mm.
    faces : (f, 3) int
        The mesh's triangles (a rig's ``faces``).
    curves : ShapeCurves
        From :func:`~mimika.engine.solve.solve_shapes`, with ``names == shapes.names`` and a rate.
        Each frame number becomes a time code; a NaN row (nothing solved) gets no sample.
    head_transforms : (F, 4, 4) float, optional
        Rigid head transforms (head space -> capture space, column vectors), one per curve
        frame, carried by the ``head`` joint; identity when None.
    mesh : trimesh.Trimesh, optional
        The shapes' neutral mesh as :func:`mimika.io.read_mesh` returns it (same faces, every
        vertex within 0.01 mm), for UVs and the base-colour texture, as for ``write_skel``.
    rig : Rig, optional
        The rig of the shapes' mesh: with a neck blend (:mod:`mimika.engine.neck`), a ``body``
        joint above the ``head`` keeps its orientation, as :func:`~mimika.io.usd.write_skel`
        writes it; its mesh must then be the shapes' (within 0.01 mm). Without one (or without a
        rig) the whole mesh follows the head.
    jaw : JawMotion, optional
        :func:`mimika.engine.jaw.fit_jaw` of the curves' frames: a joint ``head/jaw`` that carries
        the jaw's turn and binds no vertex, as :func:`~mimika.io.usd.write_skel` writes it.
    stage_units : ``"mm"`` (default), ``"cm"`` or ``"m"``
        The file's length unit, as for :func:`~mimika.io.usd.write_skel`: points, offsets, joint
        translations, extents and the jaw pivot are authored in it.

    Returns
    -------
    BlendShapeExportReport

    Raises
    ------
    ExportError
        Wrong suffix; faces, curves or head transforms that do not match the shapes; curves
        with inf, partly NaN frames, no solved frame or no rate; a mesh that is not the shapes';
        USD failing to write. The file at ``path`` is untouched then.
    """
    t0 = time.perf_counter()
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ExportError(f"USD output must end in one of {list(SUFFIXES)}, got {path.name!r}")
    if not isinstance(shapes, ExampleShapes):
        raise ExportError(f"shapes must be ExampleShapes, got {type(shapes).__name__}")
    units = stage_scale(stage_units)
    n = shapes.neutral.shape[0]
    f = _check_faces(faces, n)
    W, frames, rate = _check_curves(curves, shapes)
    H = None if head_transforms is None else check_head_transforms(head_transforms, W.shape[0])
    if jaw is not None:
        _check_jaw(jaw, W.shape[0])
    if rig is not None:
        if not isinstance(rig, Rig):
            raise ExportError(f"rig must be the Rig of the shapes' mesh, got {type(rig).__name__}")
        off = rig.mesh_mismatch(shapes.neutral, f) if rig.has_neck else None
        rig = rig if rig.has_neck else None  # only a neck blend uses the rig
        if off is not None:
            raise ExportError(f"rig must be the Rig of the shapes' mesh ({n} vertices, these faces, within "
                              f"{APPEARANCE_TOLERANCE_MM} mm), got a rig of {off}")
    appearance = appearance_of(mesh, _Surface(shapes.neutral, f))
    idents = shape_identifiers(shapes.names)
    sparse, empty = _sparse(shapes.deltas, units[0])
    tex_name = f"{path.stem}_basecolor.png" if appearance.texture is not None else None
    if tex_name is not None and path.suffix.lower() != ".usdz":  # the texture beside the layer must not be the mesh's own
        check_not_input(path.parent / tex_name, (getattr(mesh, "metadata", {}) or {}).get("mimika_inputs", []))
    asset = None if tex_name is None else f"./{tex_name}"
    _, texture_path = _write_stage(
        path, lambda stage: _author(stage, shapes, f, W, frames, rate, H, idents, sparse, appearance, asset, rig, jaw,
                                    json.dumps(dict(curves.parameters), sort_keys=True), units),
        appearance.texture, tex_name)
    solved = int((~np.isnan(W[:, 0])).sum())
    return BlendShapeExportReport(
        path=path,
        n_frames=W.shape[0],
        n_samples=solved,
        n_skipped=W.shape[0] - solved,
        n_vertices=n,
        n_shapes=shapes.n_shapes,
        shape_names=idents,
        original_names=shapes.names,
        renamed=sum(a != b for a, b in zip(idents, shapes.names)),
        empty_shapes=empty,
        sparse_points=sum(idx.size for idx, _ in sparse),
        head_motion=H is not None,
        rate=rate,
        start_frame=int(frames[0]),
        end_frame=int(frames[-1]),
        texture=texture_path,
        seconds=time.perf_counter() - t0,
        bytes=os.path.getsize(path),
        stage_units=stage_units,
    )
