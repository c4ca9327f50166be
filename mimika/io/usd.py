"""UsdSkel export of a rigged, animated face (METHOD.md §11) and the checks that read it back.

:func:`write_skel` writes one ``.usd``/``.usda``/``.usdc``/``.usdz`` (``.usd``: USD's default,
the binary crate format, as ``.usdc``)::

    /Face                  SkelRoot (defaultPrim; an Xform with point_cache=True)
      Skeleton             joints "head", "head/<marker>"...; bind = rest = neutral markers
                           (a neck blend: "body", "body/head", "body/head/<marker>"..., docs/usd.md)
        (mimika:markerLabels  the original marker labels, in joint order after "head")
                           (jaw=: a last joint "head/jaw", bound at the jaw's pivot, carrying
                           the jaw's turn and travel and no skin; mimika:jawMarkers, mimika:jawPivot)
      Animation            SkelAnimation: translations (head t_f; markers in head space),
                           rotations (head R_f; identity), scales (1), one sample per frame
      Head                 Mesh: rest points, faceVarying primvars:st, skel:jointIndices
                           / jointWeights (vertex, elementSize 6), geomBindTransform; normals
                           only when asked (rest normals are wrong on a moving face)
      Looks                Scope
        Material           UsdPreviewSurface + UsdUVTexture + UsdPrimvarReader_float2
      Markers              Points (optional): marker positions per frame, capture space
      Camera               Camera (optional)

The SkelRoot's ``extent`` is time-sampled: the bounds of the skinned mesh at every frame (a
DCC culls and frames by it; the Mesh's own extent is its rest points'). Stage metadata:
``upAxis`` Y, ``metersPerUnit`` 0.001 (mm; ``stage_units="cm"`` or ``"m"`` writes every length
in that unit instead), ``timeCodesPerSecond`` =
``framesPerSecond`` = the rate, start/end time codes. UsdSkel skinning of the file equals
Eq. 8 followed by the head transform (see :mod:`mimika.io.usd_skel`).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Kind, Sdf, Tf, Usd, UsdGeom, UsdShade, UsdSkel, UsdUtils, UsdValidation, Vt

from mimika._atomic import atomic_path, check_not_input, check_output_path
from mimika.engine._checks import freeze_arrays, is_number, is_whole, real_array, short_repr
from mimika.engine.deform import apply_transforms, iter_deform
from mimika.engine.neck import pose
from mimika.engine.rig import N_INFLUENCES, Rig
from mimika.engine.weights import NEG_TOL
from mimika.errors import ExportError, RigError
from mimika.io._takecheck import UNIT_SCALE
from mimika.io.usd_mesh import Incidence, appearance_of, define_material, define_mesh, extents, write_texture
from mimika.io.usd_skel import (
    BODY_JOINT,
    HEAD_JOINT,
    JAW_JOINT,
    jaw_joint,
    check_head_transforms,
    influence_error,
    iter_weighted,
    joint_names,
    marker_joint_offset,
    neck_bind_rest,
    neck_translations,
    quats_from_matrices,
    skin_weights,
    written_weight_matrix,
)

__all__ = [
    "write_skel",
    "UsdExportReport",
    "UsdSkelContents",
    "read_skel",
    "skinned_points",
    "usd_summary",
    "validate_usd",
    "SUFFIXES",
    "ROOT",
    "LABELS_ATTR",
    "SHAPE_NAMES_ATTR",
    "STAGE_UNITS",
    "stage_scale",
]

#: File suffixes :func:`write_skel` writes.
SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
#: Name of the root prim (the defaultPrim).
ROOT = "Face"
#: Attribute on the Skeleton holding the original marker labels (joint order, after the head).
LABELS_ATTR = "mimika:markerLabels"
#: Attributes on the Skeleton of an export with a jaw joint: the jaw markers, and its pivot (mm, head space).
JAW_MARKERS_ATTR = "mimika:jawMarkers"
JAW_PIVOT_ATTR = "mimika:jawPivot"
#: Attribute on the Mesh of a blend-shape export (:mod:`mimika.io.usd_shapes`) holding the
#: shapes' original names, in ``skel:blendShapes`` order.
SHAPE_NAMES_ATTR = "mimika:shapeNames"
#: Attribute on the SkelAnimation of a blend-shape export: the solve's parameters
#: (``ShapeCurves.parameters``: ridge, smooth, bounds, calibration, ...) as JSON.
SOLVE_PARAMETERS_ATTR = "mimika:solveParameters"
_MARKER_WIDTH_MM = 4.0
#: The length units a USD export can be written in (``stage_units=``, ``--stage-units``) and
#: their ``metersPerUnit``: mm (the default, mimika's own), cm (Maya's and Unreal's scene unit,
#: USD's fallback) and m (Houdini's, Blender's).
STAGE_UNITS = {"mm": 0.001, "cm": 0.01, "m": 1.0}
#: Modification time given to the members of a .usdz package (2000-01-01 UTC), for byte-identical packages.
_USDZ_MTIME = 946684800


@dataclass(frozen=True)
class UsdExportReport:
    """What :func:`write_skel` wrote.

    Attributes
    ----------
    path : Path
    mode : str
        ``"skel"`` (UsdSkel skinning) or ``"point_cache"`` (time-sampled points).
    n_frames, n_vertices, n_joints : int
        Joints include the head (``n_joints = m + 1``, a neck blend's body and a jaw joint one
        more each; 0 in point-cache mode).
    joints : tuple of str
        Joint paths, ``"head"`` then ``"head/<name>"``.
    rate : float
        Hz; also ``timeCodesPerSecond`` and ``framesPerSecond``.
    start_frame, end_frame : int
        First and last time code.
    max_influences : int
        Influences per vertex in the file (6 unless truncated; 0 in point-cache mode).
    influence_error_max_mm, influence_error_rms_mm : float
        Error the truncation adds to the full six-weight Eq. 8 over the exported frames (0 when
        nothing was truncated).
    negative_weights : int
        Vertex-joint weights in the file below ``-NEG_TOL`` (1e-6; UsdSkel applies them
        linearly); :func:`~mimika.io.usd_skel.skin_weights` writes float rounding of a zero as 0.
    texture : Path or None
        The texture written beside the file (None for usdz, where it is inside).
    seconds : float
        Wall time of the export.
    bytes : int
        Size of the written file.
    stage_units : str
        The file's length unit, ``"mm"``, ``"cm"`` or ``"m"`` (``stage_units=``).
    """

    path: Path
    mode: str
    n_frames: int
    n_vertices: int
    n_joints: int
    joints: tuple[str, ...]
    rate: float
    start_frame: int
    end_frame: int
    max_influences: int
    influence_error_max_mm: float
    influence_error_rms_mm: float
    negative_weights: int
    texture: Path | None
    seconds: float
    bytes: int
    stage_units: str = "mm"


# ---------------------------------------------------------------------------- inputs
def stage_scale(units) -> tuple[float, float]:
    """``(factor, metersPerUnit)`` of a stage written in ``units`` (``"mm"``, ``"cm"`` or ``"m"``):
    every length mimika holds in mm is multiplied by ``factor`` (1, 0.1, 0.001) as it is
    authored. Raises ExportError for other units."""
    if not isinstance(units, str) or units not in STAGE_UNITS:
        raise ExportError(f"stage_units must be one of {list(STAGE_UNITS)}, got {short_repr(units)}")
    return 1.0 / UNIT_SCALE[units], STAGE_UNITS[units]


def _scale_translations(M: np.ndarray, s: float) -> np.ndarray:
    """(..., 4, 4) rigid transforms with their translations multiplied by ``s`` (a change of
    length unit: the rotations stay)."""
    if s == 1.0:
        return M
    M = np.array(M, dtype=np.float64)
    M[..., :3, 3] *= s
    return M


def _motion(rig: Rig, motion, labels, rate, head_transforms, start_frame):
    """Resolve positions (rig order, float64), rate, head transforms and first time code.

    ``motion`` is a :class:`~mimika.engine.Take`, any object with ``labels``, ``positions`` and
    ``rate`` (optionally ``first_frame`` and ``head_transforms``), a
    :class:`~mimika.engine.Retarget` (its head-space ``take`` and its ``head_transforms``), or an
    (F, m, 3) array (rig order unless ``labels`` names its columns).
    """
    if not hasattr(motion, "positions") and hasattr(motion, "take") and hasattr(motion, "head_transforms"):
        if head_transforms is None:  # a Retarget: head-space take, head motion in the target's space
            head_transforms = motion.head_transforms
        motion = motion.take
    if hasattr(motion, "positions") and hasattr(motion, "labels"):
        pos = np.asarray(motion.positions, dtype=np.float64)
        labels = tuple(motion.labels) if labels is None else labels
        rate = getattr(motion, "rate", None) if rate is None else rate
        start_frame = getattr(motion, "first_frame", 1) if start_frame is None else start_frame
        if head_transforms is None:
            head_transforms = getattr(motion, "head_transforms", None)
    else:
        pos = np.asarray(motion, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 3 or pos.shape[0] < 1:
        raise ExportError(f"marker positions must be (F, m, 3) with F >= 1, got {pos.shape}")
    if labels is not None:
        if len(labels) != pos.shape[1]:
            raise ExportError(f"labels must name the {pos.shape[1]} position columns, got {len(labels)}")
        try:
            pos = pos[:, rig.order_of(tuple(labels))]
        except RigError as exc:
            raise ExportError(str(exc)) from None
    elif pos.shape[1] != rig.n_markers:
        raise ExportError(f"positions must have the rig's {rig.n_markers} markers (rig order), got {pos.shape[1]}")
    if rate is None:
        raise ExportError("rate (Hz) is required when positions are given as an array")
    rate = float(rate)
    if not np.isfinite(rate) or rate <= 0:
        raise ExportError(f"rate must be a positive number of Hz, got {rate!r}")
    missing = ~np.isfinite(pos).all(axis=-1)  # (F, m)
    if missing.any():
        f, k = (int(a[0]) for a in np.nonzero(missing))
        raise ExportError(
            f"marker positions must be complete for USD, got {int(missing.sum())} missing samples "
            f"(first: marker {rig.labels[k]!r} at frame index {f}); fill the gaps first"
        )
    F = pos.shape[0]
    H = None if head_transforms is None else check_head_transforms(head_transforms, F)
    return pos, rate, H, int(1 if start_frame is None else start_frame)


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(F, 3): ``v`` (3,) rotated by unit quaternions ``q`` (F, 4) (w, x, y, z)."""
    w, u = q[:, :1], q[:, 1:]
    uv = np.cross(u, v)
    return v + 2.0 * (w * uv + np.cross(u, uv))


