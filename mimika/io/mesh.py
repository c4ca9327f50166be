"""Mesh files in: OBJ, PLY, STL, OFF, GLB/glTF through trimesh, in mm, welded (METHOD.md §0, §2).

:func:`read_mesh` returns one ``trimesh.Trimesh`` whose vertices are welded by position (one
vertex per surface point, what the engine rigs) and whose appearance travels in ``metadata``
(the mesh contract, ``docs/meshes.md``):

- ``mimika_uv``: absent, or ``{"uv": (k, 2) float32, "uv_faces": (f, 3) int32}``, face-varying;
- ``mimika_texture``: absent, or the base-colour ``PIL.Image.Image`` (RGB or RGBA);
- ``mimika_units`` (source units), ``mimika_units_from`` (``"argument"``, ``"sidecar"`` or
  ``"guess"``), ``mimika_scale`` (factor applied to reach mm), ``mimika_source`` (path),
  ``mimika_inputs`` (the mesh file and the material and texture files it names: what a
  writer must never overwrite);
- ``mimika_vertex_map`` ``(n,) int64``: for each vertex, one source vertex it came from (for
  OBJ the file's ``v`` line, 0-based; otherwise the row in trimesh's vertex arrays,
  geometries concatenated in scene-graph order).

Units come from ``units=``/``scale=``, else from a sidecar ``<stem>.mimika.toml`` beside the
mesh, else from the size: a bounding box under 1 is taken as metres (with a warning), any
other as mm. Meshes are expected +Y up, facing +Z; a sidecar's ``up_axis = "Z"`` turns a Z-up
file (front toward -Y) to that on reading (``mimika_up_axis`` says which), nothing else does.
"""

from __future__ import annotations

import io
import json
import os
import re
import struct
import tomllib
import urllib.parse
import warnings
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from mimika.engine._checks import is_number
from mimika.engine.meshprep import preprocess_mesh
from mimika.errors import MeshFormatError, MimikaWarning
from mimika.io._takecheck import UNIT_SCALE

__all__ = ["read_mesh", "read_sidecar", "mesh_files", "check_head_size", "UNITS", "MESH_SUFFIXES", "HEAD_SIZE_MM", "UP_AXES"]

#: The largest side of a face or head scan's bounding box, mm: a face is about 150-300 mm, a
#: head and neck up to about 500. Outside this range the units are wrong (check_head_size).
HEAD_SIZE_MM = (60.0, 1500.0)

