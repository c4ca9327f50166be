"""Rendering speed: mimika's Renderer vs pyrender and a raw moderngl draw, same mesh, camera, size.

    .venv/bin/python benchmarks/render.py [--frames 30] [--size 1280x720]
        [--pyrender-python .venv-pyrender/bin/python] [--no-pyrender] [--images DIR]

Scenes: the scanned head rigged by the real pipeline (``mimika.engine.retarget`` of the AnimFace
Jaw take, tests/render/scene.py) and the same head midpoint-subdivided twice (UVs carried, so
it stays textured; >= 100k triangles) rigged by the test fixture (six nearest markers). Each
frame is a different frame of the take with its head motion: Eq. 8, normals, draw, read back.
mimika rows: CPU and GPU skinning, 4x MSAA and none.

Peers, measured in the same run on the same GL (Mesa llvmpipe here):

- pyrender 0.1.45 offscreen (its own 4x MSAA, PBR shading, reads colour AND depth), in a
  subprocess with its own venv (it pins numpy<2, PyOpenGL 3.1.0 and pyglet, which must not go
  into the shared project venv). Set one up with
  ``.venv-pyrender`` (``make bench`` makes it: ``python3 -m venv .venv-pyrender && .venv-pyrender/bin/pip
  install pyrender==0.1.45 "numpy<2" PyOpenGL==3.1.0``).
  Two rows: the mesh uploaded once and only re-drawn ("static", less work than any mimika row),
  and a mesh re-made every frame from precomputed positions and normals ("deforming", how
  pyrender animates a mesh). Without that interpreter the rows say "skipped" and why.
- raw moderngl: one flat-coloured draw of the same triangles, positions re-uploaded each frame,
  no MSAA, no texture, no normals, no lighting, glReadPixels: the floor of any GL renderer here.

Prints a markdown table with fps and ratios (mimika / peer). Never asserts timings.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import moderngl
import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "render"))
sys.path.insert(0, str(ROOT / "benchmarks"))
from _common import machine_info, markdown_table  # noqa: E402
from scene import fixture_rig, head_mesh, jaw_scene  # noqa: E402

from mimika.engine import deform  # noqa: E402
from mimika.render import Renderer, VertexNormals, create_context, write_png  # noqa: E402

PEER = ROOT / "benchmarks" / "_pyrender_peer.py"
DEFAULT_PYRENDER = ROOT / ".venv-pyrender" / "bin" / "python"  # made by `make bench`

BASE_VS = """#version 330
uniform mat4 mvp; in vec3 in_pos; void main() { gl_Position = mvp * vec4(in_pos, 1.0); }"""
BASE_FS = """#version 330
out vec4 c; void main() { c = vec4(0.8, 0.7, 0.6, 1.0); }"""


def fps(fn, frames: int) -> float:
    fn(0)
    t = time.perf_counter()
    for i in range(frames):
        fn(i)
    return frames / (time.perf_counter() - t)


def frame_of(i: int, n: int) -> int:
    return (i * 37) % n  # spread over the take: a new pose every frame


def subdivided_head(times: int = 2) -> trimesh.Trimesh:
    """The scanned head midpoint-subdivided ``times`` times, per-corner UVs and texture carried.

    trimesh.remesh.subdivide splits face i into the faces 4i..4i+3 with the same corner pattern
    whatever the vertices, so subdividing the UV triangles (uv_faces) alongside keeps every
    corner's UV.
    """
    m = head_mesh()
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    uv, uvf = m.metadata["mimika_uv"]["uv"].astype(np.float64), m.metadata["mimika_uv"]["uv_faces"]
    for _ in range(times):
        v, f = trimesh.remesh.subdivide(v, f)
        uv3, uvf = trimesh.remesh.subdivide(np.c_[uv, np.zeros(len(uv))], uvf)
        uv = uv3[:, :2]
    out = trimesh.Trimesh(v, f, process=False)
    out.metadata["mimika_uv"] = {"uv": uv.astype(np.float32), "uv_faces": uvf.astype(np.int32)}
    out.metadata["mimika_texture"] = m.metadata["mimika_texture"]
    return out


def raw_moderngl(rig, pos, mvp, size, frames) -> float:
    ctx = create_context()
    prog = ctx.program(vertex_shader=BASE_VS, fragment_shader=BASE_FS)
    vbo = ctx.buffer(reserve=rig.n_vertices * 12)
    ibo = ctx.buffer(rig.faces.astype("i4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f", "in_pos")], ibo)
    fbo = ctx.simple_framebuffer(size)
    prog["mvp"].write(np.ascontiguousarray(mvp.T, dtype="f4").tobytes())
    ctx.enable(moderngl.DEPTH_TEST)

    def frame(i):
        vbo.write(deform(rig, pos[frame_of(i, len(pos))], dtype=np.float32).tobytes())
        fbo.use()
        fbo.clear(0.1, 0.1, 0.1, 1.0)
        vao.render()
        np.frombuffer(fbo.read(components=4), np.uint8)

    r = fps(frame, frames)
    ctx.release()
    return r


def pyrender_peer(python: Path | None, R: Renderer, rig, pos, H, frames: int, note: list[str],
                  image: Path | None = None) -> tuple:
    """(static fps, deforming fps) of pyrender in its own interpreter, or (None, None)."""
    if python is None:
        return None, None
    w, h = R.width, R.height
    cam = R.camera
    model = H[frame_of(0, len(pos))]
    near, far = cam.clip_range(model[:3, :3] @ R._center + model[:3, 3], R._radius * 1.5)
    rv, faces = R._rv_vertex, R._indices
    normals = VertexNormals(rig.faces, rig.n_vertices)
    ks = [frame_of(i, len(pos)) for i in range(8)]
    P = [apply(H[k], deform(rig, pos[k])) for k in ks]  # scene space, as mimika draws them
    tex = R.__dict__.get("_bench_texture")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.npz"
        np.savez(path, faces=faces.astype(np.uint32), uv=R._rv_uv.astype(np.float32),
                 frames=np.stack([p[rv] for p in P]).astype(np.float32),
                 normals=np.stack([normals(p)[rv] for p in P]).astype(np.float32),
                 pose=np.linalg.inv(cam.view()), yfov=np.radians(cam.fov), znear=near, zfar=far,
                 size=np.array([w, h]), light_dirs=np.array([l[0] for l in R._lights]) /
                 np.linalg.norm([l[0] for l in R._lights], axis=1, keepdims=True),
                 light_colors=np.array([l[1] for l in R._lights]), texture=tex)
        env = dict(os.environ, PYOPENGL_PLATFORM="egl")
        try:
            cmd = [str(python), str(PEER), str(path), str(frames)] + ([str(image)] if image else [])
            out = subprocess.run(cmd, capture_output=True, text=True,
                                 env=env, timeout=900)
        except (OSError, subprocess.TimeoutExpired) as exc:
            note.append(f"pyrender skipped: {exc}")
            return None, None
    if out.returncode != 0:
        note.append(f"pyrender failed (exit {out.returncode}): {out.stderr.strip().splitlines()[-1:]}")
        return None, None
    d = json.loads(out.stdout.strip().splitlines()[-1])
    note.append(f"pyrender {d['pyrender']} on {d['gl']}")
    return d["static_fps"], d["deforming_fps"]


def apply(T, P):
    return P @ T[:3, :3].T + T[:3, 3]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--pyrender-python", type=Path, default=None,
                    help=f"interpreter with pyrender installed (default {DEFAULT_PYRENDER} when it exists)")
    ap.add_argument("--no-pyrender", action="store_true")
    ap.add_argument("--images", type=Path, default=None,
                    help="folder for one frame per renderer and mesh (to check the peers draw the same face)")
    a = ap.parse_args()
    w, h = (int(x) for x in a.size.split("x"))
    notes: list[str] = []
    py = a.pyrender_python or (DEFAULT_PYRENDER if DEFAULT_PYRENDER.exists() else None)
    if a.no_pyrender:
        py = None
        notes.append("pyrender skipped (--no-pyrender)")
    elif py is None or not Path(py).exists():
        notes.append(f"pyrender skipped: no interpreter at {a.pyrender_python or DEFAULT_PYRENDER} "
                     "(make bench makes .venv-pyrender)")
        py = None
    rig, pos, H, _ = jaw_scene("Jaw")
    mesh = head_mesh()
    big = subdivided_head(2)
    big_rig = fixture_rig(big, dict(zip(rig.labels, rig.rest_markers)))
    tex = np.asarray(mesh.metadata["mimika_texture"].convert("RGB"))
    rows, gl = [], ""
    scenes = ((f"scanned head ({len(mesh.faces) / 1000:.1f}k tri)", rig, mesh),
              (f"subdivided head ({len(big.faces) / 1000:.0f}k tri)", big_rig, big))
    for name, r, m in scenes:
        res = {}
        for skin in ("cpu", "gpu"):
            for samples in (4, 0):
                R = Renderer(r, mesh=m, width=w, height=h, skinning=skin, samples=samples)
                gl = R.gl_renderer
                res[(skin, samples)] = fps(lambda i: R.render(pos[frame_of(i, len(pos))],
                                                              head_transform=H[frame_of(i, len(pos))]), a.frames)
                R.release()
        R = Renderer(r, mesh=m, width=w, height=h)
        R._bench_texture = tex
        cam = R.camera
        near, far = cam.clip_range(R._center, R._radius * 1.5)
        base = raw_moderngl(r, pos, cam.projection(w / h, near, far) @ cam.view(), (w, h), a.frames)
        img = None
        if a.images:
            a.images.mkdir(parents=True, exist_ok=True)
            img = a.images / f"pyrender.{len(r.vertices)}.png"
            k = frame_of(max(a.frames // 2, 5) % 8, len(pos))  # the peer's last frame
            write_png(a.images / f"mimika.{len(r.vertices)}.png", R.render(pos[k], head_transform=H[k]))
        static, deforming = pyrender_peer(py, R, r, pos, H, max(a.frames // 2, 5), notes, img)
        R.release()
        for (skin, samples), f in res.items():
            rows.append([name, f"mimika {skin} skinning, MSAA {samples or 'off'}", f, f / base,
                         f / static if static else "-", f / deforming if deforming else "-"])
        rows.append([name, "pyrender static (MSAA 4x, + depth)", static if static else "skipped", "", "", ""])
        rows.append([name, "pyrender deforming (MSAA 4x, + depth)", deforming if deforming else "skipped", "", "", ""])
        rows.append([name, "raw moderngl flat (peer floor)", base, "", "", ""])
    print(f"# Rendering, {a.frames} frames of the Jaw take at {w}x{h}, GL: {gl}")
    print(machine_info())
    print()
    print(markdown_table(["mesh", "renderer", "fps", "x raw moderngl", "x pyrender static", "x pyrender deforming"],
                         rows))
    for n in dict.fromkeys(notes):
        print(f"\n- {n}")


if __name__ == "__main__":
    main()
