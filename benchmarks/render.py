"""Rendering speed: mimika's Renderer vs a raw moderngl baseline, same mesh, camera, size.

    .venv/bin/python benchmarks/render.py [--frames 30] [--size 1280x720]

Peer: pyrender is not installed in the project venv, and installing it (it pins PyOpenGL 3.1.0
and pyglet < 2) would change a venv that several engineers share, so the peer is a raw moderngl
offscreen renderer measured in the same run: one flat-shaded VBO draw per frame with the
positions re-uploaded, no MSAA, no texture, no normals, glReadPixels. It is the floor any
moderngl/pyrender-style renderer pays. Rows: the scanned head (8,844 vertices, 17,684 triangles)
and a ~70k-triangle mesh (the head midpoint-subdivided once; not quite the 100k asked for), rigged
by the same fixture), each with CPU and GPU skinning, with and without 4x MSAA.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import moderngl
import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "render"))
from scene import fixture_rig, head_mesh, jaw_scene  # noqa: E402

from mimika.engine import deform  # noqa: E402
from mimika.render import Renderer, create_context  # noqa: E402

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


def baseline(rig, pos, cam_mvp, size, frames) -> float:
    ctx = create_context()
    prog = ctx.program(vertex_shader=BASE_VS, fragment_shader=BASE_FS)
    vbo = ctx.buffer(reserve=rig.n_vertices * 12)
    ibo = ctx.buffer(rig.faces.astype("i4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f", "in_pos")], ibo)
    fbo = ctx.simple_framebuffer(size)
    prog["mvp"].write(np.ascontiguousarray(cam_mvp.T, dtype="f4").tobytes())
    ctx.enable(moderngl.DEPTH_TEST)

    def frame(i):
        vbo.write(deform(rig, pos[i * 7 % len(pos)], dtype=np.float32).tobytes())
        fbo.use()
        fbo.clear(0.1, 0.1, 0.1, 1.0)
        vao.render()
        np.frombuffer(fbo.read(components=4), np.uint8)

    r = fps(frame, frames)
    ctx.release()
    return r


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", default="1280x720")
    a = ap.parse_args()
    w, h = (int(x) for x in a.size.split("x"))
    rig, pos, H, _ = jaw_scene("Jaw")
    mesh = head_mesh()
    big_v, big_f = trimesh.remesh.subdivide(mesh.vertices, mesh.faces)
    big_v, big_f = trimesh.remesh.subdivide(big_v, big_f) if len(big_f) < 50_000 else (big_v, big_f)
    big = trimesh.Trimesh(big_v, big_f, process=False)
    big_rig = fixture_rig(big, dict(zip(rig.labels, rig.rest_markers)))
    print(f"# {a.frames} frames of the Jaw take at {w}x{h}; GL: ", end="")
    rows = []
    for name, r, m in (("scanned head", rig, mesh), (f"subdivided head ({len(big_f) // 1000}k tri)", big_rig, None)):
        for skin in ("cpu", "gpu"):
            for samples in (4, 0):
                R = Renderer(r, mesh=m, width=w, height=h, skinning=skin, samples=samples)
                f = fps(lambda i: R.render(pos[i * 7 % len(pos)], head_transform=H[i * 7 % len(pos)]), a.frames)
                cam = R.camera
                near, far = cam.clip_range(R._center, R._radius * 1.5)
                mvp = cam.projection(w / h, near, far) @ cam.view()
                gl = R.gl_renderer
                R.release()
                rows.append((name, skin, samples, f, mvp))
        base = baseline(r, pos, rows[-1][4], (w, h), a.frames)
        rows.append((name, "baseline", 0, base, None))
    print(gl)
    print(f"{'mesh':<28} {'renderer':<22} {'fps':>8} {'vs baseline':>12}")
    for name in dict.fromkeys(r[0] for r in rows):
        base = [r[3] for r in rows if r[0] == name and r[1] == "baseline"][0]
        for n, skin, s, f, _ in rows:
            if n != name:
                continue
            label = "raw moderngl (peer)" if skin == "baseline" else f"mimika {skin} MSAA {s}x"
            print(f"{n:<28} {label:<22} {f:8.1f} {f / base:11.2f}x")


if __name__ == "__main__":
    main()
