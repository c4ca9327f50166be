"""Run by Blender's Python (bpy, the .venv-dcc venv): import a USD file, dump evaluated vertices.

    .venv-dcc/bin/python tests/dcc/blender_dump.py IN.usdc OUT.npz FPS

Writes ``OUT.npz`` with ``frames (F,) int64``, ``points (F, n, 3) float64`` (the evaluated mesh
in object-local coordinates: Blender's Y-up to Z-up rotation and metersPerUnit scale sit on
the objects above, not in these), ``rest (n, 3)`` (the mesh data's own coordinates), ``fps`` and
``info`` (a JSON string: object names, modifiers, vertex group count and names, shape keys and the
frames their values are keyed at, the armature's bone names, Blender version) and ``bone_heads``
(F, B, 3): each posed bone's head in armature space, per frame; and ``world`` (F, 4, 4): the mesh
object's world matrix per frame (the axis change and the metersPerUnit scale), so that
``points @ world[:3, :3].T + world[:3, 3]`` is the mesh in Blender's world (metres).
This file imports nothing from mimika (mimika needs numpy 2; bpy pins numpy < 2).
"""

import json
import sys

import bpy
import numpy as np


def main(src: str, out: str, fps: str) -> int:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    res = bpy.ops.wm.usd_import(filepath=src, import_skeletons=True)
    if "FINISHED" not in res:
        print(f"usd_import failed: {res}", file=sys.stderr)
        return 1
    scene = bpy.context.scene
    meshes = [o for o in scene.objects if o.type == "MESH"]
    if len(meshes) != 1:
        print(f"expected one mesh object, got {[o.name for o in meshes]}", file=sys.stderr)
        return 1
    obj = meshes[0]
    # The importer sets the scene range; the rate is ours to set (Blender stays at 24 fps).
    fps_file = scene.render.fps
    rate = float(fps)
    scene.render.fps = max(int(round(rate)), 1)
    scene.render.fps_base = scene.render.fps / rate
    first, last = scene.frame_start, scene.frame_end
    n = len(obj.data.vertices)
    rest = np.empty(n * 3)
    obj.data.vertices.foreach_get("co", rest)
    frames = np.arange(first, last + 1)
    pts = np.empty((len(frames), n, 3))
    arms = [o for o in scene.objects if o.type == "ARMATURE"]
    bones = [b.name for b in arms[0].pose.bones] if arms else []
    heads = np.zeros((len(frames), len(bones), 3))
    world = np.zeros((len(frames), 4, 4))
    depsgraph = bpy.context.evaluated_depsgraph_get()
    buf = np.empty(n * 3)
    for i, f in enumerate(frames):  # Blender evaluates one frame at a time
        scene.frame_set(int(f))
        ev = obj.evaluated_get(depsgraph)
        me = ev.to_mesh()
        if len(me.vertices) != n:
            print(f"evaluated mesh has {len(me.vertices)} vertices, data has {n}", file=sys.stderr)
            return 1
        me.vertices.foreach_get("co", buf)
        pts[i] = buf.reshape(n, 3)
        world[i] = np.array(ev.matrix_world)
        ev.to_mesh_clear()
        for j, b in enumerate(arms[0].pose.bones if arms else ()):
            heads[i, j] = tuple(b.head)  # armature space, posed
    keys = obj.data.shape_keys
    info = {
        "shape_keys": [k.name for k in keys.key_blocks] if keys else [],
        "shape_key_frames": _keyed_frames(keys),
        "blender": bpy.app.version_string,
        "objects": sorted(f"{o.type}:{o.name}" for o in scene.objects),
        "modifiers": [m.type for m in obj.modifiers],
        "vertex_groups": len(obj.vertex_groups),
        "fps_after_import": fps_file,
        "fps": scene.render.fps / scene.render.fps_base,
        "parent": obj.parent.name if obj.parent else None,
        "bones": bones,
        "vertex_group_names": [g.name for g in obj.vertex_groups],
        "cameras": [{"name": o.name, "lens_mm": o.data.lens, "sensor_width_mm": o.data.sensor_width,
                     "clip_start": o.data.clip_start, "clip_end": o.data.clip_end}
                    for o in scene.objects if o.type == "CAMERA"],
    }
    np.savez(out, frames=frames, points=pts, rest=rest.reshape(n, 3), bone_heads=heads, world=world,
             info=np.array(json.dumps(info)))
    return 0


def _keyed_frames(keys) -> dict:
    """Shape key name -> the frames its value is keyed at (Blender 5's layered actions)."""
    ad = keys.animation_data if keys else None
    out = {}
    if ad is None or ad.action is None:
        return out
    for layer in ad.action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                for fc in bag.fcurves:
                    if fc.data_path.startswith('key_blocks["') and fc.data_path.endswith('"].value'):
                        out[fc.data_path[len('key_blocks["'):-len('"].value')]] = [k.co[0] for k in fc.keyframe_points]
    return out


if __name__ == "__main__":
    argv = sys.argv[1:]
    if len(argv) != 3:
        print("usage: blender_dump.py IN.usd OUT.npz FPS", file=sys.stderr)
        sys.exit(2)
    sys.exit(main(*argv))