def _matrices(T: np.ndarray) -> Vt.Matrix4dArray:
    """(J, 4, 4) column-vector transforms -> Gf's row-vector Matrix4dArray."""
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(T.transpose(0, 2, 1)))


def _camera_matrix(camera) -> tuple[np.ndarray, dict]:
    if isinstance(camera, dict):
        T, opts = camera.get("transform"), {k: v for k, v in camera.items() if k != "transform"}
    else:
        T, opts = camera, {}
    given, T = T, real_array(T)
    if T is None:
        raise ExportError(f"camera must be a finite (4, 4) camera-to-world matrix or {{'transform': ...}}, got {short_repr(given)}")
    if T.shape != (4, 4):
        raise ExportError(f"camera must be a finite (4, 4) camera-to-world matrix or {{'transform': ...}}, got shape {T.shape}")
    if not np.isfinite(T).all() or not np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise ExportError(f"camera transform must be finite with last row (0, 0, 0, 1) (x' = R x + t), got last row {T[3].tolist()}"
                          + ("" if np.isfinite(T).all() else " and non-finite entries"))
    unknown = set(opts) - {"focal_length", "horizontal_aperture", "vertical_aperture", "clipping_range"}
    if unknown:
        raise ExportError(f"camera keys must be transform/focal_length/horizontal_aperture/vertical_aperture/clipping_range, got {sorted(unknown)}")
    for k in ("focal_length", "horizontal_aperture", "vertical_aperture"):
        if k in opts and not (is_number(opts[k]) and 0 < float(opts[k]) < np.inf):
            raise ExportError(f"camera {k} must be a positive finite number (mm), got {short_repr(opts[k])}")
    if "clipping_range" in opts:
        r = opts["clipping_range"]
        ok = isinstance(r, (tuple, list, np.ndarray)) and len(r) == 2 and all(is_number(x) for x in r)
        if not ok or not 0 < float(r[0]) < float(r[1]) < np.inf:
            raise ExportError(f"camera clipping_range must be (near, far) with 0 < near < far, finite (mm), got {short_repr(r)}")
    return T, opts


