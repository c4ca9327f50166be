"""The offscreen renderer on real GL (Mesa llvmpipe, EGL) with the scanned head and a real take."""

from __future__ import annotations

import moderngl
import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from mimika.engine import deform
from mimika.errors import RenderError
from mimika.render import Camera, Renderer, VertexNormals, linear_to_srgb, read_exr, write_exr, write_png

FRAMES = (0, 420, 800, 1210)


def _ray_z(mesh_v, faces, x, y) -> float:
    """Largest z where the line (x, y, z) meets the mesh (Moller-Trumbore, vectorised)."""
    a, b, c = mesh_v[faces[:, 0]], mesh_v[faces[:, 1]], mesh_v[faces[:, 2]]
    o = np.array([x, y, 1e4])
    d = np.array([0.0, 0.0, -1.0])
    e1, e2 = b - a, c - a
    p = np.cross(d, e2)
    det = (e1 * p).sum(1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - a
    u = (s * p).sum(1) * inv
    q = np.cross(s, e1)
    v = (q * d).sum(1) * inv
    t = (q * e2).sum(1) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return float(o[2] - t[hit].min())


@pytest.fixture(scope="module")
def head_renderers(jaw, gl_context):
    rig, pos, H, take, mesh = jaw
    cpu = Renderer(rig, mesh=mesh, width=160, height=128, skinning="cpu", ctx=gl_context)
    gpu = Renderer(rig, mesh=mesh, width=160, height=128, skinning="gpu", ctx=gl_context)
    return cpu, gpu


def test_auto_skinning_is_cpu_on_llvmpipe(jaw, ctx):
    rig, *_ , mesh = jaw
    r = Renderer(rig, mesh=mesh, width=8, height=8, ctx=ctx)
    assert "llvmpipe" in r.gl_renderer
    assert r.skinning == "cpu"


@pytest.mark.parametrize("frame", FRAMES)
def test_gpu_skinning_matches_eq8_through_transform_feedback(jaw, head_renderers, ctx, frame):
    rig, pos, *_ = jaw
    _, gpu = head_renderers
    got = gpu.skin_gpu(pos[frame])
    want = deform(rig, pos[frame], dtype=np.float64)
    moved = np.abs(want - rig.vertices).max()
    assert frame == 0 or moved > 1.0  # the take really moves the face
    np.testing.assert_allclose(got, want, atol=1e-4, rtol=0)
    # and the compute-shader normals match the sparse CPU normals
    np.testing.assert_allclose(gpu.gpu_normals(), VertexNormals(rig.faces, rig.n_vertices)(got), atol=1e-3)


@settings(max_examples=10)
@given(st.integers(0, 2**32 - 1))
def test_gpu_and_cpu_skinning_agree_on_random_motion(jaw, head_renderers, seed):
    rig, pos, *_ = jaw
    _, gpu = head_renderers
    d = np.random.default_rng(seed).normal(scale=8.0, size=pos[0].shape)
    p = rig.rest_markers + d
    np.testing.assert_allclose(gpu.skin_gpu(p), deform(rig, p, dtype=np.float32), atol=1e-4, rtol=0)
    assert gpu.ctx.error == "GL_NO_ERROR"


def test_a_missing_marker_gives_the_same_finite_normals_on_gpu_and_cpu(jaw, head_renderers, ctx):
    rig, pos, *_ = jaw
    _, gpu = head_renderers
    p = pos[800].copy()
    p[rig.labels.index("Chin")] = np.nan
    P = gpu.skin_gpu(p)
    assert np.isnan(P).any()  # the chin's vertices
    N = gpu.gpu_normals()
    assert np.isfinite(N).all()
    np.testing.assert_allclose(N, VertexNormals(rig.faces, rig.n_vertices)(P), atol=1e-3)


def test_cpu_and_gpu_paths_render_the_same_picture(jaw, head_renderers, ctx):
    rig, pos, H, *_ = jaw
    cpu, gpu = head_renderers
    a = cpu.render(pos[800], head_transform=H[800])
    b = gpu.render(pos[800], head_transform=H[800])
    diff = np.abs(a.astype(int) - b).max(axis=-1)
    assert (diff > 2).mean() <= 0.001  # float rounding may flip an edge sample, no more


def test_rendering_is_deterministic_across_contexts(jaw, tmp_path, ctx):
    rig, pos, H, _, mesh = jaw
    files = []
    for k in range(2):
        r = Renderer(rig, mesh=mesh, width=128, height=96, overlays=("markers",))  # own context each
        files.append(write_png(tmp_path / f"{k}.png", r.render(pos[800], head_transform=H[800])))
        r.release()
    assert files[0].read_bytes() == files[1].read_bytes()


def test_face_is_lit_textured_and_upright(jaw, head_renderers, ctx):
    rig, pos, H, _, mesh = jaw
    cpu, _ = head_renderers
    img = cpu.render()
    bg = np.round(np.array(cpu.background) * 255).astype(np.uint8)
    fg = (img != bg).any(axis=-1)
    assert 0.2 < fg.mean() < 0.95
    # upright: the top of the head is near the top edge; the chin leaves the bottom rows covered
    rows = np.flatnonzero(fg.any(axis=1))
    assert rows[0] < img.shape[0] * 0.2
    # upright: the crown (narrow) is at the top, the neck and shoulders (wide) at the bottom
    h = img.shape[0]
    assert fg[: h // 8].sum() < fg[-h // 8 :].sum()
    lum = img[..., :3].astype(float).mean(-1)
    assert lum[fg].mean() > 60  # lit, not black
    clay = Renderer(rig, width=160, height=128, ctx=ctx).render()
    assert np.abs(clay.astype(int) - img).max() > 30  # texture differs from clay


def test_head_transform_moves_the_picture(jaw, head_renderers, ctx):
    rig, pos, *_ = jaw
    cpu, _ = head_renderers
    T = np.eye(4)
    T[0, 3] = 30.0  # 30 mm to the subject's left (+X), i.e. right in the picture
    a, b = cpu.render(), cpu.render(head_transform=T)
    bg = np.round(np.array(cpu.background) * 255).astype(np.uint8)
    ca = np.nonzero((a != bg).any(-1))[1].mean()
    cb = np.nonzero((b != bg).any(-1))[1].mean()
    assert cb - ca > 5


def test_exr_round_trip_and_depth_in_mm(jaw, tmp_path, ctx):
    rig, pos, H, _, mesh = jaw
    r = Renderer(rig, mesh=mesh, width=96, height=96, ctx=ctx)
    d = r.render_float()
    p = write_exr(tmp_path / "f.exr", d["RGBA"], z=d["Z"], normals=d["N"])
    back = read_exr(p)
    for k in ("RGBA", "Z", "N"):
        np.testing.assert_array_equal(back[k], d[k])
    # Z at the image centre is the camera's distance to the surface along the view axis
    cam = r.camera
    z_surface = _ray_z(rig.vertices, rig.faces, cam.position[0], cam.position[1])
    want = cam.position[2] - z_surface
    centre = back["Z"][47:49, 47:49].mean()
    np.testing.assert_allclose(centre, want, atol=1.0)
    assert np.isinf(back["Z"][0, 0]) and back["RGBA"][0, 0, 3] == pytest.approx(1.0)
    np.testing.assert_allclose(np.linalg.norm(back["N"][48, 48]), 1.0, atol=1e-4)
    hit = np.isfinite(back["Z"])
    assert np.median(back["N"][hit][:, 2]) > 0.5  # the face looks at the camera (+Z)


def test_depth_of_a_plane_is_exact(ctx):
    quad = trimesh.Trimesh([[-100, -100, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]], [[0, 1, 2], [0, 2, 3]])
    cam = Camera(position=(0, 0, 400.0), target=(0, 0, 0), fov=20)
    d = Renderer(quad, width=33, height=33, camera=cam, ctx=ctx).render_float()
    np.testing.assert_allclose(d["Z"], 400.0, rtol=1e-5)
    np.testing.assert_allclose(d["N"][16, 16], [0, 0, 1], atol=1e-6)


@pytest.mark.parametrize("floating", [False, True])
def test_framebuffers_the_driver_cannot_make_are_a_render_error(ctx, monkeypatch, floating):
    """llvmpipe cannot make 16384x16384 with 4x MSAA (a size the size check allows): moderngl's
    error came through as a traceback from mimika render; now a RenderError that says what to do."""
    quad = trimesh.Trimesh([[-100, -100, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]], [[0, 1, 2], [0, 2, 3]])
    r = Renderer(quad, width=16, height=12, ctx=ctx)

    made = []  # the textures and renderbuffers made before the driver refuses: freed with the error

    def recorded(make):
        return lambda *args, **kwargs: made.append(make(*args, **kwargs)) or made[-1]

    def incomplete(*args, **kwargs):
        raise moderngl.Error("the framebuffer is not complete (INCOMPLETE_ATTACHMENT)")

    for name in ("texture", "renderbuffer", "depth_renderbuffer"):
        monkeypatch.setattr(ctx, name, recorded(getattr(ctx, name)))
    monkeypatch.setattr(ctx, "framebuffer", incomplete)
    try:
        with pytest.raises(RenderError, match=r"could not make the 16x12 framebuffers with 4 MSAA samples on .*"
                                              r"\(the framebuffer is not complete .*\): use a smaller size or fewer samples"):
            r.render_float() if floating else r.render()
        assert len(made) >= 2 and all(type(o.mglo).__name__ == "InvalidObject" for o in made)  # released
    finally:
        monkeypatch.undo()
        r.release()


def test_overlays_and_weight_map_draw(jaw, ctx):
    rig, pos, H, _, mesh = jaw
    base = Renderer(rig, mesh=mesh, width=96, height=96, ctx=ctx).render(pos[800])
    over = Renderer(rig, mesh=mesh, width=96, height=96, ctx=ctx, overlays=("markers", "triangles")).render(pos[800])
    wm = Renderer(rig, mesh=mesh, width=96, height=96, ctx=ctx, weight_map=True).render(pos[800])
    assert (np.abs(over.astype(int) - base) > 20).any(-1).mean() > 0.01
    assert (np.abs(wm.astype(int) - base) > 20).any(-1).mean() > 0.1


def test_bad_input_is_refused_clearly(jaw, ctx):
    rig, pos, *_ , mesh = jaw
    with pytest.raises(RenderError, match=r"marker positions must be \(41, 3\)"):
        Renderer(rig, width=8, height=8, ctx=ctx).render(pos[0, :5])
    with pytest.raises(RenderError, match="need a rig"):
        Renderer(mesh, width=8, height=8, ctx=ctx, overlays=("markers",))
    with pytest.raises(RenderError, match="skinning must be"):
        Renderer(rig, width=8, height=8, ctx=ctx, skinning="fast")
    with pytest.raises(RenderError, match="head_transform must be"):
        Renderer(mesh, width=8, height=8, ctx=ctx).render(head_transform=np.eye(3))
    with pytest.raises(RenderError, match="image size"):
        Renderer(mesh, width=0, height=8, ctx=ctx)
    # found by a fuzz of the arguments: truncated, cast, clipped or raw errors before
    for kw, match in (({"width": 64.5}, "whole numbers of 1..16384"), ({"width": "64"}, "whole numbers"),
                      ({"width": None}, "whole numbers"), ({"width": True}, "whole numbers"),
                      ({"samples": 3}, "power of two"), ({"samples": "4"}, "power of two"), ({"samples": 2.5}, "power of two"),
                      ({"samples": -1}, "power of two"), ({"background": "red"}, r"background must be 3 or 4 numbers in \[0, 1\]"),
                      ({"background": (2, -1, 0.5, 0.5)}, "background must be"), ({"marker_radius": -1}, "marker_radius"),
                      ({"overlays": "markers"}, r"got the string 'markers' \(give \('markers',\)\)")):
        args = {"width": 8, "height": 8, **kw}
        with pytest.raises(RenderError, match=match):
            Renderer(rig if "overlays" in kw or "marker_radius" in kw else mesh, ctx=ctx, **args)
    r = Renderer(rig, width=8, height=8, ctx=ctx)
    for bad in ("abc", [[1, 2], [3]], pos[0].astype(complex)):  # raw ValueError / ComplexWarning before
        with pytest.raises(RenderError, match="marker positions must be an array of real numbers"):
            r.render(bad)
    with pytest.raises(RenderError, match="head_transform must be an array of real numbers"):
        r.render(pos[0], head_transform="eye")


def test_png_is_the_srgb_encoding_of_the_float_render(jaw, ctx):
    """The shader's pow-free sRGB encoding agrees with the exact curve applied to the float frame."""
    rig, pos, H, _, mesh = jaw
    r = Renderer(rig, mesh=mesh, width=160, height=120, samples=0, ctx=ctx)  # no MSAA: no resolve order
    png = r.render(pos[441], head_transform=H[441]).astype(int)
    lin = r.render_float(pos[441], head_transform=H[441])["RGBA"]
    want = np.round(linear_to_srgb(lin[..., :3]).astype(np.float64) * 255).astype(int)
    d = np.abs(png[..., :3] - want)
    assert d.max() <= 1
    assert (d > 0).mean() < 0.05


def _ndc(r: Renderer, points, T) -> np.ndarray:
    """(q, 3) head-space points -> (q, 2) normalised device coordinates of r's camera."""
    near, far = r.camera.clip_range(T[:3, :3] @ r._center + T[:3, 3], r._radius * 1.5)
    M = r.camera.projection(r.width / r.height, near, far) @ r.camera.view() @ T
    h = np.c_[points, np.ones(len(points))] @ M.T
    return h[:, :2] / h[:, 3:]


@pytest.mark.parametrize("size", [(256, 256), (1280, 720), (480, 640)])
def test_default_camera_keeps_the_whole_face_in_view_with_room(jaw, ctx, size):
    """Every frame of the Jaw take (every 5th), the moving face and its markers stay inside the
    picture with room to spare, seen from the front."""
    rig, pos, H, _, mesh = jaw
    r = Renderer(rig, mesh=mesh, width=size[0], height=size[1], ctx=ctx)
    cam = r.camera
    assert cam.position[2] > cam.target[2] and cam.position[:2] == cam.target[:2]  # from the front
    worst = np.zeros(2)
    for f in range(0, len(pos), 5):
        face = deform(rig, pos[f])[~rig.static]
        xy = np.abs(_ndc(r, np.concatenate([face, pos[f]]), H[f]))
        worst = np.maximum(worst, xy.max(axis=0))
    assert worst.max() < 0.95  # nothing within 2.5 % of the border
    assert worst.max() > 0.5  # and the face is not lost in the middle either
    # the rest pose's face (forehead to chin) fills a good part of the height or the width
    rest = np.abs(_ndc(r, rig.vertices[~rig.static], np.eye(4)))
    assert rest.max(axis=0).max() > 0.45


def test_each_render_returns_its_own_writable_frame(jaw, head_renderers, ctx):
    rig, pos, H, *_ = jaw
    cpu, _ = head_renderers
    a = cpu.render(pos[0], head_transform=H[0])
    a_copy = a.copy()
    b = cpu.render(pos[441], head_transform=H[441])
    np.testing.assert_array_equal(a, a_copy)  # the read-back buffer is reused, frames are not
    assert a.flags.writeable and a.flags.c_contiguous and not np.shares_memory(a, b)
    assert (a != b).any()


@pytest.mark.parametrize("kw, match", [
    ({"fov": "30"}, r"fov must be a number in \[0.001, 180\)"),  # was kept as a string
    ({"fov": 1e-4}, r"fov must be a number in \[0.001, 180\) degrees, got 0.0001"),  # 1e-12 drew a garbled frame
    ({"position": (0, 0, 2e6)}, r"camera position must lie within 1e\+06 mm of the origin"),
    ({"target": (1e300, 1e300, 1e300)}, r"camera target must lie within 1e\+06 mm"),  # made the view matrix NaN
    ({"fov": None}, "fov must be a number"),  # was a raw TypeError
    ({"position": "abc"}, "position must be 3 finite numbers, got 'abc'"),  # was a raw ValueError
    ({"near": -1.0}, r"camera near \(mm\) must be a finite number > 0"),
    ({"near": 500.0, "far": 100.0}, "0 < near < far"),
])
def test_camera_fields_are_checked(kw, match):
    args = {"position": (0, 0, 500.0), "target": (0, 0, 0), **kw}
    with pytest.raises(RenderError, match=match):
        Camera(**args)
    ok = Camera(position=(0, 0, 500.0), target=(0, 0, 0), fov=np.float32(30), near=10, far=1000)
    assert isinstance(ok.fov, float) and ok.clip_range(np.zeros(3), 50.0) == (10.0, 1000.0)
    far = Camera(position=(0, 0, 1e6), target=(0, 0, 0), fov=1e-3)  # the bounds themselves are taken
    assert np.isfinite(far.view()).all()