#: Length units a mesh may be in, and their size in mm (the takes' table).
UNITS: dict[str, float] = UNIT_SCALE
#: File suffixes :func:`read_mesh` reads.
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
_SIDECAR_KEYS = {"units", "scale", "texture", "flip_v", "up_axis"}
#: A sidecar's ``up_axis``: the file's up axis, and the exact turn (a permutation with a sign) that
#: brings it to mimika's +Y up, facing +Z. ``"Z"`` is the Z-up convention of USD, Blender and
#: most scanners, front toward -Y: a turn of -90 degrees about X, (x, y, z) -> (x, z, -y).
UP_AXES = {"Y": np.eye(3), "Z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])}
_OBJ_V = re.compile(rb"^v[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)", re.MULTILINE)
#: A face (``f``) line with a vertex index 0 (``0``, ``0/..``, ``-0``): invalid in OBJ.
_OBJ_MTLLIB = re.compile(rb"^[ \t]*mtllib[ \t]+(.+?)[ \t]*$", re.MULTILINE)
_OBJ_GEOMETRY_LINE = re.compile(rb"^[ \t]*(?:v|vt|vn|vp|f|l|p)[ \t][^\n]*", re.MULTILINE)
_OBJ_ZERO_INDEX = re.compile(rb"^[ \t]*f[ \t](?:[^\n#]*?[ \t])??-?0+(?=[/ \t\r\n]|$)", re.MULTILINE)


def _fail(path, msg: str) -> MeshFormatError:
    return MeshFormatError(f"{path}: {msg}")


def read_sidecar(path: str | os.PathLike) -> dict:
    """Read the sidecar ``<stem>.mimika.toml`` beside a mesh; ``{}`` when there is none.

    Keys: ``units`` (``"mm"``, ``"cm"`` or ``"m"``) or ``scale`` (float, source unit to mm),
    ``texture`` (base-colour image path, relative to the mesh) and ``flip_v`` (bool: the
    file's UVs put v = 0 at the image's bottom although the format says top, as for textures
    loaded beside a glTF with three.js's default ``flipY``) and ``up_axis`` (``"Y"``, the default,
    or ``"Z"``: a Z-up file, front toward -Y, turned to +Y up on reading; :data:`UP_AXES`).
    Unknown keys are refused.
    """
    mesh_path = Path(path)
    side = mesh_path.with_name(mesh_path.stem + ".mimika.toml")
    if not side.is_file():
        return {}
    try:
        data = tomllib.loads(side.read_text(encoding="utf-8-sig"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise _fail(side, f"expected a TOML sidecar, got {type(exc).__name__}: {exc}") from None
    except RecursionError:
        raise _fail(side, "expected a TOML sidecar, got tables or arrays nested too deep to parse") from None
    unknown = sorted(set(data) - _SIDECAR_KEYS)
    if unknown:
        raise _fail(side, f"unknown keys {unknown}; expected some of {sorted(_SIDECAR_KEYS)}")
    if "texture" in data and not isinstance(data["texture"], str):
        raise _fail(side, f"texture must be a path string, got {data['texture']!r}")
    if "flip_v" in data and not isinstance(data["flip_v"], bool):
        raise _fail(side, f"flip_v must be true or false, got {data['flip_v']!r}")
    if "up_axis" in data and data["up_axis"] not in UP_AXES:
        raise _fail(side, f"up_axis must be one of {list(UP_AXES)}, got {data['up_axis']!r}")
    return data


def check_head_size(mesh, path, *, what: str = "scan", fix: str = "check --units or --scale") -> None:
    """Raise :class:`MeshFormatError` unless the mesh (in mm, as :func:`read_mesh` returns it)
    is the size of a face or head (``HEAD_SIZE_MM``): a wrong unit otherwise gives a head 10x
    too small or too big, and the fiducial detector's or the rig's error would not say why."""
    v = np.asarray(mesh.vertices)
    n_faces = len(getattr(mesh, "faces", ()))
    if len(v) < 10 or n_faces < 10:
        raise MeshFormatError(f"{path}: expected a {what} of a face or head (at least 10 vertices and 10 faces), "
                              f"got {len(v)} vertices and {n_faces} faces")
    side = float((v.max(axis=0) - v.min(axis=0)).max())
    lo, hi = HEAD_SIZE_MM
    if not lo <= side <= hi:
        how = mesh.metadata.get("mimika_units", "?") if hasattr(mesh, "metadata") else "?"
        raise MeshFormatError(
            f"{path}: expected a {what} of a face or head, {lo:g}-{hi:g} mm across, got {side:.3g} mm "
            f"(read as {how}): {fix}"
        )


def _resolve_scale(path, units, scale, sidecar, extent: float) -> tuple[str, float, str]:
    """``(units, factor to mm, where it came from)``."""
    origin = "argument"
    if units is None and scale is None:
        units, scale = sidecar.get("units"), sidecar.get("scale")
        origin = "sidecar"
        if units is not None and scale is not None:
            raise _fail(path, f"sidecar gives both units = {units!r} and scale = {scale!r}; expected one")
    elif units is not None and scale is not None:
        raise MeshFormatError(f"give units or scale, not both; got units={units!r}, scale={scale!r}")
    if units is not None:
        if not isinstance(units, str) or units not in UNITS:
            raise _fail(path, f"unknown unit {units!r}; expected one of {sorted(UNITS)}")
        return str(units), UNITS[units], origin
    if scale is not None:
        if not is_number(scale) or not np.isfinite(float(scale)) or float(scale) <= 0:  # np.float32(2) too
            raise _fail(path, f"scale must be a positive number (source unit to mm), got {scale!r}")
        return "arbitrary", float(scale), origin
    if extent < 1.0:
        warnings.warn(
            f"{path}: no units given and the bounding box is {extent:.3g} units across (under 1): taken as metres, scaled by 1000 to mm",
            MimikaWarning,
            stacklevel=3,
        )
        return "m", 1000.0, "guess"
    return "mm", 1.0, "guess"


#: Text mesh formats whose files may carry non-UTF-8 bytes (a Latin-1 comment from a DCC).
_TEXT_FORMATS = {".obj", ".off"}


def _utf8(data: bytes) -> bytes:
    """Text bytes as UTF-8: non-UTF-8 text from a DCC is Latin-1 in practice (comments, material
    and file names); trimesh would otherwise reach for the optional ``charset_normalizer``."""
    try:
        data.decode("utf-8")
        return data
    except UnicodeDecodeError:
        return data.decode("latin-1").encode("utf-8")


class _TextResolver(trimesh.resolvers.FilePathResolver):
    """A file resolver that hands trimesh an OBJ's ``.mtl`` files as UTF-8 (a Latin-1 MTL would
    otherwise fail inside trimesh, which then loads the mesh with a grey placeholder texture)."""

    def get(self, name):
        data = super().get(name)
        return _utf8(data) if str(name).lower().endswith(".mtl") and isinstance(data, bytes) else data


def _mtllib_files(folder: Path, rest: str) -> tuple[list[Path], list[str]]:
    """``(files found, names missing)`` of an ``mtllib`` line: the whole rest of the line (a name
    with spaces), else its words (several material files)."""
    if (folder / rest).is_file():
        return [folder / rest], []
    words = rest.split()
    return [folder / w for w in words if (folder / w).is_file()], [w for w in words if not (folder / w).is_file()]


def _texture_files(folder: Path, rest: str) -> list[Path]:
    """The existing file a ``map_*`` line names: the whole rest (a name with spaces), else its
    last word (after options such as ``-s 1 1 1``)."""
    for name in (rest, *rest.split()[-1:]):
        if (folder / name).is_file():
            return [folder / name]
    return []


def mesh_files(path: str | os.PathLike) -> list[str]:
    """The files that reading the mesh at ``path`` reads, which a command must never overwrite:
    the mesh, its sidecar and the sidecar's texture, the material and texture files an OBJ
    names, and the buffers and images a .gltf or .glb names (those that exist). No geometry is parsed.
    """
    p = Path(path)
    out = [str(p)]
    side = p.with_name(p.stem + ".mimika.toml")
    if side.is_file():
        out.append(str(side))
        try:
            tex = read_sidecar(p).get("texture")
        except MeshFormatError:
            tex = None  # a bad sidecar is read_mesh's error to give
        if isinstance(tex, str):
            out.append(str(p.parent / tex))
    return out + _side_files(p)


def _glb_json(path: Path) -> str:
    """The JSON chunk of a binary glTF (12-byte header, then chunk length, type ``JSON``); "" when
    the file is not one (read_mesh's error to give)."""
    with open(path, "rb") as fh:
        head = fh.read(20)
        if len(head) < 20 or head[:4] != b"glTF" or head[16:20] != b"JSON":
            return ""
        n = struct.unpack("<I", head[12:16])[0]
        return fh.read(n).decode("utf-8")


def _gltf_files(path: Path) -> list[str]:
    """The external buffers and images a .gltf or .glb names by relative URI, that exist."""
    try:
        text = _glb_json(path) if path.suffix.lower() == ".glb" else path.read_text(encoding="utf-8")
        doc = json.loads(text) if text else None
    except (OSError, ValueError, RecursionError):
        return []
    if not isinstance(doc, dict):
        return []
    out = []
    for key in ("buffers", "images"):
        items = doc.get(key)
        for item in items if isinstance(items, list) else []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and uri and not uri.startswith("data:") and "://" not in uri:
                # the spec's percent-decoded name, and the raw one, which trimesh opens
                for name in dict.fromkeys((urllib.parse.unquote(uri), uri)):
                    if (path.parent / name).is_file():
                        out.append(str(path.parent / name))
    return out


def _side_files(path: Path) -> list[str]:
    """The material (``mtllib``) and texture (``map_*``) files an OBJ names, and the buffers and
    images a .gltf or .glb names, that exist."""
    if path.suffix.lower() in (".gltf", ".glb"):
        return _gltf_files(path)
    if path.suffix.lower() != ".obj":
        return []
    out = []
    try:
        text = _utf8(path.read_bytes())
        for rest in _OBJ_MTLLIB.findall(text):
            for mtl in _mtllib_files(path.parent, rest.decode("utf-8"))[0]:
                out.append(str(mtl))
                for tex in re.findall(rb"^[ \t]*map_\w+[ \t]+(.+?)[ \t]*$", _utf8(mtl.read_bytes()), flags=re.M):
                    out += [str(t) for t in _texture_files(mtl.parent, tex.decode("utf-8"))]
    except (OSError, UnicodeDecodeError):
        pass
    return out


def _load_text(path: Path):
    """Load an OBJ/OFF whose bytes may not be UTF-8 (see :func:`_utf8`)."""
    data = path.read_bytes()
    if b"\x00" in data[:65536]:
        raise MeshFormatError("the file is not text (binary data under a text format's name?)")
    text = _utf8(data)
    if text.startswith(b"\xef\xbb\xbf"):  # a BOM hides the first line from trimesh: vertex 1 lost, faces shifted
        text = text[3:]
    if path.suffix.lower() == ".obj":
        # trimesh splits OBJ lines on spaces only: a "v<TAB>" line was dropped. Only the geometry
        # lines: a tab in an mtllib or usemtl name is part of the name
        text = _OBJ_GEOMETRY_LINE.sub(lambda m: m.group().replace(b"\t", b" "), text)
        zero = _OBJ_ZERO_INDEX.search(text)
        if zero:  # trimesh drops such a face without a word
            line = text.count(b"\n", 0, zero.start()) + 1
            raise MeshFormatError(f"line {line}: expected face indices from 1 (OBJ counts from 1, or back from -1), got 0")
    for rest in _OBJ_MTLLIB.findall(text):
        for name in _mtllib_files(path.parent, rest.decode("utf-8"))[1]:  # trimesh then gives the mesh a grey placeholder texture, silently
            warnings.warn(f"{path}: its material file {name!r} is missing; the mesh has no texture from it",
                          MimikaWarning, stacklevel=4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return trimesh.load(io.BytesIO(text), file_type=path.suffix.lstrip(".").lower(), process=False,
                            resolver=_TextResolver(str(path)))


def _load(path: Path):
    try:
        if path.suffix.lower() in _TEXT_FORMATS:
            return _load_text(path)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return trimesh.load(str(path), process=False)
    except MeshFormatError as exc:  # mimika's own check of the text
        raise _fail(path, str(exc)) from None
    except Exception as exc:  # trimesh raises anything from KeyError to struct.error
        what = str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__
        if isinstance(exc, ImportError):  # trimesh reaching for an optional decoder of damaged text
            what = f"content it could not decode (it asked for the optional module {exc.name!r}): a damaged file?"
        kind = path.suffix.lstrip(".").upper()
        raise _fail(path, f"expected a readable {kind} mesh, got an error from the reader ({type(exc).__name__}): {what}") from None


def _geometries(path: Path, loaded) -> list[tuple[trimesh.Trimesh, np.ndarray]]:
    """Triangle geometries with their world transforms; refuses point clouds and empty files."""
    if isinstance(loaded, trimesh.Scene):
        items = []
        for node in loaded.graph.nodes_geometry:
            transform, name = loaded.graph[node]
            items.append((loaded.geometry[name], np.asarray(transform, dtype=np.float64)))
    else:
        items = [(loaded, np.eye(4))]
    meshes = [(g, t) for g, t in items if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if meshes:
        return meshes
    points = sum(len(getattr(g, "vertices", ())) for g, _ in items)
    kinds = sorted({type(g).__name__ for g, _ in items}) or ["nothing"]
    if any(isinstance(g, trimesh.PointCloud) for g, _ in items) or (points and not any(isinstance(g, trimesh.Trimesh) for g, _ in items)):
        raise _fail(path, f"expected a surface mesh with faces, got a point cloud of {points} points")
    raise _fail(path, f"expected a surface mesh with faces, got {points} vertices and no faces ({', '.join(kinds)})")


def _is_placeholder(img: Image.Image) -> bool:
    """trimesh's stand-in image (``empty_material``, 2 x 2 grey) for a mesh with UVs but no
    material file: not a texture, so the sidecar's ``texture`` still applies."""
    if img.size != (2, 2):
        return False
    stand_in = trimesh.visual.material.empty_material().image
    return stand_in is not None and img.convert("RGBA").tobytes() == stand_in.convert("RGBA").tobytes()


def _texture_of(geometry) -> Image.Image | None:
    mat = getattr(getattr(geometry, "visual", None), "material", None)
    img = getattr(mat, "baseColorTexture", None)
    if img is None:
        img = getattr(mat, "image", None)
    return img if isinstance(img, Image.Image) and not _is_placeholder(img) else None


def _obj_file_order(path: Path, vertices: np.ndarray) -> np.ndarray | None:
    """For an OBJ, the smallest file ``v`` index (0-based) of each position, or None."""
    try:
        rows = _OBJ_V.findall(path.read_bytes().removeprefix(b"\xef\xbb\xbf"))  # as _load_text reads it
        file_v = np.array(rows, dtype=np.float64)
    except (OSError, ValueError):
        return None
    if file_v.ndim != 2 or len(file_v) == 0:
        return None
    both = np.concatenate((vertices, file_v))
    _, inv = np.unique(both, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    first = np.full(inv.max() + 1, np.iinfo(np.int64).max)
    np.minimum.at(first, inv[len(vertices):], np.arange(len(file_v)))
    out = first[inv[: len(vertices)]]
    return None if (out == np.iinfo(np.int64).max).any() else out


def read_mesh(
    path: str | os.PathLike,
    *,
    units: str | None = None,
    scale: float | None = None,
    preprocess: bool = False,
    **preprocess_options,
) -> trimesh.Trimesh:
    """Read a mesh file into mm, welded by position, appearance in ``metadata``.

    Parameters
    ----------
    path : path-like
        An ``.obj``, ``.ply``, ``.stl``, ``.off``, ``.glb`` or ``.gltf`` file. A scene is merged
        with its node transforms applied.
    units : {"mm", "cm", "m"}, optional
        The file's length unit. Overrides the sidecar.
    scale : float, optional
        Factor from the file's unit to mm (for scans in arbitrary units). Not with ``units``.
    preprocess : bool
        Run :func:`mimika.engine.meshprep.preprocess_mesh` (METHOD.md §2) with
        ``preprocess_options``; its report is in ``metadata["mimika_preprocess"]`` and
        ``mimika_vertex_map`` is -1 for vertices that hole filling created.

    Returns
    -------
    trimesh.Trimesh
        Vertices ``(n, 3)`` float64 mm, faces ``(f, 3)`` int64, ``process=False`` (nothing
        reordered by trimesh). Vertices are ordered by their first source vertex (for OBJ:
        file order). Faces that welding made degenerate are dropped.

    Raises
    ------
    MeshFormatError
        Missing, empty or unreadable file, no faces, a point cloud, non-finite vertices, an
        unknown unit, a bad sidecar.
    """
    path = Path(path)
    if path.is_dir():
        raise _fail(path, "expected a mesh file, got a directory")
    if not path.is_file():
        raise _fail(path, "expected a mesh file, got no such file")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise _fail(path, f"expected one of {', '.join(MESH_SUFFIXES)}, got suffix {path.suffix or '(none)'!r}")
    if path.stat().st_size == 0:
        raise _fail(path, "expected a mesh, got an empty file (0 bytes)")
    sidecar = read_sidecar(path)
    parts = _geometries(path, _load(path))

    # Concatenate the geometries in world space: (N, 3) positions, (F, 3) faces.
    verts, faces, uvs, offset = [], [], [], 0
    for geom, transform in parts:
        v = np.asarray(geom.vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:  # an OBJ "v" line with two numbers, read by trimesh as is
            raise _fail(path, f"expected 3 coordinates per vertex, got vertices of shape {v.shape}")
        verts.append(v @ transform[:3, :3].T + transform[:3, 3])
        f = np.asarray(geom.faces, dtype=np.int64)
        if np.linalg.det(transform[:3, :3]) < 0:  # a mirroring node keeps outward normals
            f = f[:, ::-1]
        faces.append(f + offset)
        uv = getattr(geom.visual, "uv", None)
        uvs.append(None if uv is None or len(uv) != len(v) else np.asarray(uv, dtype=np.float64))
        offset += len(v)
    v_all, f_all = np.concatenate(verts), np.concatenate(faces)
    if not np.isfinite(v_all).all():
        bad = int((~np.isfinite(v_all)).any(axis=1).sum())
        raise _fail(path, f"expected finite vertex positions, got {bad} vertices with NaN or infinity")
    if f_all.min() < 0 or f_all.max() >= len(v_all):
        raise _fail(path, f"expected faces indexing the {len(v_all)} vertices, got range [{f_all.min()}, {f_all.max()}]")

    # Weld by exact position; order welded vertices by their first source vertex.
    _, first, inv = np.unique(v_all, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    source = np.arange(len(v_all))
    if path.suffix.lower() == ".obj":
        file_index = _obj_file_order(path, v_all)
        if file_index is not None:
            source = file_index
    first_source = np.full(len(first), np.iinfo(np.int64).max)
    np.minimum.at(first_source, inv, source)
    order = np.argsort(first_source, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    welded = v_all[first[order]]
    wf = rank[inv[f_all]]
    keep = (wf[:, 0] != wf[:, 1]) & (wf[:, 1] != wf[:, 2]) & (wf[:, 2] != wf[:, 0])
    if not keep.any():
        raise _fail(path, f"expected a surface mesh, got {len(wf)} faces that all collapse when the vertices are "
                          "welded by position (every corner at one point)")

    unit_name, factor, origin = _resolve_scale(path, units, scale, sidecar, float(np.ptp(welded, axis=0).max()))
    up = sidecar.get("up_axis", "Y")
    placed = welded * factor if up == "Y" else (welded @ UP_AXES[up].T) * factor  # a signed permutation: exact
    mesh = trimesh.Trimesh(vertices=placed, faces=wf[keep], process=False, validate=False)
    meta = mesh.metadata
    meta.update(
        mimika_up_axis=up,
        mimika_units=unit_name,
        mimika_units_from=origin,
        mimika_scale=factor,
        mimika_source=str(path),
        mimika_inputs=mesh_files(path),
        mimika_vertex_map=first_source[order].astype(np.int64),
    )
    if int((~keep).sum()):
        meta["mimika_welded_degenerate_faces"] = int((~keep).sum())
    if all(u is not None for u in uvs):
        # Face-varying UVs: corner j of face i reads uv[uv_faces[i, j]] (source vertex rows).
        uv_all = np.concatenate(uvs).astype(np.float32)
        if sidecar.get("flip_v", False):
            uv_all[:, 1] = 1.0 - uv_all[:, 1]
        meta["mimika_uv"] = {"uv": uv_all, "uv_faces": f_all[keep].astype(np.int32)}
    elif any(u is not None for u in uvs):
        warnings.warn(f"{path}: some parts have UVs and some do not; UVs dropped", MimikaWarning, stacklevel=2)
    texture = next((t for t in (_texture_of(g) for g, _ in parts) if t is not None), None)
    if texture is None and "texture" in sidecar:
        tex_path = path.parent / sidecar["texture"]
        try:
            with Image.open(tex_path) as img:
                texture = img.copy()
        except (OSError, ValueError) as exc:
            raise _fail(path, f"expected the sidecar texture {tex_path} to be an image, got {type(exc).__name__}: {exc}") from None
    if texture is not None:
        meta["mimika_texture"] = texture if texture.mode in ("RGB", "RGBA") else texture.convert("RGBA" if "A" in texture.getbands() else "RGB")
    if preprocess:
        mesh, _ = preprocess_mesh(mesh, **preprocess_options)
    return mesh
