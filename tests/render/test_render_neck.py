"""Rendering a rig with a neck blend (mimika.engine.neck): the picture is the posed mesh's (the
head and face by Eq. 8 and the head transform, the body upright), on the CPU and GPU skinning
paths; without the blend the shoulders turn with the head."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose, assert_array_equal

from mimika.engine import add_neck, deform, pose
from mimika.io.weightmap import BODY_TEAL, STATIC_GREY, dominant_colors, weight_heat_colors
from mimika.render.overlays import BODY_COLOR, STATIC_COLOR, weight_map_colors
from mimika.render.renderer import Renderer

FRAME = 431  # the Jaw take's largest head turn (4.5 degrees)
W, H_PX = 120, 180


@pytest.fixture(scope="module")
def neck_scene(jaw):
    rig, pos, H, _, _ = jaw
    return add_neck(rig, -30.0, -75.0), rig, pos[FRAME], H[FRAME]


def _covered(d: dict) -> np.ndarray:
    return np.isfinite(d["Z"]) & (np.abs(d["Z"]) < 1e30)


def _posed_render(rig, pos, T, ctx, camera=None):
    """The posed mesh drawn as a plain mesh (no rig, no head transform), and its camera (by
    default the whole bust in view)."""
    P = pose(rig, deform(rig, pos), T)
    plain = Renderer(trimesh.Trimesh(P, rig.faces, process=False), width=W, height=H_PX, texture=None, camera=camera, ctx=ctx)
    try:
        return plain.render_float(), plain.camera
    finally:
        plain.release()


@pytest.mark.parametrize("skinning", ["cpu", "gpu"])
def test_a_neck_rig_renders_its_posed_mesh(neck_scene, ctx, skinning):
    neck, _, pos, T = neck_scene
    want, cam = _posed_render(neck, pos, T, ctx)
    r = Renderer(neck, width=W, height=H_PX, texture=None, camera=cam, skinning=skinning, ctx=ctx)
    try:
        got = r.render_float(pos, head_transform=T)
    finally:
        r.release()
    cov = _covered(want)
    assert (cov != _covered(got)).mean() <= 0.002  # an edge sample may flip, no more
    both = cov & _covered(got)
    assert_allclose(got["Z"][both], want["Z"][both], rtol=0, atol=0.05)  # mm, float32 on two paths
    dn = np.linalg.norm(got["N"][both] - want["N"][both], axis=-1)
    assert np.percentile(dn, 99) < 0.06  # blended normals (LBS) against the posed mesh's own


def test_without_the_blend_the_shoulders_turn_with_the_head(neck_scene, ctx):
    """The same frame from a rig without the blend differs from the posed neck rig at the bust,
    and equals the whole mesh moved by the head transform."""
    neck, rig, pos, T = neck_scene
    want, cam = _posed_render(neck, pos, T, ctx)
    r = Renderer(rig, width=W, height=H_PX, texture=None, camera=cam, ctx=ctx)
    try:
        old = r.render_float(pos, head_transform=T)
    finally:
        r.release()
    assert (_covered(old) != _covered(want)).mean() > 0.002
    head_only, _ = _posed_render(rig, pos, T, ctx, camera=cam)
    assert (_covered(old) != _covered(head_only)).mean() <= 0.002


def test_weight_views_show_the_body(neck_scene, ctx):
    """The GLB weight views and the renderer's weight map colour a static vertex from grey toward
    teal with its body weight; a rig without the blend keeps every static vertex grey."""
    neck, rig, pos, T = neck_scene
    b = neck.body_weight
    body, band = b == 1, (b > 0) & (b < 1)
    for colors in (dominant_colors, lambda r: weight_heat_colors(r, "Chin")):
        col = colors(neck)
        assert_array_equal(col[body], np.broadcast_to(BODY_TEAL, (int(body.sum()), 4)))
        assert_array_equal(colors(rig)[rig.static], np.broadcast_to(STATIC_GREY, (int(rig.static.sum()), 4)))
        mid = np.round((1 - b[band, None].astype(np.float64)) * STATIC_GREY + b[band, None] * BODY_TEAL)
        assert_array_equal(col[band], mid.astype(np.uint8))
        assert_array_equal(col[~neck.static], colors(rig)[~rig.static])  # the face as before
    lin = weight_map_colors(neck.influences, neck.weights, neck.static, neck.body_weight)
    assert_allclose(lin[body], np.broadcast_to(BODY_COLOR, (int(body.sum()), 3)), rtol=0, atol=1e-6)
    assert_allclose(lin[~body & neck.static & (b == 0)], np.broadcast_to(STATIC_COLOR, lin[~body & neck.static & (b == 0)].shape), atol=1e-6)
    _, cam = _posed_render(neck, pos, T, ctx)
    pics = []
    for r_ in (neck, rig):
        r = Renderer(r_, width=W, height=H_PX, texture=None, camera=cam, weight_map=True, ctx=ctx)
        try:
            pics.append(r.render())
        finally:
            r.release()
    bust = slice(int(0.62 * H_PX), int(0.72 * H_PX))  # rows through the shoulders, below the band
    teal = [((p[bust, :, 1].astype(int) - p[bust, :, 0] > 30) & (p[bust, :, 2].astype(int) - p[bust, :, 0] > 30)).mean()
            for p in pics]
    assert teal[0] > 0.2 and teal[1] < 0.01, teal