# ---------------------------------------------------------------------------- authoring
def _skinned_extents(rig: Rig, pos: np.ndarray, H, idx: np.ndarray, w: np.ndarray, *, chunk: int = 64,
                     scale: float = 1.0) -> np.ndarray:
    """(F, 2, 3) float32 min/max corners per frame of the mesh as the file skins it: Eq. 8 with
    the weights written (truncated ones with max_influences), then the head; times ``scale``
    (the stage's units)."""
    E = np.empty((pos.shape[0], 2, 3), dtype=np.float32)
    for f0, D in iter_weighted(written_weight_matrix(rig, idx, w), pos - rig.rest_markers, chunk=chunk):
        c = D.shape[1]
        P = rig.vertices[None] + D.transpose(1, 0, 2)  # (c, n, 3) Eq. 8 in head space
        if H is not None:
            P = pose(rig, P, H[f0 : f0 + c])
        E[f0 : f0 + c] = extents(P if scale == 1.0 else P * scale)
    return E


def _author_jaw_attributes(skel, jaw, scale: float = 1.0) -> None:
    """``mimika:jawMarkers`` and ``mimika:jawPivot`` (head space, in the stage's units: the mm
    pivot times ``scale``) on a Skeleton with a jaw joint."""
    jm = skel.GetPrim().CreateAttribute(JAW_MARKERS_ATTR, Sdf.ValueTypeNames.StringArray, custom=True,
                                        variability=Sdf.VariabilityUniform)
    jm.Set(Vt.StringArray(list(jaw.labels)))
    jp = skel.GetPrim().CreateAttribute(JAW_PIVOT_ATTR, Sdf.ValueTypeNames.Double3, custom=True,
                                        variability=Sdf.VariabilityUniform)
    jp.Set(Gf.Vec3d(*(float(v) * scale for v in jaw.pivot)))


def _check_jaw(jaw, n_frames: int) -> None:
    """Refuse a ``jaw=`` that is not a fitted jaw motion of ``n_frames`` frames (ExportError)."""
    if getattr(jaw, "n_frames", None) != n_frames or not np.isfinite(jaw.transforms).all():
        raise ExportError(f"jaw must be the fitted jaw motion of the {n_frames} exported frames (fit_jaw of them, every "
                          f"frame with 3 or more jaw markers), got {getattr(jaw, 'n_frames', type(jaw).__name__)}")


def _joint_paths(rig: Rig, jaw) -> tuple[str, ...]:
    """The skeleton's joint paths: the root(s), the markers, then the jaw's (with ``jaw``)."""
    paths = joint_names(rig.labels, neck=rig.has_neck)[1]
    return paths + ((f"{paths[marker_joint_offset(rig) - 1]}/{JAW_JOINT}",) if jaw is not None else ())


def _stage_metadata(stage, meters_per_unit: float, rate: float, time_codes, what: str) -> None:
    """The stage metadata of every mimika export: +Y up, its unit, ``rate`` time codes and frames per
    second, the first and last time code, and the comment ``written by mimika (what)``."""
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    stage.SetTimeCodesPerSecond(rate)
    stage.SetFramesPerSecond(rate)
    stage.SetStartTimeCode(float(time_codes[0]))
    stage.SetEndTimeCode(float(time_codes[-1]))
    stage.SetMetadata("comment", f"written by mimika ({what})")


