"""Mesh pieces of the USD export: geometry, normals, face-varying UVs, a UsdPreviewSurface texture.

Appearance comes from the mesh contract (``mesh.metadata["mimika_uv"]`` = ``{"uv": (k, 2)
float32, "uv_faces": (f, 3) int32}``, ``mesh.metadata["mimika_texture"]`` a PIL image); the
geometry always comes from the rig (its vertex order is the skinning order).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.sparse as sp
from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

from mimika._atomic import PNG_COMPRESS_LEVEL
from mimika.errors import ExportError

__all__ = ["vertex_normals", "Incidence", "Appearance", "appearance_of", "define_mesh", "define_material", "write_texture", "extent", "extents"]


class Incidence:
    """Sparse (n, f) vertex-face incidence, for area-weighted vertex normals of many frames."""

    def __init__(self, faces: np.ndarray, n: int):
        f = faces.shape[0]
        self.faces = faces
        self._corners = np.ascontiguousarray(np.asarray(faces).reshape(-1), dtype=np.intp)  # (3f,)
        self.mat = sp.csr_matrix(
            (np.ones(3 * f, dtype=np.float32), (faces.reshape(-1), np.repeat(np.arange(f), 3))), shape=(n, f)
        )

    def normals(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) or (c, n, 3) points -> unit vertex normals of the same shape (float32).

        Computed in float32 (what USD stores): one gather of the corners, the cross product
        written out (np.cross on (c, f, 3) was most of a point cache's export time).
        A vertex with no area around it gets (0, 0, 0) rather than NaN.
        """
        p = np.asarray(points, dtype=np.float32)
        single = p.ndim == 2
        if single:
            p = p[None]
        cnum, f = p.shape[0], self.faces.shape[0]
        G = np.take(p, self._corners, axis=1).reshape(cnum, f, 3, 3)  # (c, f, corner, xyz)
        e1 = G[:, :, 1] - G[:, :, 0]
        e2 = G[:, :, 2] - G[:, :, 0]
        fn = np.empty((f, cnum, 3), dtype=np.float32)  # face-major for the sparse product; |fn| = 2 area
        fn[..., 0] = (e1[..., 1] * e2[..., 2] - e1[..., 2] * e2[..., 1]).T
        fn[..., 1] = (e1[..., 2] * e2[..., 0] - e1[..., 0] * e2[..., 2]).T
        fn[..., 2] = (e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]).T
        vn = np.asarray(self.mat @ fn.reshape(f, 3 * cnum), dtype=np.float32)  # (n, 3c)
        vn = vn.reshape(-1, cnum, 3).transpose(1, 0, 2)  # (c, n, 3)
        ln = np.sqrt(np.einsum("cni,cni->cn", vn, vn))[..., None]
        vn = np.divide(vn, ln, out=np.zeros_like(vn), where=ln > 0)
        return vn[0] if single else vn


def vertex_normals(points, faces) -> np.ndarray:
    """Area-weighted unit vertex normals: (n, 3) or (F, n, 3) points, (f, 3) faces -> float32."""
    p = np.asarray(points)
    return Incidence(np.asarray(faces, dtype=np.int64), p.shape[-2]).normals(p)


class Appearance:
    """UVs and texture taken from a contract mesh; either may be None."""

    def __init__(self, uv=None, uv_faces=None, texture=None):
        self.uv = uv
        self.uv_faces = uv_faces
        self.texture = texture


