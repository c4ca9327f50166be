"""Anti-aliased edges, the 8-bit resolve and alpha: real GL (llvmpipe), the scanned head, the Jaw take.

- MSAA resolves in linear light, and edge attributes are interpolated at the centroid of the
  covered samples, so no edge pixel gets a colour outside what its samples hold;
- the 8-bit frame is the sRGB encoding of the float frame (one draw: ``render_both``; or the
  8-bit pass, which clips each sample to 1 before averaging, so the two agree to one step where
  nothing is brighter than 1);
- a transparent background gives premultiplied float colour (OpenEXR's convention) and
  straight-alpha 8-bit colour (PNG's);
- overlays are drawn into the colour alone: depth and normals describe the face.
"""

from __future__ import annotations

import numpy as np
import pytest

from mimika.render import Renderer, linear_to_srgb
from mimika.render.renderer import DEFAULT_LIGHTS

FRAME = 441  # the jaw at its widest: most silhouette against the background
#: The default lights at half radiance: no sample is brighter than 1 (the specular key peaks at
#: 1.4 with the default lights), so clipping plays no part.
DIM = tuple((d, tuple(0.5 * x for x in c)) for d, c in DEFAULT_LIGHTS)


def _enc(rgb) -> np.ndarray:
    return np.round(linear_to_srgb(rgb).astype(np.float64) * 255).astype(int)


def test_msaa_edges_never_extrapolate_a_colour(jaw, ctx):
    """At the pixel centre outside a silhouette triangle, interpolated lighting and UVs are
    extrapolated unless they are taken at the centroid of the covered samples (before: linear
    colour down to -0.39 here, and to -2.3 at 480x480 with the default lights)."""
    rig, pos, H, _, mesh = jaw
    r = Renderer(rig, mesh=mesh, width=240, height=240, lights=DIM, ctx=ctx)
    rgba = r.render_float(pos[FRAME], head_transform=H[FRAME])["RGBA"]
    assert rgba.min() >= 0.0
    # the brightest surface colour with these lights is under 0.75; an extrapolated one is not
    assert rgba[..., :3].max() < 0.75


@pytest.mark.parametrize("overlays", [(), ("markers", "triangles")])
def test_the_8bit_frame_is_the_srgb_encoding_of_the_float_frame_with_msaa(jaw, ctx, overlays):
    rig, pos, H, _, mesh = jaw
    r = Renderer(rig, mesh=mesh, width=240, height=240, lights=DIM, overlays=overlays, ctx=ctx)
    assert r.samples == 4
    both, f = r.render_both(pos[FRAME], head_transform=H[FRAME])
    want = _enc(f["RGBA"][..., :3])
    assert np.abs(both[..., :3].astype(int) - want).max() <= 1
    # the 8-bit pass is a draw of its own, with 8-bit samples: one step at most, edges included
    # (before: GL's resolve of an RGBA8 target averaged encoded samples, up to 97 steps off here)
    png = r.render(pos[FRAME], head_transform=H[FRAME])
    d = np.abs(png[..., :3].astype(int) - want).max(-1)
    assert d.max() <= 1
    edges = np.abs(np.diff(want.mean(-1), axis=0)).max() > 0  # there are silhouettes to test
    assert edges and (png[..., 3] == 255).all()


def test_highlights_brighter_than_1_are_clipped_per_sample_in_the_8bit_pass(jaw, ctx):
    """With the default lights the specular key exceeds 1; the float frame keeps that, and the
    8-bit pass clips each sample before averaging, so only such edge pixels differ by more
    than a step from the encoding of the float frame."""
    rig, pos, H, _, mesh = jaw
    r = Renderer(rig, mesh=mesh, width=240, height=240, ctx=ctx)
    png, f = r.render(pos[FRAME], head_transform=H[FRAME]), r.render_float(pos[FRAME], head_transform=H[FRAME])
    assert f["RGBA"][..., :3].max() > 1.0
    d = np.abs(png[..., :3].astype(int) - _enc(f["RGBA"][..., :3])).max(-1)
    assert (d > 1).mean() < 0.005