def _author(stage, rig, pos, H, rate, tcs, *, weights, point_cache, appearance, texture_asset, markers_as_points, camera,
            normals, jaw=None, units=(1.0, 0.001)):
    """Author every prim on ``stage``; returns the number of negative weights written.
    ``units``: :func:`stage_scale` of the stage's units (every length is computed in mm, then
    multiplied by its factor as it is authored)."""
    F = pos.shape[0]
    s, mpu = units
    _stage_metadata(stage, mpu, rate, tcs, "UsdSkel export, METHOD.md section 11")
    root_path = f"/{ROOT}"
    root = (UsdGeom.Xform if point_cache else UsdSkel.Root).Define(stage, root_path)
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)
    times = [Usd.TimeCode(float(t)) for t in tcs]

    mesh = define_mesh(stage, f"{root_path}/Head", rig.vertices * s, rig.faces, appearance,
                       normals=bool(normals) and not point_cache)  # rest normals only when asked for
    if appearance.uv is not None:
        UsdGeom.Scope.Define(stage, f"{root_path}/Looks")
        mat = define_material(stage, f"{root_path}/Looks/Material", texture_asset)
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)

    names, paths = joint_names(rig.labels, neck=rig.has_neck)
    n_neg = 0
    if point_cache:
        inc = Incidence(rig.faces, rig.n_vertices)
        pts_attr, nrm_attr, ext_attr = mesh.GetPointsAttr(), mesh.GetNormalsAttr(), mesh.GetExtentAttr()
        for f0, P in iter_deform(rig, pos, chunk=64):  # (c, n, 3) head space, Eq. 8
            if H is not None:
                P = pose(rig, P, H[f0 : f0 + P.shape[0]])  # the head motion (and a neck blend's body)
            P32 = (P * s).astype(np.float32)
            N = inc.normals(P32) if normals is not False else None
            E = extents(P32)
            with Sdf.ChangeBlock():
                for i in range(P32.shape[0]):  # one USD Set per frame is unavoidable
                    t = times[f0 + i]
                    pts_attr.Set(Vt.Vec3fArray.FromNumpy(P32[i]), t)
                    if N is not None:
                        nrm_attr.Set(Vt.Vec3fArray.FromNumpy(N[i]), t)
                    ext_attr.Set(Vt.Vec3fArray.FromNumpy(E[i]), t)
    else:
        idx, w = weights
        n_neg = int((w < -NEG_TOL).sum())
        paths = _joint_paths(rig, jaw)
        J = len(paths)
        skel = UsdSkel.Skeleton.Define(stage, f"{root_path}/Skeleton")
        skel.CreateJointsAttr(Vt.TokenArray(paths))
        o = marker_joint_offset(rig)  # joint of marker 0: after the head (and a neck blend's body)
        skel.CreateJointNamesAttr(Vt.TokenArray(((BODY_JOINT,) if rig.has_neck else ()) + (HEAD_JOINT,) + names
                                                + ((JAW_JOINT,) if jaw is not None else ())))
        m_end = o + rig.n_markers  # the jaw joint, when there is one
        bind = np.tile(np.eye(4), (J, 1, 1))
        bind[o:m_end, :3, 3] = rig.rest_markers  # marker joints at the neutral, head space
        rest = bind.copy()  # head at identity: local == skel space
        if rig.has_neck:  # body and head bound at the neck pivot; locals: body at c, head I, markers about c
            c = rig.neck_pivot
            bind[:2], rest[:2] = neck_bind_rest(c)
            rest[2:, :3, 3] -= c
        if jaw is not None:  # the jaw joint at its pivot, the head's child after the markers
            bind[m_end], rest[m_end], T_jaw, Q_jaw = jaw_joint(jaw, rig.neck_pivot if rig.has_neck else None)
        skel.CreateBindTransformsAttr(_matrices(_scale_translations(bind, s)))
        skel.CreateRestTransformsAttr(_matrices(_scale_translations(rest, s)))
        lab = skel.GetPrim().CreateAttribute(LABELS_ATTR, Sdf.ValueTypeNames.StringArray, custom=True, variability=Sdf.VariabilityUniform)
        lab.Set(Vt.StringArray(list(rig.labels)))
        if jaw is not None:
            _author_jaw_attributes(skel, jaw, s)
        anim = UsdSkel.Animation.Define(stage, f"{root_path}/Animation")
        anim.CreateJointsAttr(Vt.TokenArray(paths))
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        T = np.empty((F, J, 3), dtype=np.float64)  # local translations
        if rig.has_neck:  # body: where the head motion takes the pivot; head: a rotation about it
            T[:, 2:m_end] = pos - c  # markers relative to the head joint at c
            T[:, :2] = neck_translations(c, H, F)
        else:
            T[:, 1:m_end] = pos  # markers relative to the head joint = head space
            T[:, 0] = 0.0 if H is None else H[:, :3, 3]
        if jaw is not None:  # relative to the head joint: [R_f | p + d_f] (about c with a neck blend)
            T[:, m_end] = T_jaw
        T = (T * s).astype(np.float32)  # float64 until here: one rounding, as before units (s = 1)
        quat_id = np.zeros((J, 4), dtype=np.float32)
        quat_id[:, 3] = 1.0  # Vt.QuatfArray.FromNumpy takes (x, y, z, w)
        anim.CreateScalesAttr(Vt.Vec3hArray.FromNumpy(np.ones((J, 3), dtype=np.float16)))
        rot = anim.CreateRotationsAttr()
        tr = anim.CreateTranslationsAttr()
        if H is None and jaw is None:
            rot.Set(Vt.QuatfArray.FromNumpy(quat_id))
            Q = None
        else:
            Q = np.broadcast_to(quat_id, (F, J, 4)).copy()
            if H is not None:
                q = quats_from_matrices(H[:, :3, :3])  # (F, 4) w, x, y, z
                Q[:, o - 1] = q[:, [1, 2, 3, 0]]  # the head joint's rotation
            if jaw is not None:
                Q[:, m_end] = Q_jaw
        with Sdf.ChangeBlock():
            for i, t in enumerate(times):  # one USD Set per frame is unavoidable
                tr.Set(Vt.Vec3fArray.FromNumpy(T[i]), t)
                if Q is not None:
                    rot.Set(Vt.QuatfArray.FromNumpy(Q[i]), t)
        binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
        k = idx.shape[1]
        binding.CreateJointIndicesPrimvar(False, k).Set(Vt.IntArray.FromNumpy(np.ascontiguousarray(idx.reshape(-1))))
        binding.CreateJointWeightsPrimvar(False, k).Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(w.reshape(-1))))
        binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
        # the skinned mesh's bounds per frame on the SkelRoot (UsdGeom.Boundable: authored at
        # every time sample), from Eq. 8 + the head motion, which UsdSkel reproduces
        ext_attr = root.CreateExtentAttr()
        E = _skinned_extents(rig, pos, H, idx, w, scale=s)
        with Sdf.ChangeBlock():
            for i, t in enumerate(times):
                ext_attr.Set(Vt.Vec3fArray.FromNumpy(E[i]), t)

    if markers_as_points:
        mk = UsdGeom.Points.Define(stage, f"{root_path}/Markers")
        mk.CreateWidthsAttr(Vt.FloatArray([_MARKER_WIDTH_MM * s]))
        mk.SetWidthsInterpolation(UsdGeom.Tokens.constant)
        mk.CreateIdsAttr(Vt.Int64Array.FromNumpy(np.arange(rig.n_markers, dtype=np.int64)))
        mk.GetPrim().CreateAttribute(LABELS_ATTR, Sdf.ValueTypeNames.StringArray, custom=True, variability=Sdf.VariabilityUniform).Set(Vt.StringArray(list(rig.labels)))
        M = ((pos if H is None else apply_transforms(pos, H)) * s).astype(np.float32)  # (F, m, 3) capture space
        half = np.float32(_MARKER_WIDTH_MM * s / 2)
        E = np.stack([M.min(axis=1) - half, M.max(axis=1) + half], axis=1)  # (F, 2, 3) extents
        pa, ea = mk.CreatePointsAttr(), mk.CreateExtentAttr()
        with Sdf.ChangeBlock():
            for i, t in enumerate(times):
                pa.Set(Vt.Vec3fArray.FromNumpy(M[i]), t)
                ea.Set(Vt.Vec3fArray.FromNumpy(E[i]), t)

    if camera is not None:
        Tc, opts = camera
        cam = UsdGeom.Camera.Define(stage, f"{root_path}/Camera")
        cam.AddTransformOp().Set(Gf.Matrix4d(_scale_translations(Tc, s).T.tolist()))
        lens = s * 10.0  # UsdGeomCamera: lens and filmback in tenths of a stage unit (mm on a cm stage)
        cam.CreateFocalLengthAttr(float(opts.get("focal_length", 50.0)) * lens)
        cam.CreateHorizontalApertureAttr(float(opts.get("horizontal_aperture", 36.0)) * lens)
        cam.CreateVerticalApertureAttr(float(opts.get("vertical_aperture", 24.0)) * lens)
        near, far = opts.get("clipping_range", (10.0, 100000.0))
        cam.CreateClippingRangeAttr(Gf.Vec2f(float(near) * s, float(far) * s))
    return n_neg


def _write_stage(path: Path, author, texture, tex_name: str | None):
    """Author a new in-memory stage with ``author(stage)`` and write it to ``path`` atomically,
    with its texture: inside a .usdz package, else beside the layer as ``tex_name``.

    Both go to temporaries first; the texture is renamed, then the layer that points to it, so
    a failure while writing leaves neither, and never a layer without its texture (two files
    cannot be renamed as one: should the layer's own rename fail, the new texture stands beside
    the old layer). Returns ``(what author returned, the texture's path or None)``.
    """
    suffix = path.suffix.lower()
    result = []

    def build(layer_path: Path) -> None:
        stage = Usd.Stage.CreateInMemory()
        result.append(author(stage))
        if not _usd_write(lambda: stage.GetRootLayer().Export(str(layer_path)), path):
            raise ExportError(f"USD could not write {layer_path}")

    texture_path = None
    check_output_path(path)  # a folder that cannot be written is said before any temporary
    if suffix == ".usdz":
        work = Path(tempfile.mkdtemp(prefix=f".{path.stem}.", suffix=".usdz.d", dir=path.parent if path.parent.exists() else None))
        try:
            layer = work / f"{path.stem}.usdc"
            build(layer)
            if tex_name is not None:
                write_texture(texture, work / tex_name)
            for member in work.iterdir():  # the zip entries carry mtimes: fix them, same bytes every run
                os.utime(member, (_USDZ_MTIME, _USDZ_MTIME))
            with atomic_path(path) as tmp:
                tmp.unlink()
                if not _usd_write(lambda: UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(layer)), str(tmp)), path):
                    raise ExportError(f"USD could not package {path}")
        finally:
            shutil.rmtree(work, ignore_errors=True)
    else:
        with atomic_path(path) as tmp:
            build(tmp)
            if tex_name is not None:
                texture_path = path.parent / tex_name
                with atomic_path(texture_path) as ttmp:
                    write_texture(texture, ttmp)
    return result[0], texture_path


