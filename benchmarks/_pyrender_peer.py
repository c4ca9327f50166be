"""pyrender timing worker for benchmarks/render.py: runs under pyrender's OWN interpreter.

    PYOPENGL_PLATFORM=egl .venv-pyrender/bin/python benchmarks/_pyrender_peer.py SCENE.npz FRAMES

It imports neither mimika nor anything beyond numpy, Pillow and pyrender (its venv pins
numpy<2 and PyOpenGL 3.1.0, which the project venv must not get). SCENE.npz holds the render
vertices the way mimika draws them (one vertex per (position, uv) corner): ``faces`` (f, 3),
``uv`` (k, 2), ``frames`` (q, k, 3) deformed positions and ``normals`` (q, k, 3), ``pose`` (4, 4)
camera-to-world, ``yfov`` (rad), ``znear``, ``zfar``, ``size`` (w, h), ``light_dirs`` (3, 3) unit
directions towards the lights (world = view space here), ``light_colors`` (3, 3) and ``texture``
(H, W, 3) uint8 (empty for clay). It prints one JSON line: fps with a static mesh (render only)
and with a mesh re-made each frame from the next positions and normals (how pyrender animates).
pyrender's OffscreenRenderer always draws with 4x MSAA and reads back colour and depth.
"""

from __future__ import annotations

import json
import os
import sys
import time

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np  # noqa: E402
import pyrender  # noqa: E402
from PIL import Image  # noqa: E402


def main() -> None:
    d = np.load(sys.argv[1], allow_pickle=False)
    n_frames = int(sys.argv[2])
    w, h = (int(x) for x in d["size"])
    tex = d["texture"]
    if tex.size:
        mat = pyrender.MetallicRoughnessMaterial(
            baseColorTexture=pyrender.Texture(source=Image.fromarray(tex), source_channels="RGB"),
            metallicFactor=0.0, roughnessFactor=0.7, doubleSided=True)
    else:
        mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=(0.5, 0.45, 0.4, 1.0), metallicFactor=0.0,
                                                 roughnessFactor=0.7, doubleSided=True)
    faces, uv, frames, normals = d["faces"], d["uv"], d["frames"], d["normals"]

    def mesh(i: int) -> pyrender.Mesh:
        k = i % len(frames)
        return pyrender.Mesh([pyrender.Primitive(positions=frames[k], normals=normals[k], texcoord_0=uv,
                                                 indices=faces, material=mat)])

    scene = pyrender.Scene(bg_color=(0.16, 0.16, 0.18, 1.0), ambient_light=(0.05, 0.05, 0.055))
    cam = pyrender.PerspectiveCamera(yfov=float(d["yfov"]), aspectRatio=w / h, znear=float(d["znear"]),
                                     zfar=float(d["zfar"]))
    scene.add(cam, pose=d["pose"])
    for l, col in zip(d["light_dirs"], d["light_colors"]):
        z = np.asarray(l, float)  # the light shines along its node's -Z: put +Z towards the light
        x = np.cross([0.0, 1.0, 0.0], z)
        x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-9 else np.array([1.0, 0.0, 0.0])
        pose = np.eye(4)
        pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
        scene.add(pyrender.DirectionalLight(color=col / col.max(), intensity=float(col.max()) * 3.0), pose=pose)
    node = scene.add(mesh(0))
    r = pyrender.OffscreenRenderer(w, h)
    from OpenGL.GL import GL_RENDERER, glGetString  # after the context exists

    gl = glGetString(GL_RENDERER).decode()
    color, _ = r.render(scene)  # warm-up: shaders, uploads
    t = time.perf_counter()
    for _ in range(n_frames):
        color, depth = r.render(scene)
    static = n_frames / (time.perf_counter() - t)
    t = time.perf_counter()
    for i in range(n_frames):
        scene.remove_node(node)
        node = scene.add(mesh(i + 1))
        color, depth = r.render(scene)
    deforming = n_frames / (time.perf_counter() - t)
    if len(sys.argv) > 3:
        Image.fromarray(color).save(sys.argv[3])
    r.delete()
    print(json.dumps({"static_fps": static, "deforming_fps": deforming, "pyrender": pyrender.__version__, "gl": gl}))


if __name__ == "__main__":
    main()