def appearance_of(mesh, rig) -> Appearance:
    """Check a contract mesh against the rig's mesh and take its UVs and texture.

    Raises :class:`ExportError` when the mesh is not the rig's mesh (its faces differ, or a
    vertex lies more than ``APPEARANCE_TOLERANCE_MM`` from the rig's: other units, another
    scan) or its UV arrays are malformed.
    """
    if mesh is None:
        return Appearance()
    faces = rig.faces
    problem = rig.mesh_mismatch(np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64))
    if problem is not None:
        raise ExportError(
            f"mesh must be the rig's mesh ({rig.n_vertices} vertices, {faces.shape[0]} faces), got {problem}; "
            "read it as the rig's was (--preprocess, --units or --scale as the rig was built with)"
        )
    meta = getattr(mesh, "metadata", {}) or {}
    uvd = meta.get("mimika_uv")
    uv = uvf = None
    if uvd is not None:
        uv = np.asarray(uvd["uv"], dtype=np.float32)
        uvf = np.asarray(uvd["uv_faces"], dtype=np.int32)
        if uv.ndim != 2 or uv.shape[1] != 2 or uvf.shape != faces.shape:
            raise ExportError(f"mimika_uv must hold uv (k, 2) and uv_faces {faces.shape}, got {uv.shape} and {uvf.shape}")
        if uvf.size and (uvf.min() < 0 or uvf.max() >= uv.shape[0]):
            raise ExportError(f"mimika_uv uv_faces must index the {uv.shape[0]} UVs, got range [{uvf.min()}, {uvf.max()}]")
        if not np.isfinite(uv).all():
            raise ExportError("mimika_uv uv must be finite, got NaN/inf")
    tex = meta.get("mimika_texture")
    if tex is not None and uv is None:
        raise ExportError("the mesh has a texture but no UVs (mimika_uv); a texture needs UVs")
    return Appearance(uv, uvf, tex)


def define_mesh(stage, path: str, rest_points, faces, appearance: Appearance, *, normals=True) -> UsdGeom.Mesh:
    """Author a polygonal mesh (no subdivision) with rest points, extent, normals and UVs.

    Parameters
    ----------
    rest_points : (n, 3) float, mm
    faces : (f, 3) int
    appearance : Appearance
        ``uv`` becomes indexed face-varying ``primvars:st`` (``indices`` = ``uv_faces`` flat).
    """
    mesh = UsdGeom.Mesh.Define(stage, path)
    pts = np.ascontiguousarray(rest_points, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.int32)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(f.shape[0], 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.reshape(-1)))
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateExtentAttr(extent(pts))
    if normals:
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(vertex_normals(pts, f)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    if appearance.uv is not None:
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
        st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(appearance.uv)))
        st.SetIndices(Vt.IntArray.FromNumpy(np.ascontiguousarray(appearance.uv_faces.reshape(-1))))
    return mesh


def extents(points: np.ndarray) -> np.ndarray:
    """(c, n, 3) points -> (c, 2, 3) float32 min and max corners, one per set of points.

    Reduced over a contiguous (c, 3, n) copy: numpy reduces a (c, n, 3) array over n with an
    inner loop of 3, about 15 times slower than the copy and the reduction together.
    """
    T = np.ascontiguousarray(np.asarray(points).transpose(0, 2, 1))
    return np.stack([T.min(axis=2), T.max(axis=2)], axis=1).astype(np.float32)


def extent(pts: np.ndarray) -> Vt.Vec3fArray:
    """The (2,) Vec3f extent (min, max corners) of (n, 3) points."""
    return Vt.Vec3fArray.FromNumpy(extents(np.asarray(pts)[None])[0])


def define_material(stage, path: str, texture_asset: str | None) -> UsdShade.Material:
    """A UsdPreviewSurface material; with ``texture_asset`` its diffuse colour is a UsdUVTexture
    read through ``primvars:st`` (UsdPrimvarReader_float2), sRGB."""
    mat = UsdShade.Material.Define(stage, path)
    surf = UsdShade.Shader.Define(stage, f"{path}/PreviewSurface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.6)
    surf.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    diffuse = surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture_asset is None:
        diffuse.Set(Gf.Vec3f(0.7, 0.6, 0.55))
    else:
        reader = UsdShade.Shader.Define(stage, f"{path}/StReader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        tex = UsdShade.Shader.Define(stage, f"{path}/BaseColorTexture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(texture_asset))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        diffuse.ConnectToSource(rgb)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    return mat


def write_texture(image, path: Path) -> None:
    """Write a PIL image as PNG (deterministic bytes) to ``path`` (the caller makes it atomic)."""
    try:
        img = image if image.mode in ("RGB", "RGBA") else image.convert("RGB")
        img.save(path, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    except (OSError, ValueError, AttributeError) as exc:
        raise ExportError(f"could not write the texture to {path}: {exc}") from None