def write_skel(
    path,
    rig: Rig,
    take_or_positions,
    *,
    rate: float | None = None,
    head_transforms=None,
    max_influences: int | None = None,
    point_cache: bool = False,
    mesh=None,
    labels=None,
    start_frame: int | None = None,
    time_codes=None,
    markers_as_points: bool = False,
    camera=None,
    normals: bool | None = None,
    jaw=None,
    stage_units: str = "mm",
) -> UsdExportReport:
    """Write a rigged, animated face as UsdSkel (or a point cache), atomically.

    Parameters
    ----------
    path : str or PathLike
        ``.usd`` (binary, as ``.usdc``), ``.usda``, ``.usdc`` or ``.usdz`` (the texture is packaged inside a usdz; otherwise
        written beside the file as ``<stem>_basecolor.png``).
    rig : Rig
    take_or_positions : Take, Take-like, or (F, m, 3) float, mm
        Marker positions in **head space** (stabilised, on the rig's mesh), NaN-free. A Take
        (or an object with ``labels``/``positions``/``rate`` and optionally ``first_frame`` and
        ``head_transforms``) is mapped to the rig's marker order by label; a
        :class:`~mimika.engine.Retarget` gives its ``take`` and ``head_transforms`` (so
        ``write_skel(path, r.rig, r)`` exports a retarget run); an array is in rig order unless
        ``labels`` names its columns.
    rate : float, Hz
        Required for an array; defaults to the take's rate.
    head_transforms : (F, 4, 4) float, optional
        Rigid head transforms (head space -> capture space, column-vector convention) carried
        by the root joint; identity when None.
    max_influences : int 1..6, optional
        Keep each vertex's N largest weights, renormalised (for importers with an influence
        limit); the report gives the error this adds to Eq. 8 (max and RMS, mm).
    point_cache : bool
        Write time-sampled mesh points (Eq. 8 then the head transform, float32) and normals
        instead of a skeleton: exact in every importer, larger.
    mesh : trimesh.Trimesh, optional
        The rig's mesh as :func:`mimika.io.read_mesh` returns it, for UVs (faceVarying
        ``primvars:st``) and the base-colour texture (UsdPreviewSurface).
    labels : sequence of str, optional
        Column labels of an array ``take_or_positions``.
    time_codes : (F,) float, optional
        The time code of each frame, increasing (e.g. the file frame numbers of a stepped
        selection, with ``rate`` the capture rate, so a stepped export keeps its timing);
        default ``start_frame + arange(F)``.
    start_frame : int, optional
        Time code of the first sample (default: the take's ``first_frame``, else 1); samples
        follow at consecutive time codes.
    markers_as_points : bool
        Also write the markers as animated UsdGeomPoints (capture space), for checking.
    camera : (4, 4) camera-to-world matrix, or dict with ``transform`` and optional
        ``focal_length``, ``horizontal_aperture``, ``vertical_aperture`` (mm), ``clipping_range``
        A static UsdGeomCamera (looking down its -Z).
    normals : bool or None
        None (default): per-frame normals in a point cache, none in skeleton mode, where the
        renderer computes them from the skinned points. True in skeleton mode authors the rest
        normals, which UsdSkel carries by joint rotations only (the head's), so the moving face
        is lit as at rest (docs/usd.md). False: no normals in either mode.
    jaw : JawMotion, optional
        :func:`mimika.engine.jaw.fit_jaw` of the exported frames (one per frame, each fitted):
        adds a joint ``head/jaw`` (``body/head/jaw`` with a neck blend) after the markers, bound
        at the jaw's pivot, that carries the jaw's turn and travel relative to the head and
        binds no vertex (the skinning is unchanged): for a character's jaw bone, docs/usd.md.
    stage_units : ``"mm"`` (default), ``"cm"`` or ``"m"``
        The file's length unit (``metersPerUnit`` 0.001, 0.01 or 1; :data:`STAGE_UNITS`): every
        length is authored in it (points, joint translations, extents, marker points and widths,
        the jaw pivot, the camera's position and clipping range; its lens and filmback in tenths
        of it, as UsdGeomCamera has them). For a DCC whose scene unit it is, where its importer
        ignores ``metersPerUnit``; the inputs stay in mm.

    Returns
    -------
    UsdExportReport

    Raises
    ------
    ExportError
        Wrong suffix, missing markers (NaN), non-rigid head transforms, a mesh that is not the
        rig's, contradictory options, or USD failing to write.
    """
    t0 = time.perf_counter()
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ExportError(f"USD output must end in one of {list(SUFFIXES)}, got {path.name!r}")
    if point_cache and max_influences is not None:
        raise ExportError("max_influences applies to skinning; a point cache has no influences (choose one)")
    if max_influences is not None and not is_whole(max_influences, 1):
        raise ExportError(f"max_influences must be a whole number >= 1, got {max_influences!r}")
    if start_frame is not None and not is_whole(start_frame):
        raise ExportError(f"start_frame must be a whole frame number, got {start_frame!r}")
    if normals not in (None, True, False):
        raise ExportError(f"normals must be None, True or False, got {normals!r}")
    units = stage_scale(stage_units)
    pos, rate, H, tc0 = _motion(rig, take_or_positions, labels, rate, head_transforms, start_frame)
    F = pos.shape[0]
    if jaw is not None:
        if point_cache:
            raise ExportError("a jaw joint is a joint of the skeleton; a point cache has none (choose one)")
        _check_jaw(jaw, F)
    tcs = tc0 + np.arange(F)
    if time_codes is not None:
        tcs = np.asarray(time_codes, dtype=np.float64)
        if tcs.shape != (F,) or not np.isfinite(tcs).all() or (np.diff(tcs) <= 0).any():
            raise ExportError(f"time_codes must be {F} finite, increasing numbers (one per frame), got shape {tcs.shape}")
    appearance = appearance_of(mesh, rig)
    cam = None if camera is None else _camera_matrix(camera)
    weights, err = None, (0.0, 0.0)
    k = 0
    if not point_cache:
        weights = skin_weights(rig, max_influences)
        k = weights[0].shape[1]
        if k < N_INFLUENCES:
            err = influence_error(rig, pos, *weights)
    tex_name = f"{path.stem}_basecolor.png" if appearance.texture is not None else None
    if tex_name is not None and suffix != ".usdz":  # the texture beside the layer must not be the mesh's own
        check_not_input(path.parent / tex_name, (getattr(mesh, "metadata", {}) or {}).get("mimika_inputs", []))
    asset = None if tex_name is None else f"./{tex_name}"

    def author(stage) -> int:
        return _author(stage, rig, pos, H, rate, tcs, weights=weights, point_cache=point_cache, appearance=appearance,
                       texture_asset=asset, markers_as_points=markers_as_points, camera=cam, normals=normals, jaw=jaw,
                       units=units)

    n_neg, texture_path = _write_stage(path, author, appearance.texture, tex_name)
    joints = () if point_cache else _joint_paths(rig, jaw)
    return UsdExportReport(
        path=path,
        mode="point_cache" if point_cache else "skel",
        n_frames=F,
        n_vertices=rig.n_vertices,
        n_joints=len(joints),
        joints=joints,
        rate=rate,
        start_frame=int(tcs[0]),
        end_frame=int(tcs[-1]),
        max_influences=k,
        influence_error_max_mm=err[0],
        influence_error_rms_mm=err[1],
        negative_weights=n_neg,
        texture=texture_path,
        seconds=time.perf_counter() - t0,
        bytes=os.path.getsize(path),
        stage_units=stage_units,
    )


