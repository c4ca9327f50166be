"""Blender (bpy 5.0.1) imports mimika's blend-shape USD (mimika.io.usd_shapes) as shape keys
animated by the solved curves, and plays it back as ``shape_points`` then the head motion.

The scene is tests/io/shapes_scene.py: six ICT expressions solved from a synthetic take, three
frames unsolved (no weight sample), random rigid head motion. Points are compared object-local
(the importer's Y-up to Z-up rotation and metersPerUnit scale sit on the objects above the mesh),
so in the file's units, mm.
"""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from mimika.engine import build_rig
from mimika.engine.deform import apply_transforms
from mimika.engine.jaw import fit_jaw
from mimika.engine.solve import shape_points
from mimika.io.blender import write_blender_script
from mimika.io.usd_shapes import usd_weights, write_blendshapes

from shapes_scene import BLIND, blendshape_case, ict_face, ict_markers

TOL_MM = 1e-3  # measured: 4e-5 mm on every frame


def test_blender_plays_the_blend_shapes_and_the_head(tmp_path, blender):
    shapes, faces, curves, H = blendshape_case()
    rep = write_blendshapes(tmp_path / "shapes.usdc", shapes, faces, curves, head_transforms=H)
    frames, P, rest, info = blender(rep.path, rep.rate)
    # one shape key per shape, by its USD name (the one that moves nothing too: it is written
    # with a zero offset, as Blender drops a blend shape without offsets), after Blender's Basis
    assert info["shape_keys"] == ["Basis", *rep.shape_names]
    assert "ARMATURE" in info["modifiers"]
    ok = ~np.isnan(curves.weights[:, 0])
    for name in rep.shape_names:  # keyed at the solved frames only
        assert_array_equal(info["shape_key_frames"][name], curves.frames[ok])
    assert_array_equal(frames, curves.frames)  # the scene range is the file's time codes
    assert_allclose(rest, shapes.neutral, rtol=0, atol=TOL_MM)  # USD's vertex order is kept
    ref = apply_transforms(shape_points(shapes, curves.weights[ok]), H[ok])
    assert_allclose(P[ok], ref, rtol=0, atol=TOL_MM)
    # an unsolved frame: Blender's f-curves interpolate linearly between the solved neighbours
    # and hold before the first, as USD does (usd_weights)
    Wu = usd_weights(curves.weights, curves.frames.astype(float))
    blind = list(BLIND)
    assert_allclose(P[blind], apply_transforms(shape_points(shapes, Wu[blind]), H[blind]), rtol=0, atol=TOL_MM)


def test_blender_plays_the_blend_shapes_beside_a_jaw_bone(tmp_path, blender):
    """write_blendshapes(jaw=): Blender's armature gets a bone ``jaw`` with no vertex group, and
    the shape keys and the head play as without it."""
    shapes, faces, curves, H = blendshape_case()
    mesh, _, _ = ict_face()
    markers, ids, layout = ict_markers()
    rig = build_rig(mesh, markers, layout)
    P = shape_points(shapes, np.nan_to_num(curves.weights))[:, ids]
    jaw = fit_jaw(rig, P, ("JawR2", "JawR1", "Chin", "JawL1", "JawL2"))
    rep = write_blendshapes(tmp_path / "jaw.usdc", shapes, faces, curves, head_transforms=H, jaw=jaw)
    _, P_b, _, info = blender(rep.path, rep.rate)
    assert "jaw" in info["bones"] and "jaw" not in info["vertex_group_names"]
    assert info["shape_keys"] == ["Basis", *rep.shape_names]
    ok = ~np.isnan(curves.weights[:, 0])
    assert_allclose(P_b[ok], apply_transforms(shape_points(shapes, curves.weights[ok]), H[ok]), rtol=0, atol=TOL_MM)


def test_the_blender_script_imports_the_blend_shapes_at_their_rate(tmp_path, run_import_script):
    """solve --blender-script and a job's [output.shapes_usd] blender_script: Blender runs the
    script (moved with its USD to another folder), the scene plays at the curves' rate over the
    file's frames, and the mesh at a solved frame is the shapes mixed by the curves, then the head."""
    shapes, faces, curves, H = blendshape_case()
    curves = dataclasses.replace(curves, rate=59.94)
    made = tmp_path / "made"
    rep = write_blendshapes(made / "shapes.usdc", shapes, faces, curves, head_transforms=H)
    write_blender_script(made / "shapes_blender.py", rep.path, rate=rep.rate, start=rep.start_frame, end=rep.end_frame)
    moved = tmp_path / "shot"
    shutil.copytree(made, moved)
    shutil.rmtree(made)  # the absolute path is gone: the relative one must be used
    row = next(i for i in range(len(curves.frames)) if i not in BLIND and i > 2)
    P, rest, info = run_import_script(moved / "shapes_blender.py", tmp_path / "dump.npz", curves.frames[row])
    assert info["fps"] / info["fps_base"] == pytest.approx(59.94)
    assert info["range"] == [int(curves.frames[0]), int(curves.frames[-1])]
    assert_allclose(rest, shapes.neutral, rtol=0, atol=TOL_MM)
    want = apply_transforms(shape_points(shapes, curves.weights[row : row + 1]), H[row : row + 1])[0]
    assert_allclose(P, want, rtol=0, atol=TOL_MM)
