"""Run by Blender's Python (``.venv-dcc``): run a mimika import script (``--blender-script``) as
``blender --python`` does (``file``) or as the Text Editor does (``text``), go to a frame, and dump
the evaluated skinned mesh, its rest vertices and the scene's rate and range.

    python blender_script_run.py SCRIPT OUT.npz FRAME file|text
"""
import json, runpy, sys
import numpy as np
import bpy
if sys.argv[4] == "file":  # blender --python SCRIPT
    runpy.run_path(sys.argv[1])
else:  # Blender's Text Editor: the script as a text block, run under the block's name
    text = bpy.data.texts.load(sys.argv[1])
    exec(compile(text.as_string(), "/" + text.name, "exec"), {"__file__": "/" + text.name, "__name__": "__main__"})
scene = bpy.context.scene
obj = next(o for o in scene.objects if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers))
scene.frame_set(int(sys.argv[3]))
ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
me = ev.to_mesh()
pts = np.empty(len(me.vertices) * 3)
me.vertices.foreach_get("co", pts)
rest = np.empty(len(obj.data.vertices) * 3)
obj.data.vertices.foreach_get("co", rest)
info = {"fps": scene.render.fps, "fps_base": scene.render.fps_base, "range": [scene.frame_start, scene.frame_end]}
np.savez(sys.argv[2], points=pts.reshape(-1, 3), rest=rest.reshape(-1, 3), info=np.array(json.dumps(info)))