# ---------------------------------------------------------------------------- reading back
@dataclass(frozen=True)
class UsdSkelContents:
    """What a file written by :func:`write_skel` holds, read back through USD.

    Attributes
    ----------
    joints : tuple of str            Skeleton joint paths.
    marker_labels : tuple of str     The original labels (``mimika:markerLabels``).
    joint_indices : (n, k) int32     ``primvars:skel:jointIndices`` (empty for a point cache).
    joint_weights : (n, k) float32
    time_codes : (F,) float64        Time codes of the animation (or point cache) samples.
    translations : (F, J, 3) float32, rotations : (F, J, 4) float32 (w, x, y, z),
    scales : (J, 3) float32          SkelAnimation values per time code.
    rest_points : (n, 3) float32     Mesh points (the rest pose; frame 0 for a point cache).
                                     Lengths are as the file has them, in its unit:
                                     ``meters_per_unit * 1000`` mm each (``stage_units=``).
    rate, meters_per_unit : float;  up_axis : str;  default_prim : str
    blend_shapes : tuple of str      ``skel:blendShapes`` of the mesh (a blend-shape export,
                                     :mod:`mimika.io.usd_shapes`; empty otherwise). Its time codes
                                     are those of ``blendShapeWeights`` (the solved frames).
    shape_names : tuple of str       Their original names (``mimika:shapeNames``).
    jaw_markers : tuple of str       The markers of a jaw joint (``mimika:jawMarkers``; empty
                                     without one); ``jaw_pivot`` (3,) its pivot, or None.
    """

    joints: tuple[str, ...]
    marker_labels: tuple[str, ...]
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    time_codes: np.ndarray
    translations: np.ndarray
    rotations: np.ndarray
    scales: np.ndarray
    rest_points: np.ndarray
    rate: float
    meters_per_unit: float
    up_axis: str
    default_prim: str
    blend_shapes: tuple[str, ...] = ()
    shape_names: tuple[str, ...] = ()
    jaw_markers: tuple[str, ...] = ()
    jaw_pivot: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        freeze_arrays(self, "joint_indices", "joint_weights", "time_codes", "translations", "rotations", "scales", "rest_points")


def _usd_said(exc: Exception) -> str:
    """The first message of a ``pxr.Tf.ErrorException`` (its lines name C++ locations, each
    with its message in quotes), for a one-line error."""
    said = re.findall(r": '(.*?)'\s*$", str(exc), flags=re.M)
    return said[0] if said else type(exc).__name__


def _usd_write(write, path):
    """Run one of USD's writes; its C++ error (a full disk, a file-size limit) as one ExportError
    line naming ``path``, not a multi-line ``Tf.ErrorException``."""
    try:
        return write()
    except Tf.ErrorException as exc:
        raise ExportError(f"{path}: USD could not write it ({_usd_said(exc)})") from None


def _open(path) -> Usd.Stage:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "No such file", str(path))
    try:
        stage = Usd.Stage.Open(str(path))
    except Exception as exc:  # pxr.Tf.ErrorException
        raise ExportError(f"{path}: not a USD file USD can open ({_usd_said(exc)})") from None
    if stage is None:
        raise ExportError(f"{path}: not a USD file USD can open")
    return stage


def _mesh_prim(stage) -> Usd.Prim:
    prim = stage.GetPrimAtPath(f"/{ROOT}/Head")
    if not prim or not prim.IsA(UsdGeom.Mesh):
        raise ExportError(f"{stage.GetRootLayer().identifier}: expected a Mesh at /{ROOT}/Head (a file written by mimika), "
                          f"got {prim.GetTypeName() if prim else 'none'}")
    return prim


def _default_prim_name(stage) -> str:
    prim = stage.GetDefaultPrim()
    return prim.GetName() if prim else ""


def _animation(stage, skel, path) -> UsdSkel.Animation:
    """The SkelAnimation that the Skeleton's ``skel:animationSource`` names, or a one-line
    ExportError (a file another tool re-saved may have dropped or renamed it)."""
    targets = UsdSkel.BindingAPI(skel.GetPrim()).GetAnimationSourceRel().GetTargets()
    anim = UsdSkel.Animation(stage.GetPrimAtPath(targets[0])) if targets else None
    if not anim:
        raise ExportError(f"{path}: expected a SkelAnimation bound to /{ROOT}/Skeleton (skel:animationSource, a file "
                          f"written by mimika), got {str(targets[0]) + ' (not a SkelAnimation)' if targets else 'none'}")
    return anim


def read_skel(path) -> UsdSkelContents:
    """Read back joints, labels, weights and time samples of a file :func:`write_skel` wrote."""
    return _read_skel(_open(path), path)


