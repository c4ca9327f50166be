"""The offscreen renderer of rigged faces (METHOD.md §11).

One :class:`Renderer` holds a standalone EGL context, the mesh's GPU buffers and two
framebuffers (multisampled for drawing, single-sample for readback). Each frame:

1. geometry by Eq. 8, ``p_f = p_0 + W (m_f - m_0)`` in head space, either on the CPU
   (:func:`mimika.engine.deform`, float32, uploaded) or in a vertex shader (six indices and six
   weights per vertex, the frame's displacements in a texture) captured by transform feedback;
2. smooth normals: area-weighted face normals summed over a vertex-face incidence (a
   scipy.sparse product on the CPU path, the same sum in a compute shader on the GPU path);
3. a draw with the head transform as model matrix, the scan's texture (an sRGB texture, or
   clay) and three lights (key, fill, rim) evaluated per vertex, with 4x MSAA; the overlays go
   into the colour target alone. Colour is premultiplied by alpha;
4. the 8-bit frame: the surface shader stores sRGB-encoded colour per sample (cheap on a
   software rasteriser); one pass per pixel (resolve.frag) reads the samples through an sRGB
   sampler (decoded to linear), averages them in linear light, unpremultiplies (PNG's straight
   alpha) and GL encodes the result into an sRGB target. The float frame (``render_float``:
   float32 colour, depth, normals) is resolved by GL, which averages linear values; the same
   pass makes its 8-bit frame (``render_both``). Read back into kept buffers and copied once
   with rows flipped (GL's origin is bottom-left). Shader options are compile-time defines
   (see mesh.frag).

Pixels are deterministic: the same inputs on the same driver give byte-identical frames.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping, Sequence

import moderngl
import numpy as np
import trimesh
from PIL import Image

from mimika.engine._checks import check_positive, is_whole, real_array, short_repr
from mimika.engine.deform import deform
from mimika.engine.rig import N_INFLUENCES, Rig
from mimika.errors import RenderError
from mimika.render.camera import Camera, frame_bounds
from mimika.render.context import check_gl, context_lock, create_context, current, is_software, shader_source, shader_variant
from mimika.render.images import srgb_to_linear
from mimika.render.lights import DEFAULT_LIGHTS, check_lights
from mimika.render.normals import VertexNormals
from mimika.render.overlays import group_colors, sphere, triangle_edges, weight_map_colors

__all__ = ["Renderer", "DEFAULT_LIGHTS", "DEFAULT_BACKGROUND", "CLAY"]

#: Background, sRGB-encoded RGBA in [0, 1].
DEFAULT_BACKGROUND = (0.16, 0.16, 0.18, 1.0)
#: Clay albedo (linear) used when the mesh has no texture.
CLAY = (0.50, 0.45, 0.40)
_AMBIENT = (0.05, 0.05, 0.055)
#: GL_SRGB8_ALPHA8: the scan's texture is stored sRGB-encoded and the sampler decodes it.
_GL_SRGB8_ALPHA8 = 0x8C43
#: GL_FRAMEBUFFER_SRGB: writes to sRGB targets encode linear colour (on for the resolve pass only).
_GL_FRAMEBUFFER_SRGB = 0x8DB9
#: Room below the face box for an open jaw, as a fraction of the face's height (the AnimFace
#: Jaw take drops the chin marker by 28 mm on a 159 mm forehead-to-chin box: 18 %).
JAW_ROOM = 0.25
#: Margin around the framed box (1 = tight).
FRAME_MARGIN = 1.15


def _mat(M) -> bytes:
    """A (4, 4) row-major column-vector matrix as GLSL column-major float32 bytes."""
    return np.ascontiguousarray(np.asarray(M, dtype=np.float32).T).tobytes()


def _set(prog: moderngl.Program, name: str, value) -> None:
    if name not in prog:  # uniforms the compiler dropped
        return
    u = prog[name]
    if isinstance(value, bytes):
        u.write(value)
    else:
        u.value = value


def _float_array(value, name: str) -> np.ndarray:
    """``value`` as float64, or a one-line RenderError (text, ragged lists, complex numbers)."""
    a = real_array(value)
    if a is None:
        raise RenderError(f"{name} must be an array of real numbers, got {short_repr(value)}")
    return a


_GL_TYPES = (moderngl.VertexArray, moderngl.Program, moderngl.ComputeShader, moderngl.Framebuffer,
             moderngl.Renderbuffer, moderngl.Texture, moderngl.Buffer)


def _gl_objects(values) -> list:
    """The moderngl objects among ``values`` (a dict, list or tuple, nested), each once, vertex
    arrays and programs before the buffers and textures they use."""
    found: dict[int, object] = {}
    stack = [values]
    while stack:
        v = stack.pop()
        if isinstance(v, dict):
            stack.extend(v.values())
        elif isinstance(v, (list, tuple)):
            stack.extend(v)
        elif isinstance(v, _GL_TYPES):
            found[id(v)] = v
            if isinstance(v, moderngl.Framebuffer):  # the renderbuffers are held by their framebuffers only
                stack.extend([*v.color_attachments, v.depth_attachment])
    return sorted(found.values(), key=lambda o: next(i for i, t in enumerate(_GL_TYPES) if isinstance(o, t)))


class Renderer:
    """Render a rig driven by marker positions (or a plain mesh) offscreen.

    Parameters
    ----------
    subject : Rig or trimesh.Trimesh
        A rig (Eq. 8 runs per frame) or a mesh rendered as it is. Meshes follow the mesh
        contract: vertices in mm, optional ``metadata["mimika_uv"]`` and ``["mimika_texture"]``.
    width, height : int
        Image size in pixels.
    mesh : trimesh.Trimesh, optional
        With a rig: the rigged mesh's appearance (UVs, texture); it must be the rig's mesh (same
        faces, vertices within ``APPEARANCE_TOLERANCE_MM``).
    camera : Camera, optional
        Default: from the front (+Z looking at -Z), vertical fov 30 degrees, framing a rig's
        face (its non-static vertices and markers, forehead to chin) extended downwards by
        ``JAW_ROOM`` of its height for an open jaw, or a plain mesh's whole box, with
        ``FRAME_MARGIN``.
    texture : "auto", None or PIL.Image.Image
        "auto" uses the mesh's texture when it has one and UVs; None renders clay.
    background : (4,) float
        sRGB-encoded RGBA in [0, 1].
    samples : int
        MSAA samples (0 or 1 = none; llvmpipe supports up to 4).
    skinning : "auto", "cpu" or "gpu"
        Where Eq. 8 runs; "auto" is the CPU on a software rasteriser, the shader on a GPU.
    lights : sequence of three (direction, radiance) pairs, optional
        Key, fill, rim (:mod:`mimika.render.lights`): directions towards the lights in view space,
        finite and not zero (normalised here); linear radiance, finite and >= 0. Default
        ``DEFAULT_LIGHTS``.
    overlays : sequence of str
        Any of ``"markers"`` (spheres coloured by group) and ``"triangles"`` (marker
        triangulation as lines); a rig is needed.
    marker_groups : mapping group -> labels, optional
        Groups for marker colours (a layout's ``groups``).
    weight_map : bool
        Colour the surface by each vertex's dominant marker instead of the texture.
    marker_radius : float, optional
        Overlay sphere radius in mm (default 1 % of the framed box's diagonal).
    ctx : moderngl.Context, optional
        A context to share; by default a new standalone EGL context. On a shared context each
        frame leaves GL_FRAMEBUFFER_SRGB off, the depth test on, face culling off and texture
        units 0-2 bound; :meth:`release` frees what the renderer made there.
    """

    def __init__(
        self,
        subject,
        *,
        width: int,
        height: int,
        mesh: trimesh.Trimesh | None = None,
        camera: Camera | None = None,
        texture="auto",
        background: Sequence[float] = DEFAULT_BACKGROUND,
        samples: int = 4,
        skinning: str = "auto",
        lights=None,
        overlays: Sequence[str] = (),
        marker_groups: Mapping[str, Sequence[str]] | None = None,
        weight_map: bool = False,
        marker_radius: float | None = None,
        ctx: moderngl.Context | None = None,
    ):
        if not (is_whole(width, 1) and is_whole(height, 1)) or width > 16384 or height > 16384:
            raise RenderError(f"image size must be whole numbers of 1..16384 pixels a side, got {short_repr(width)}x{short_repr(height)}")
        self.width, self.height = int(width), int(height)
        if isinstance(subject, Rig):
            self.rig: Rig | None = subject
            vertices, faces = subject.vertices, subject.faces
            look = mesh
            problem = None if look is None else subject.mesh_mismatch(np.asarray(look.vertices), np.asarray(look.faces))
            if problem is not None:
                raise RenderError(f"mesh must be the rig's ({subject.n_vertices} vertices, {len(subject.faces)} faces), got "
                                  f"{problem}; read it as the rig's was (--preprocess, --units or --scale as the rig was built with)")
        elif isinstance(subject, trimesh.Trimesh):
            self.rig = None
            vertices, faces = np.asarray(subject.vertices, np.float64), np.asarray(subject.faces, np.int64)
            look = subject
        else:
            raise RenderError(f"expected a Rig or a trimesh.Trimesh to render, got {type(subject).__name__}")
        if len(faces) == 0:
            raise RenderError("the mesh to render has no faces")
        self.rest = np.asarray(vertices, dtype=np.float32)
        self.faces = np.asarray(faces, dtype=np.int64)
        n = len(self.rest)
        bg = real_array(background)
        bg = np.full(0, np.nan) if bg is None else bg.reshape(-1)
        if bg.shape not in ((3,), (4,)) or not np.isfinite(bg).all() or (bg < 0).any() or (bg > 1).any():
            raise RenderError(f"background must be 3 or 4 numbers in [0, 1] (sRGB, alpha), got {short_repr(background)}")
        self.background = tuple(float(x) for x in np.append(bg, 1.0)[:4])
        if isinstance(overlays, str):
            raise RenderError(f"overlays must be a sequence of names, got the string {overlays!r} (give ({overlays!r},))")
        overlays = tuple(overlays)
        bad = [o for o in overlays if o not in ("markers", "triangles")]
        if bad:
            raise RenderError(f"overlays must be 'markers' or 'triangles', got {bad}")
        if (overlays or weight_map) and self.rig is None:
            raise RenderError("marker overlays and weight maps need a rig, got a plain mesh")
        self.overlays = overlays
        self.weight_map = bool(weight_map)
        self._marker_groups = {str(k): tuple(v) for k, v in dict(marker_groups or {}).items()}
        self._lights = DEFAULT_LIGHTS if lights is None else check_lights(lights)

        # ---- appearance: render vertices = unique (vertex, uv) corners
        uvmeta = None if look is None else look.metadata.get("mimika_uv")
        tex_img = None
        if texture == "auto":
            tex_img = None if look is None or uvmeta is None else look.metadata.get("mimika_texture")
        elif texture is not None:
            if not isinstance(texture, Image.Image):
                raise RenderError(f"texture must be 'auto', None or a PIL image, got {type(texture).__name__}")
            if uvmeta is None:
                raise RenderError("a texture needs UVs (mesh.metadata['mimika_uv']), got a mesh without them")
            tex_img = texture
        if self.weight_map:
            tex_img = None
        if uvmeta is not None:
            uv = np.asarray(uvmeta["uv"], dtype=np.float32)
            uvf = np.asarray(uvmeta["uv_faces"], dtype=np.int64)
            if uvf.shape != self.faces.shape:
                raise RenderError(f"uv_faces must be {self.faces.shape} like the faces, got {uvf.shape}")
            key = self.faces.reshape(-1) * len(uv) + uvf.reshape(-1)  # (3f,) corner key
            uniq, inverse = np.unique(key, return_inverse=True)
            rv_vertex = (uniq // len(uv)).astype(np.int32)
            rv_uv = uv[uniq % len(uv)]
            indices = inverse.reshape(-1, 3).astype(np.int32)
        else:
            rv_vertex = np.arange(n, dtype=np.int32)
            rv_uv = np.zeros((n, 2), np.float32)
            indices = self.faces.astype(np.int32)
        colors = np.broadcast_to(np.asarray(CLAY, np.float32), (len(rv_vertex), 3))
        if self.weight_map:
            colors = weight_map_colors(self.rig.influences, self.rig.weights, self.rig.static, self.rig.body_weight)[rv_vertex]
        self.mode = 2 if self.weight_map else (1 if tex_img is not None else 0)
        # (r,) rig vertex and (r, 2) uv of each render vertex, (f, 3) render-vertex triangles
        self._rv_vertex, self._rv_uv, self._indices = rv_vertex, rv_uv, indices

        # ---- camera
        if self.rig is not None and (~self.rig.static).any():
            box = np.concatenate([self.rest[~self.rig.static].astype(np.float64), self.rig.rest_markers])
            lo, hi = box.min(axis=0), box.max(axis=0)
            flo = lo.copy()
            flo[1] -= JAW_ROOM * (hi[1] - lo[1])  # the chin of an open jaw stays in the picture
        else:
            box = self.rest.astype(np.float64)
            lo, hi = box.min(axis=0), box.max(axis=0)
            flo = lo
        self.camera = camera if camera is not None else frame_bounds(
            flo, hi, aspect=self.width / self.height, margin=FRAME_MARGIN)
        vlo, vhi = self.rest.min(axis=0).astype(np.float64), self.rest.max(axis=0).astype(np.float64)
        self._center = (vlo + vhi) / 2
        self._radius = float(np.linalg.norm(vhi - vlo) / 2) or 1.0
        self.marker_radius = (0.01 * float(np.linalg.norm(hi - lo)) if marker_radius is None
                              else check_positive(marker_radius, name="marker_radius (mm)", error=RenderError))

        if skinning not in ("auto", "cpu", "gpu"):
            raise RenderError(f"skinning must be 'auto', 'cpu' or 'gpu', got {skinning!r}")
        if not is_whole(samples, 0) or (samples > 1 and int(samples) & (int(samples) - 1)):
            raise RenderError(f"samples must be 0, 1 or a power of two (MSAA samples), got {short_repr(samples)}")
        self.samples = 0 if samples in (0, 1) else int(samples)

        # ---- GL
        self._released = False
        self._owns_ctx = ctx is None
        self.ctx = ctx if ctx is not None else create_context()
        try:  # a failure from here on frees what was made: the garbage collector does not free GL contexts
            c = self.ctx
            self.software = is_software(c)
            if self.rig is None:
                self.skinning = "cpu"
            else:
                self.skinning = ("cpu" if self.software else "gpu") if skinning == "auto" else skinning
            if self.samples > c.max_samples:
                raise RenderError(f"samples must be at most {c.max_samples} on {c.info['GL_RENDERER']}, got {samples}")
            with current(c):  # make this context current (another may have been made current since), locked
                try:
                    self._build_gl(rv_vertex, rv_uv, colors, indices, tex_img)
                except moderngl.Error as exc:
                    raise RenderError(f"could not set up OpenGL objects: {exc}") from None
                check_gl(c, "renderer set-up")
        except BaseException:
            self.release()
            raise

    # ------------------------------------------------------------------ GL set-up
    def _build_gl(self, rv_vertex, rv_uv, colors, indices, tex_img) -> None:
        c = self.ctx
        n = len(self.rest)
        rv = np.zeros(len(rv_vertex), dtype=[("v", "<i4"), ("uv", "<f4", 2), ("c", "<f4", 3)])
        rv["v"], rv["uv"], rv["c"] = rv_vertex, rv_uv, colors
        self._rv_buf = c.buffer(rv.tobytes())
        self._ibo = c.buffer(np.ascontiguousarray(indices, dtype=np.int32).tobytes())
        self._passes: dict[bool, tuple] = {}  # floating -> (mesh program, mesh vao, overlay program)
        self.n_render_vertices = len(rv_vertex)
        self.n_triangles = len(indices)
        self._pos_buf = c.buffer(reserve=n * 12)
        self._nrm_buf = c.buffer(reserve=n * 12)
        self._normals = VertexNormals(self.faces, n)
        self._texture = None
        if tex_img is not None:
            img = tex_img.convert("RGBA").transpose(Image.Transpose.FLIP_TOP_BOTTOM)  # v = 0 at the bottom
            self._texture = c.texture(img.size, 4, img.tobytes(), internal_format=_GL_SRGB8_ALPHA8)
            self._texture.build_mipmaps()
            self._texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
            self._texture.repeat_x = self._texture.repeat_y = False
        else:
            self._texture = c.texture((1, 1), 4, b"\xff\xff\xff\xff")
        # GPU skinning: Eq. 8 in skin.vert, normals in normals.comp
        self._skin_vao = None
        if self.rig is not None:
            r = self.rig
            sk = np.zeros(n, dtype=[("p0", "<f4", 3), ("i0", "<i4", 3), ("i1", "<i4", 3), ("w0", "<f4", 3), ("w1", "<f4", 3)])
            sk["p0"] = self.rest
            sk["i0"], sk["i1"] = r.influences[:, :3], r.influences[:, 3:N_INFLUENCES]
            sk["w0"], sk["w1"] = r.weights[:, :3], r.weights[:, 3:N_INFLUENCES]
            self._skin_prog = c.program(vertex_shader=shader_source("skin.vert"), varyings=["out_pos"])
            self._skin_buf = c.buffer(sk.tobytes())
            self._skin_vao = c.vertex_array(
                self._skin_prog, [(self._skin_buf, "3f 3i 3i 3f 3f", "in_p0", "in_i0", "in_i1", "in_w0", "in_w1")]
            )
            self._disp_tex = c.texture((r.n_markers, 1), 3, dtype="f4")
            self._disp_tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            _set(self._skin_prog, "u_disp", 1)
            self._ncomp = c.compute_shader(shader_source("normals.comp"))
            off, inc = self._normals.csr()
            self._faces_buf = c.buffer(self.faces.astype(np.int32).tobytes())
            self._off_buf = c.buffer(off.tobytes())
            self._inc_buf = c.buffer(inc.tobytes())
            _set(self._ncomp, "u_n", n)
        self._neck_buf = None
        if self.rig is not None and self.rig.has_neck:  # (rest - pivot, body weight) per rig vertex
            k = np.empty((n, 4), dtype=np.float32)
            k[:, :3] = self.rig.vertices - self.rig.neck_pivot
            k[:, 3] = self.rig.body_weight
            self._neck_buf = c.buffer(k.tobytes())
        # overlays (their programs and vertex arrays are made with each pass)
        if self.overlays:
            sv, sf = sphere(2)
            self._sphere_buf = c.buffer(sv.tobytes())
            self._sphere_ibo = c.buffer(sf.tobytes())
            self._inst_buf = c.buffer(reserve=self.rig.n_markers * 24)
            self._marker_colors = group_colors(self.rig.labels, self._marker_groups)
            self._edges = triangle_edges(self.rig.triangles)
            self._line_buf = c.buffer(reserve=max(len(self._edges), 1) * 2 * 36)
        self._fb: dict[bool, dict] = {}  # floating -> framebuffers, made on first use
        self._encoded = None  # the 8-bit target of resolve.frag
        self._resolvers: dict[tuple[str, ...], tuple] = {}  # defines -> (program, vertex array)
        self._readbufs: dict[int, bytearray] = {}  # bytes -> a readback buffer kept between frames
        self._pass(False)

    def _pass(self, floating: bool) -> dict:
        """The programs and vertex arrays of the 8-bit (sRGB) or the float (MRT) pass, made once.

        The options are compile-time defines (see mesh.frag), so a fragment runs no switch.
        """
        if floating in self._passes:
            return self._passes[floating]
        c = self.ctx
        defs = ((("ALBEDO_TEXTURE",) if self.mode == 1 else ()) + (("FLOAT_TARGETS",) if floating else ())
                + (("NECK_BLEND",) if self._neck_buf is not None else ()))
        prog = c.program(vertex_shader=shader_variant("mesh.vert", defs),
                         fragment_shader=shader_variant("mesh.frag", defs))
        fmt, names = [], []
        for name, n, kind in (("in_vertex", 1, "i"), ("in_uv", 2, "f"), ("in_color", 3, "f")):
            if name in prog:  # an attribute the compiler dropped is skipped as padding
                fmt.append(f"{n}{kind}")
                names.append(name)
            else:
                fmt.append(f"{n * 4}x")
        vao = c.vertex_array(prog, [(self._rv_buf, " ".join(fmt), *names)], self._ibo)
        _set(prog, "u_texture", 0)
        p = {"prog": prog, "vao": vao, "oprog": None}
        if self.overlays:  # drawn into the colour target alone (see _fbos)
            odefs = ("FLOAT_TARGETS",) if floating else ()
            oprog = c.program(vertex_shader=shader_variant("overlay.vert", odefs),
                              fragment_shader=shader_variant("overlay.frag", odefs))
            p["oprog"] = oprog
            p["sphere_vao"] = c.vertex_array(
                oprog,
                [(self._sphere_buf, "3f", "in_pos"), (self._inst_buf, "3f 3f/i", "in_center", "in_color")],
                self._sphere_ibo,
            )
            p["line_vao"] = c.vertex_array(oprog, [(self._line_buf, "3f 3f 3f", "in_pos", "in_center", "in_color")])
        self._passes[floating] = p
        for prog_ in (prog, p["oprog"]):
            if prog_ is not None:
                self._set_lights(prog_, 0.12 if prog_ is prog else 0.3)
        return p

    def set_marker_groups(self, groups: Mapping[str, Sequence[str]]) -> None:
        """Colour overlay markers by these groups (a layout's ``groups``)."""
        if self.rig is not None:
            self._marker_colors = group_colors(self.rig.labels, {k: tuple(v) for k, v in dict(groups).items()})

    def _set_lights(self, prog: moderngl.Program, specular: float) -> None:
        """Light uniforms: unit directions and radiances as the columns of two mat3."""
        d = np.array([l[0] for l in self._lights], dtype=np.float64)
        d /= np.array([[math.hypot(*l[0])] for l in self._lights])  # hypot: no underflow on tiny directions
        col = np.array([l[1] for l in self._lights], dtype=np.float64)
        _set(prog, "u_light_dirs", d.astype(np.float32).tobytes())  # row i of d = column i in GLSL
        _set(prog, "u_light_colors", col.astype(np.float32).tobytes())
        _set(prog, "u_ambient", _AMBIENT)
        _set(prog, "u_specular", specular)

    # ------------------------------------------------------------------ framebuffers
    def _fbos(self, floating: bool) -> dict:
        """The framebuffers of the 8-bit or the float pass, made once.

        ``mrt``: every draw target and the depth buffer; ``overlay``: the colour target and the
        depth buffer (overlays leave Z and N alone); ``draw`` and ``resolved``: one framebuffer
        per target before and after GL's MSAA resolve (the float pass; without MSAA the same
        ones); ``color``: the texture resolve.frag reads, with its ``defines``. The 8-bit pass
        stores straight sRGB-encoded colour and alpha per sample (FRAMEBUFFER_SRGB off: as the
        shader wrote it) in an SRGB8_ALPHA8 (multisample) texture that resolve.frag reads
        sample by sample, decoded; GL's resolve of an 8-bit target would average the encoded
        values. The float pass's colour is premultiplied float32.
        """
        if floating in self._fb:
            return self._fb[floating]
        made: list = []
        try:
            fb = self._make_fbos(floating, made)
        except moderngl.Error as exc:  # a size the driver cannot allocate (16384x16384 with 4x MSAA on llvmpipe)
            for obj in made:  # what was made before the driver refused: freed now, not with the context
                obj.release()
            raise RenderError(f"could not make the {self.width}x{self.height} framebuffers with {self.samples or 'no'} "
                              f"MSAA samples on {self.ctx.info['GL_RENDERER']} ({exc}): use a smaller size or fewer "
                              f"samples") from None
        self._fb[floating] = fb
        return fb

    def _make_fbos(self, floating: bool, made: list) -> dict:
        """:meth:`_fbos`' framebuffers, made; each GL object is appended to ``made`` as it is."""
        c, size, s = self.ctx, (self.width, self.height), self.samples

        def keep(obj):
            made.append(obj)
            return obj

        depth = keep(c.depth_renderbuffer(size, samples=s))
        if floating:
            color = keep(c.texture(size, 4, dtype="f4"))  # the resolved colour (or the drawn one without MSAA)
            zn = [keep(c.renderbuffer(size, 4, samples=s, dtype="f4")) for _ in range(2)]  # depth & coverage, normal
            if s:
                draw = [keep(c.renderbuffer(size, 4, samples=s, dtype="f4")), *zn]
                res = [color, *(keep(c.renderbuffer(size, 4, dtype="f4")) for _ in range(2))]
            else:
                draw = res = [color, *zn]
            defines: tuple[str, ...] = ()  # GL resolves: premultiplied linear, one sample a pixel
        else:
            color = keep(c.texture(size, 4, samples=s, internal_format=_GL_SRGB8_ALPHA8))
            draw = res = [color]
            defines = ("MULTISAMPLE", "STRAIGHT") if s else ("STRAIGHT",)
        singles = [keep(c.framebuffer(color_attachments=[a])) for a in draw]
        fb = {
            "mrt": keep(c.framebuffer(color_attachments=draw, depth_attachment=depth)),
            "overlay": keep(c.framebuffer(color_attachments=[draw[0]], depth_attachment=depth)),
            "draw": singles,
            "resolved": [keep(c.framebuffer(color_attachments=[a])) for a in res] if res is not draw else singles,
            "color": color,
            "defines": defines,
        }
        return fb

    # ------------------------------------------------------------------ per frame
    def _geometry(self, positions, fbo) -> None:
        """Fill the positions and normals buffers for one frame (Eq. 8 in head space)."""
        if positions is None or self.rig is None:
            if positions is not None:
                raise RenderError("marker positions need a rig; a plain mesh renders as it is")
            self._upload(self.rest)
            return
        pos = _float_array(positions, "marker positions")
        m = self.rig.n_markers
        if pos.shape != (m, 3):
            raise RenderError(f"marker positions must be ({m}, 3) in the rig's label order, got {pos.shape}")
        if self.skinning == "cpu":
            self._upload(deform(self.rig, pos, dtype=np.float32))
        else:
            self._skin_on_gpu(pos, fbo)

    def _upload(self, P) -> None:
        P = np.ascontiguousarray(P, dtype=np.float32)
        self._pos_buf.write(P.tobytes())
        self._nrm_buf.write(self._normals(P).tobytes())

    def _skin_on_gpu(self, pos, fbo) -> None:
        d = np.ascontiguousarray(pos - self.rig.rest_markers, dtype=np.float32)  # (m, 3) m_f - m_0
        self._disp_tex.write(d.tobytes())
        self._disp_tex.use(1)
        fbo.use()  # no default framebuffer: a TF pass without a bound FBO writes nothing
        self._skin_vao.transform(self._pos_buf, mode=moderngl.POINTS, vertices=self.rig.n_vertices)
        for i, buf in enumerate((self._pos_buf, self._faces_buf, self._off_buf, self._inc_buf, self._nrm_buf)):
            buf.bind_to_storage_buffer(i)
        self._ncomp.run(group_x=math.ceil(self.rig.n_vertices / 64))
        self.ctx.memory_barrier()

    def skin_gpu(self, positions) -> np.ndarray:
        """Eq. 8 in the vertex shader, read back through transform feedback: (n, 3) float32 mm.

        Parameters
        ----------
        positions : (m, 3) float, mm, the rig's label order (head space)
        """
        if self.rig is None:
            raise RenderError("skin_gpu needs a rig, got a plain mesh")
        pos = _float_array(positions, "marker positions")
        if pos.shape != (self.rig.n_markers, 3):
            raise RenderError(f"marker positions must be ({self.rig.n_markers}, 3), got {pos.shape}")
        with self._live_ctx():
            self._skin_on_gpu(pos, self._fbos(False)["mrt"])
            check_gl(self.ctx, "GPU skinning")
            return np.frombuffer(self._pos_buf.read(), dtype=np.float32).reshape(-1, 3).copy()

    def gpu_normals(self) -> np.ndarray:
        """(n, 3) float32 normals last written to the normals buffer (for tests)."""
        with self._live_ctx():
            return np.frombuffer(self._nrm_buf.read(), dtype=np.float32).reshape(-1, 3).copy()

    def _model(self, head_transform) -> np.ndarray:
        if head_transform is None:
            return np.eye(4)
        T = _float_array(head_transform, "head_transform")
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise RenderError(f"head_transform must be a finite (4, 4) matrix, got shape {T.shape}")
        return T

    def _draw(self, positions, head_transform, floating: bool):
        """Draw one frame with this renderer's context current; returns the resolved FBOs."""
        fb = self._fbos(floating)
        mrt = fb["mrt"]
        model = self._model(head_transform)
        self._geometry(positions, mrt)
        bg = np.asarray(self.background, dtype=np.float32)
        self.ctx.disable_direct(_GL_FRAMEBUFFER_SRGB)  # the 8-bit pass stores what its shaders encode
        if floating:
            mrt.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)  # every attachment 0 (Z, N coverage), depth far
            col = np.append(srgb_to_linear(bg[:3]) * bg[3], bg[3])  # linear, premultiplied
            fb["draw"][0].clear(*(float(x) for x in col))  # the colour attachment gets the background
        else:  # one 8-bit target: straight sRGB colour and alpha, the background as given
            mrt.clear(*(float(x) for x in bg), depth=1.0)
        mrt.use()
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.disable(moderngl.CULL_FACE)
        view = self.camera.view()
        near, far = self.camera.clip_range(model[:3, :3] @ self._center + model[:3, 3], self._radius * 1.5)
        proj = self.camera.projection(self.width / self.height, near, far)
        ps = self._pass(floating)
        for prog in (ps["prog"], ps["oprog"]):
            if prog is None:
                continue
            _set(prog, "u_view", _mat(view))
            _set(prog, "u_proj", _mat(proj))
        _set(ps["prog"], "u_model", _mat(model))
        self._texture.use(0)
        self._pos_buf.bind_to_storage_buffer(0)
        self._nrm_buf.bind_to_storage_buffer(4)
        if self._neck_buf is not None:
            self._neck_buf.bind_to_storage_buffer(5)
        ps["vao"].render(moderngl.TRIANGLES)
        if self.overlays:
            fb["overlay"].use()
            self._draw_overlays(positions, model, ps)
        if self.samples and floating:
            for src, dst in zip(fb["draw"], fb["resolved"]):
                self.ctx.copy_framebuffer(dst, src)
        check_gl(self.ctx, "rendering")
        return fb

    def _resolve_8bit(self, fb: dict) -> moderngl.Framebuffer:
        """The 8-bit, straight-alpha sRGB frame of a drawn pass (resolve.frag), in an sRGB target."""
        c = self.ctx
        defines = fb["defines"]
        if defines not in self._resolvers:
            prog = c.program(vertex_shader=shader_source("resolve.vert"),
                             fragment_shader=shader_variant("resolve.frag", defines))
            _set(prog, "u_color", 2)
            self._resolvers[defines] = (prog, c.vertex_array(prog, []))
        if self._encoded is None:
            self._encoded = c.framebuffer(color_attachments=[
                c.texture((self.width, self.height), 4, internal_format=_GL_SRGB8_ALPHA8)])
        self._encoded.use()
        c.disable(moderngl.DEPTH_TEST)
        fb["color"].use(2)
        c.enable_direct(_GL_FRAMEBUFFER_SRGB)  # GL encodes the linear output
        self._resolvers[defines][1].render(moderngl.TRIANGLES, vertices=3)
        c.disable_direct(_GL_FRAMEBUFFER_SRGB)
        c.enable(moderngl.DEPTH_TEST)
        check_gl(c, "resolving the 8-bit frame")
        return self._encoded

    def _draw_overlays(self, positions, model, ps) -> None:
        if positions is None:
            pts = self.rig.rest_markers
        else:
            pts = np.asarray(positions, dtype=np.float64)
        pts = (pts @ model[:3, :3].T + model[:3, 3]).astype(np.float32)  # (m, 3) scene space
        ok = np.isfinite(pts).all(axis=1)
        oprog = ps["oprog"]
        _set(oprog, "u_lit", True)
        if "triangles" in self.overlays and len(self._edges):
            e = self._edges[ok[self._edges].all(axis=1)]
            if len(e):
                ends = pts[e.reshape(-1)]  # (2e, 3)
                data = np.concatenate([ends, np.zeros_like(ends), np.full_like(ends, 0.9)], axis=1)
                self._line_buf.orphan(data.nbytes)
                self._line_buf.write(np.ascontiguousarray(data, np.float32).tobytes())
                _set(oprog, "u_radius", 1.0)
                _set(oprog, "u_lit", False)
                self.ctx.disable(moderngl.DEPTH_TEST)
                ps["line_vao"].render(moderngl.LINES, vertices=len(ends))
                self.ctx.enable(moderngl.DEPTH_TEST)
                _set(oprog, "u_lit", True)
        if "markers" in self.overlays and ok.any():
            inst = np.concatenate([pts[ok], self._marker_colors[ok]], axis=1).astype(np.float32)
            self._inst_buf.orphan(inst.nbytes)
            self._inst_buf.write(inst.tobytes())
            _set(oprog, "u_radius", self.marker_radius)
            ps["sphere_vao"].render(moderngl.TRIANGLES, instances=int(ok.sum()))

    def _read(self, fbo, components: int, dtype: str) -> np.ndarray:
        """Read pixels into a buffer kept between frames, then one copy that flips the rows."""
        item = 1 if dtype == "f1" else 4
        size = self.width * self.height * components * item
        buf = self._readbufs.get(size)
        if buf is None:
            buf = self._readbufs[size] = bytearray(size)
        fbo.read_into(buf, components=components, dtype=dtype, alignment=1)
        a = np.frombuffer(buf, dtype=np.uint8 if dtype == "f1" else np.float32)
        return a.reshape(self.height, self.width, components)[::-1].copy()  # GL rows bottom-up

    # ------------------------------------------------------------------ public
    def render(self, positions=None, *, head_transform=None) -> np.ndarray:
        """Render one frame: (H, W, 4) uint8, sRGB-encoded RGBA with straight alpha, row 0 at the top.

        Parameters
        ----------
        positions : (m, 3) float, mm, optional
            Marker positions in the rig's label order, head space (Eq. 8); None renders the
            rest pose (or a plain mesh as it is).
        head_transform : (4, 4) float, optional
            Head space -> scene (column-vector convention), applied after Eq. 8.
        """
        with self._live_ctx():
            fb = self._draw(positions, head_transform, floating=False)
            if not self.samples and self.background[3] == 1.0:  # one opaque sample per pixel: stored as the PNG wants it
                return self._read(fb["draw"][0], 4, "f1")
            return self._read(self._resolve_8bit(fb), 4, "f1")

    def render_float(self, positions=None, *, head_transform=None) -> dict[str, np.ndarray]:
        """Render one frame in float: ``RGBA`` (H, W, 4) linear, ``Z`` (H, W), ``N`` (H, W, 3).

        ``RGBA`` is premultiplied by alpha (OpenEXR's convention; with an opaque background,
        the default, alpha is 1 everywhere). ``Z`` is the distance along the camera's view axis
        in scene units (mm), ``inf`` where no surface is; ``N`` is the unit scene-space normal
        facing the camera, 0 where no surface. At anti-aliased edges Z and N are
        coverage-weighted averages of the samples that hit the face. Overlays are in ``RGBA``
        only. All float32, row 0 at the top.
        """
        return self._render_float(positions, head_transform, with_8bit=False)[1]

    def render_both(self, positions=None, *, head_transform=None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``(render(...), render_float(...))`` from one draw. The 8-bit frame is the float
        frame's colour, unpremultiplied and sRGB-encoded (to within one 8-bit step of
        :func:`mimika.render.linear_to_srgb`). It differs from :meth:`render`'s, a draw with
        8-bit samples, by one step where nothing is brighter than 1; at anti-aliased edges of
        highlights or lit overlay spheres brighter than 1, which the 8-bit pass clips per sample
        before averaging, by more (up to 30 steps on 0.9 % of the pixels of a 240x240 Jaw frame
        with marker overlays; up to 4 on 0.03 % without)."""
        return self._render_float(positions, head_transform, with_8bit=True)

    def _render_float(self, positions, head_transform, *, with_8bit: bool):
        with self._live_ctx():
            fb = self._draw(positions, head_transform, floating=True)
            res = fb["resolved"]
            rgba = self._read(res[0], 4, "f4")
            zc = self._read(res[1], 4, "f4")
            nc = self._read(res[2], 4, "f4")
            png = self._read(self._resolve_8bit(fb), 4, "f1") if with_8bit else None
        cov = zc[..., 1]
        hit = cov > 0
        Z = np.full((self.height, self.width), np.inf, dtype=np.float32)
        Z[hit] = zc[hit, 0] / cov[hit]
        N = np.zeros((self.height, self.width, 3), dtype=np.float32)
        nn = nc[hit, :3]
        ln = np.linalg.norm(nn, axis=1)
        good = ln > 0
        nn[good] /= ln[good, None]
        N[hit] = nn
        return png, {"RGBA": rgba, "Z": Z, "N": N}

    @contextlib.contextmanager
    def _live_ctx(self):
        """The context to draw with, current in this thread and locked against other threads
        (:func:`~mimika.render.context.context_lock`) for the block; a released renderer is said as
        such (moderngl would raise an AttributeError about an InvalidObject)."""
        with context_lock(self.ctx):
            if self._released:  # under the lock: a release in another thread is finished or not begun
                raise RenderError("expected a live renderer, got one that was released (release() or the end of its "
                                  "with block); make a new Renderer")
            with self.ctx:
                yield self.ctx

    @property
    def gl_renderer(self) -> str:
        return str(self.ctx.info.get("GL_RENDERER", ""))

    def release(self) -> None:
        """Free the context when this renderer made it. On a context passed in, which stays the
        caller's, free the GL objects this renderer made there (buffers, textures, framebuffers,
        programs), so that many renderers can come and go on one context."""
        with context_lock(self.ctx):  # not while another thread draws with it
            if self._released:
                return
            self._released = True
            if self._owns_ctx:
                self.ctx.release()
                return
            self._release_objects()

    def _release_objects(self) -> None:
        with self.ctx:
            # moderngl rebinds the framebuffer bound before each clear: leave the default one bound,
            # not one released here (the caller's next draw would fail with GL_INVALID_OPERATION)
            self.ctx.detect_framebuffer(0).use()
            for obj in _gl_objects(self.__dict__):
                obj.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.release()