def test_a_transparent_background_is_premultiplied_in_float_and_straight_in_8bit(jaw, ctx):
    rig, pos, H, _, mesh = jaw
    r = Renderer(rig, mesh=mesh, width=160, height=160, lights=DIM, background=(0.3, 0.6, 0.9, 0.0), ctx=ctx)
    png, f = r.render_both(pos[FRAME], head_transform=H[FRAME])
    rgba = f["RGBA"]
    a = rgba[..., 3]
    empty, edge, full = a == 0, (a > 0) & (a < 1), a == 1
    assert empty.mean() > 0.2 and full.mean() > 0.2 and edge.sum() > 50
    # float: premultiplied, so the background's colour is gone where nothing covers it, and an
    # edge pixel's colour is no more than its coverage times the brightest surface colour
    assert (rgba[empty][:, :3] == 0).all()
    assert (rgba[edge][:, :3] <= a[edge, None] * rgba[full][:, :3].max() + 1e-6).all()
    # 8-bit: straight alpha, colour 0 where alpha is 0, and an edge pixel's colour is the
    # surface's own (unpremultiplied), not a mix with the background's blue
    np.testing.assert_array_equal(png[..., 3], np.round(a * 255).astype(np.uint8))
    assert (png[empty][:, :3] == 0).all()
    straight = _enc(rgba[edge][:, :3] / a[edge, None])
    assert np.abs(png[edge][:, :3].astype(int) - straight).max() <= 2
    # the 8-bit pass (a draw of its own) agrees
    own = r.render(pos[FRAME], head_transform=H[FRAME])
    np.testing.assert_array_equal(own[..., 3] == 0, empty)
    assert (own[empty][:, :3] == 0).all()


def test_overlays_leave_depth_and_normals_alone(jaw, ctx):
    rig, pos, H, _, mesh = jaw
    plain = Renderer(rig, mesh=mesh, width=128, height=128, ctx=ctx).render_float(pos[FRAME], head_transform=H[FRAME])
    over = Renderer(rig, mesh=mesh, width=128, height=128, overlays=("markers", "triangles"),
                    ctx=ctx).render_float(pos[FRAME], head_transform=H[FRAME])
    assert (np.abs(over["RGBA"] - plain["RGBA"]).max(-1) > 0.05).mean() > 0.01  # the overlays are drawn
    np.testing.assert_array_equal(over["Z"], plain["Z"])
    np.testing.assert_array_equal(over["N"], plain["N"])


def test_without_msaa_the_stored_samples_are_the_frame(jaw, ctx):
    """With one opaque sample per pixel, render() reads the 8-bit pass's target as it is; the
    resolve pass (decode, unpremultiply, encode) would give the same bytes."""
    rig, pos, H, _, mesh = jaw
    r = Renderer(rig, mesh=mesh, width=120, height=90, samples=0, ctx=ctx)
    direct = r.render(pos[FRAME], head_transform=H[FRAME])
    with r.ctx:
        resolved = r._read(r._resolve_8bit(r._draw(pos[FRAME], H[FRAME], floating=False)), 4, "f1")
    np.testing.assert_array_equal(direct, resolved)


@pytest.mark.parametrize("samples", [2, 4])
def test_the_resolve_averages_every_sample_the_driver_gave(jaw, ctx, samples):
    """llvmpipe gives 4 samples when 2 are asked; a resolve that averaged the 2 asked for gave
    PNG alpha in halves while the EXR's was in quarters (and colours 197 steps off)."""
    rig, pos, H, _, mesh = jaw
    r = Renderer(rig, mesh=mesh, width=160, height=160, samples=samples, lights=DIM,
                 background=(0.3, 0.6, 0.9, 0.0), ctx=ctx)
    png = r.render(pos[FRAME], head_transform=H[FRAME])
    both, f = r.render_both(pos[FRAME], head_transform=H[FRAME])
    np.testing.assert_array_equal(png[..., 3], np.round(f["RGBA"][..., 3] * 255).astype(np.uint8))
    assert np.abs(png.astype(int) - both).max() <= 2


@pytest.mark.parametrize("background", [(0.8, 0.2, 0.1, 0.004), (0.8, 0.2, 0.1, 0.5), (1.0, 1.0, 1.0, 0.1), (0.16, 0.16, 0.18, 1.0)])
@pytest.mark.parametrize("samples", [0, 4])
def test_a_background_of_any_alpha_is_written_as_given(jaw, ctx, background, samples):
    """Stored premultiplied in 8 bits, a faint background came back unpremultiplied with its
    rounding divided by the alpha: (0.8, 0.2, 0.1, 1/255) gave (209, 0, 0)."""
    rig, pos, H, _, mesh = jaw
    png = Renderer(rig, mesh=mesh, width=32, height=32, samples=samples, background=background, ctx=ctx).render(pos[0], head_transform=H[0])
    np.testing.assert_array_equal(png[0, 0], np.round(np.array(background) * 255).astype(np.uint8))