def _read_skel(stage, path) -> UsdSkelContents:
    mesh = UsdGeom.Mesh(_mesh_prim(stage))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(f"/{ROOT}/Skeleton"))
    rest = np.asarray(mesh.GetPointsAttr().Get(Usd.TimeCode.EarliestTime()), dtype=np.float32)
    empty = np.zeros((0, 0))
    if not skel:
        times = np.asarray(mesh.GetPointsAttr().GetTimeSamples(), dtype=np.float64)
        return UsdSkelContents((), (), empty.astype(np.int32), empty.astype(np.float32), times, empty, empty, empty, rest,
                               stage.GetTimeCodesPerSecond(), UsdGeom.GetStageMetersPerUnit(stage), UsdGeom.GetStageUpAxis(stage),
                               _default_prim_name(stage))
    binding = UsdSkel.BindingAPI(mesh.GetPrim())
    ji, jw = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
    joints = skel.GetJointsAttr().Get()
    missing = [name for name, v in (("skel:jointIndices", ji.Get()), ("skel:jointWeights", jw.Get()), ("joints", joints))
               if v is None]
    if missing:
        raise ExportError(f"{path}: expected the skinning mimika writes on /{ROOT}/Head and /{ROOT}/Skeleton, "
                          f"got no {', '.join(missing)}")
    k = ji.GetElementSize()
    anim = _animation(stage, skel, path)
    tr, rot = anim.GetTranslationsAttr(), anim.GetRotationsAttr()
    shapes = binding.GetBlendShapesAttr().Get() or ()
    # none: a pose without animation (F = 0); a blend-shape export's frames are its weight samples
    times = np.asarray((anim.GetBlendShapeWeightsAttr() if shapes else tr).GetTimeSamples(), dtype=np.float64)
    T = np.asarray([np.asarray(tr.Get(t)) for t in times], dtype=np.float32).reshape(len(times), len(joints), 3)
    rot_times = rot.GetTimeSamples()
    if rot_times:
        Q = np.stack([np.asarray(rot.Get(t)) for t in times]) if len(times) else np.zeros((0, len(joints), 4))
    else:
        Q = np.broadcast_to(np.asarray(rot.Get()), (len(times),) + (len(joints), 4))
    labels = skel.GetPrim().GetAttribute(LABELS_ATTR).Get()
    jaw_markers = skel.GetPrim().GetAttribute(JAW_MARKERS_ATTR).Get()
    jaw_pivot = skel.GetPrim().GetAttribute(JAW_PIVOT_ATTR).Get()
    shape_names = mesh.GetPrim().GetAttribute(SHAPE_NAMES_ATTR).Get() if shapes else None
    return UsdSkelContents(
        joints=tuple(joints),
        marker_labels=tuple(labels) if labels is not None else (),
        joint_indices=np.asarray(ji.Get(), dtype=np.int32).reshape(-1, k),
        joint_weights=np.asarray(jw.Get(), dtype=np.float32).reshape(-1, k),
        time_codes=times,
        translations=T,
        rotations=np.ascontiguousarray(np.asarray(Q, dtype=np.float32)[..., [3, 0, 1, 2]]),
        scales=np.asarray(anim.GetScalesAttr().Get(), dtype=np.float32),
        rest_points=rest,
        rate=stage.GetTimeCodesPerSecond(),
        meters_per_unit=UsdGeom.GetStageMetersPerUnit(stage),
        up_axis=str(UsdGeom.GetStageUpAxis(stage)),
        default_prim=_default_prim_name(stage),
        blend_shapes=tuple(shapes),
        shape_names=tuple(shape_names) if shape_names is not None else (),
        jaw_markers=tuple(jaw_markers) if jaw_markers is not None else (),
        jaw_pivot=tuple(float(x) for x in jaw_pivot) if jaw_pivot is not None else None,
    )


def skinned_points(path, time_codes=None, *, mm: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The mesh's points per time code as USD computes them: UsdSkel's own skinning
    (``UsdSkel.Cache`` + ``SkinningQuery.ComputeSkinnedPoints``), after its blend shapes when
    the mesh has them (``UsdSkel.BlendShapeQuery``: the animation's weights, mapped to the
    mesh's ``skel:blendShapes`` order, then ``ComputeSubShapeWeights``,
    ``ComputeBlendShapePointIndices``, ``ComputeSubShapePointOffsets`` and
    ``ComputeDeformedPoints``), or the point cache. The default time codes are the animation's
    samples: a blend-shape export's ``blendShapeWeights`` samples (its solved frames).

    ``mm=True`` scales them by the stage's ``metersPerUnit`` to mm (a file mimika wrote is in
    mm already; one a DCC re-saved in cm or m is not) and returns float64.

    Returns
    -------
    time_codes : (F,) float64, points : (F, n, 3) float32 in the stage's units (mm for a file
    mimika wrote), world (= skeleton) space.
    """
    stage = _open(path)
    times, P = _skinned(stage, path, time_codes)
    if mm:
        return times, P.astype(np.float64) * (UsdGeom.GetStageMetersPerUnit(stage) * 1000.0)
    return times, P


def _skinned(stage, path, time_codes) -> tuple[np.ndarray, np.ndarray]:
    prim = _mesh_prim(stage)
    pts_attr = UsdGeom.Mesh(prim).GetPointsAttr()
    skel_root = UsdSkel.Root(stage.GetPrimAtPath(f"/{ROOT}"))
    if time_codes is None:
        if skel_root:
            skel = UsdSkel.Skeleton(stage.GetPrimAtPath(f"/{ROOT}/Skeleton"))
            if not skel:
                raise ExportError(f"{path}: expected a Skeleton at /{ROOT}/Skeleton (a file written by mimika), got none")
            anim = _animation(stage, skel, path)
            shaped = bool(UsdSkel.BindingAPI(prim).GetBlendShapesAttr().Get())
            time_codes = (anim.GetBlendShapeWeightsAttr() if shaped else anim.GetTranslationsAttr()).GetTimeSamples()
        else:
            time_codes = pts_attr.GetTimeSamples()
    times = np.asarray(time_codes, dtype=np.float64)
    if times.size == 0:
        raise ExportError(f"{path}: expected an animated face (time samples on /{ROOT}), got none")
    out = []
    if not skel_root:
        for t in times:
            out.append(np.asarray(pts_attr.Get(Usd.TimeCode(float(t))), dtype=np.float32))
        return times, np.stack(out)
    cache = UsdSkel.Cache()
    cache.Populate(skel_root, Usd.PrimDefaultPredicate)
    sq = cache.GetSkinningQuery(prim)
    skq = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(f"/{ROOT}/Skeleton")))
    if not sq or not skq:
        raise ExportError(f"{path}: UsdSkel found no skinning for /{ROOT}/Head")
    rest = pts_attr.Get()
    shapes = None
    if sq.HasBlendShapes():
        anim_q = skq.GetAnimQuery()
        if not anim_q:
            raise ExportError(f"{path}: /{ROOT}/Head has blend shapes but UsdSkel found no animation for them")
        bsq = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
        shapes = (anim_q, sq.GetBlendShapeMapper(), bsq, bsq.ComputeBlendShapePointIndices(), bsq.ComputeSubShapePointOffsets())
    for t in times:
        tc = Usd.TimeCode(float(t))
        try:  # a file another tool re-saved without some of the skinning: USD's C++ error, as one line
            xf = skq.ComputeSkinningTransforms(tc)
            pts = Vt.Vec3fArray(rest)
            if shapes is not None:
                _blend(shapes, tc, pts, path, t)
            skinned = sq.ComputeSkinnedPoints(xf, pts, tc)
        except Tf.ErrorException as exc:
            raise ExportError(f"{path}: UsdSkel could not skin /{ROOT}/Head at time {t:g} ({_usd_said(exc)})") from None
        if not skinned:
            raise ExportError(f"{path}: UsdSkel could not skin the mesh at time {t}")
        out.append(np.asarray(pts, dtype=np.float32))
    return times, np.stack(out)


def _blend(shapes, tc, pts, path, t) -> None:
    """Apply the blend shapes at ``tc`` to ``pts`` (in place), as UsdSkel computes them."""
    anim_q, mapper, bsq, point_indices, offsets = shapes
    w = anim_q.ComputeBlendShapeWeights(tc)
    if mapper and not mapper.IsIdentity():
        w = mapper.Remap(w)  # animation order -> the mesh's skel:blendShapes order
    sub_w, bs_idx, sub_idx = bsq.ComputeSubShapeWeights(w)
    if not bsq.ComputeDeformedPoints(sub_w, bs_idx, sub_idx, point_indices, offsets, pts):
        raise ExportError(f"{path}: UsdSkel could not apply the blend shapes of /{ROOT}/Head at time {t:g}")


def usd_summary(path, *, validate: bool = True) -> dict:
    """What a file :func:`write_skel` wrote holds, for ``mimika info``: the kind (UsdSkel or
    point cache), stage metadata, the frame range, the mesh, joints and influences, the blend
    shapes (``blend_shapes``: how many; 0 for a marker-joint export, whose frames are its joint
    samples; a blend-shape export's frames are its weight samples), the head
    motion on the root joint, the optional prims, the texture and (``validate``) the issues
    USD's validators report. Raises ExportError for a file USD cannot open or one without
    mimika's ``/Face/Head`` mesh."""
    stage = _open(path)  # once, for the contents, the faces, the texture and the validators
    c = _read_skel(stage, path)
    counts = UsdGeom.Mesh(_mesh_prim(stage)).GetFaceVertexCountsAttr().Get()
    times = c.time_codes
    steps = np.unique(np.diff(times)) if times.size > 1 else np.zeros(0)
    skel = bool(c.joints)
    if skel and c.translations.size:
        hi = 1 if c.joints[:2] == (BODY_JOINT, f"{BODY_JOINT}/{HEAD_JOINT}") else 0  # the head joint
        q = c.rotations[:, hi].astype(np.float64)  # (F, 4) w, x, y, z
        head = c.translations[:, 0].astype(np.float64)  # the root's: the head's t_f
        if hi:  # a neck blend's body sits at T_f c: the head's own t_f is T_f c - R_f c
            rest = UsdSkel.Skeleton(stage.GetPrimAtPath(f"/{ROOT}/Skeleton")).GetRestTransformsAttr().Get()
            head = head - _rotate(q, np.asarray(rest[0])[3, :3])  # row-vector Gf matrix: translation in row 3
        head_travel = float(np.linalg.norm(head - head[0], axis=1).max())
        dots = np.clip(np.abs(q @ q[0]), 0.0, 1.0)
        head_turn = float(np.degrees(2.0 * np.arccos(dots)).max())
    else:
        head_travel = head_turn = 0.0
    tex = stage.GetPrimAtPath(f"/{ROOT}/Looks/Material/BaseColorTexture")
    texture = None
    if tex:
        asset = UsdShade.Shader(tex).GetInput("file").Get()
        if asset is not None:
            resolved = asset.resolvedPath or ""
            texture = {"asset": asset.path, "found": bool(resolved)}
    comment = stage.GetRootLayer().comment or ""
    info = {
        "kind": "usd",
        "source": str(path),
        "content": "UsdSkel" if skel else "point cache",
        "written_by_mimika": comment.startswith("written by mimika"),
        "default_prim": c.default_prim,
        "up_axis": c.up_axis,
        "meters_per_unit": float(c.meters_per_unit),
        "rate": float(c.rate),
        "frames": int(times.size),
        "first_time": float(times[0]) if times.size else None,
        "last_time": float(times[-1]) if times.size else None,
        "time_step": float(steps[0]) if steps.size == 1 else None,  # None: one frame, or uneven steps
        "points": int(c.rest_points.shape[0]),
        "faces": int(len(counts)) if counts is not None else 0,
        "joints": len(c.joints),
        "markers": len(c.marker_labels),
        "jaw_markers": list(c.jaw_markers),
        "influences": int(c.joint_indices.shape[1]) if skel else 0,
        "negative_weights": int((c.joint_weights < -NEG_TOL).sum()) if skel else 0,
        "blend_shapes": len(c.blend_shapes),
        "solve_parameters": _solve_parameters(stage),
        "head_travel_mm": head_travel * float(c.meters_per_unit) * 1000.0,
        "head_turn_deg": head_turn,
        "marker_points": bool(stage.GetPrimAtPath(f"/{ROOT}/Markers")),
        "camera": bool(stage.GetPrimAtPath(f"/{ROOT}/Camera")),
        "texture": texture,
    }
    if validate:
        info["validation"] = _validation(stage)
    return info


def _solve_parameters(stage) -> dict | None:
    """The solve's parameters a blend-shape export records (``mimika:solveParameters``), or None
    (another export, or a file written before they were recorded)."""
    prim = stage.GetPrimAtPath(f"/{ROOT}/Animation")
    text = prim.GetAttribute(SOLVE_PARAMETERS_ATTR).Get() if prim else None
    try:
        value = json.loads(text) if text else None
    except ValueError:
        return None
    return value if isinstance(value, dict) else None


def validate_usd(path) -> list[str]:
    """Run every registered USD validator (``UsdValidation``) on a file; returns the issues
    as ``"<validator>: <message>"`` lines (empty when the file is clean)."""
    return _validation(_open(path))


def _validation(stage) -> list[str]:
    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [f"{e.GetName() or e.GetIdentifier()}: {e.GetMessage()}" for e in ctx.Validate(stage) if not e.HasNoError()]

