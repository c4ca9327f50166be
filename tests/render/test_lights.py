"""The render lights: the lights file (TOML, JSON) and what the Renderer does with the lights it
is given, on real GL (llvmpipe) with the Jaw rig.

- a lights file sets what it names, keeps the defaults for the rest, and says what is wrong with
  it in one line (the key, what was expected, what came);
- the picture is linear in each light's radiance: doubling the key adds the key's share again,
  on the side of the face the key lights and nowhere it does not reach;
- a direction is only a direction: its length does not change a pixel.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mimika.errors import RenderError
from mimika.render import Renderer
from mimika.render.lights import DEFAULT_LIGHTS, MAX_RADIANCE, check_lights, lights_record, read_lights, scale_lights

KEY = ((-0.5, 0.6, 1.0), (1.0, 0.95, 0.9))


def _with(lights, i, direction=None, radiance=None):
    """``lights`` with light ``i``'s direction and/or radiance replaced."""
    out = [list(p) for p in lights]
    if direction is not None:
        out[i][0] = tuple(direction)
    if radiance is not None:
        out[i][1] = tuple(radiance)
    return tuple(tuple(p) for p in out)


# ----------------------------------------------------------------------------- the lights file
def test_a_lights_file_sets_what_it_names_and_keeps_the_defaults(tmp_path):
    toml = tmp_path / "studio.toml"
    toml.write_text("[key]\ndirection = [-0.5, 0.6, 1]\nradiance = [1.0, 0.95, 0.9]\n[rim]\nradiance = [0, 0, 0]\n")
    want = ((KEY[0], KEY[1]), DEFAULT_LIGHTS[1], (DEFAULT_LIGHTS[2][0], (0.0, 0.0, 0.0)))
    assert read_lights(toml) == want
    js = tmp_path / "studio.json"
    js.write_text(json.dumps({"key": {"direction": [-0.5, 0.6, 1], "radiance": [1.0, 0.95, 0.9]},
                              "rim": {"radiance": [0, 0, 0]}}))
    assert read_lights(js) == want
    empty = tmp_path / "none.toml"
    empty.write_text("# nothing set: the defaults\n[fill]\n")
    assert read_lights(empty) == DEFAULT_LIGHTS
    rec = lights_record(want)
    assert list(rec) == ["key", "fill", "rim"]
    assert_allclose(rec["key"]["direction"], KEY[0]) and assert_allclose(rec["rim"]["radiance"], 0.0)


@pytest.mark.parametrize(
    ("name", "text", "needle"),
    [
        ("a.toml", "[spot]\n[back]\n[key]\n", "a.toml: spot, back: unknown keys (expected key, fill, rim)"),
        ("a.toml", "[key]\ncolour = [1, 1, 1]\n", "a.toml: key.colour: unknown key (expected direction, radiance)"),
        ("a.toml", "key = 3\n", "a.toml: key: expected a table with direction and/or radiance, got an integer 3"),
        ("a.toml", "[key]\ndirection = [0, 0, 0]\n",
         "a.toml: key.direction: expected 3 finite numbers, not all zero (towards the light, view space), got [0, 0, 0]"),
        ("a.toml", "[fill]\ndirection = [1, 2]\n", "a.toml: fill.direction: expected 3 finite numbers"),
        ("a.toml", "[fill]\ndirection = [1, 'up', 2]\n", "a.toml: fill.direction: expected 3 finite numbers"),
        ("a.toml", "[rim]\nradiance = [1, -0.1, 1]\n",
         "a.toml: rim.radiance: expected 3 finite numbers >= 0 (linear), got [1, -0.1, 1]"),
        ("a.toml", "[rim]\nradiance = [1, true, 1]\n", "a.toml: rim.radiance: expected 3 finite numbers >= 0"),
        ("a.toml", "[rim]\nradiance = [1, inf, 1]\n", "a.toml: rim.radiance: expected 3 finite numbers >= 0"),
        ("a.toml", f"[key]\nradiance = [1, {10**400}, 1]\n", "a.toml: key.radiance: expected 3 finite numbers >= 0"),
        ("a.json", '{"key": {"radiance": [NaN, 1, 1]}}', "a.json: key.radiance: expected 3 finite numbers >= 0"),
        # float32 in the shader: 1e300 became inf there and drew NaN (black) pixels
        ("a.toml", "[key]\nradiance = [1e300, 1, 1]\n", "a.toml: key.radiance: expected a radiance of at most 1e+06 "
         "(linear; the default key's is 1.55), got [1e+300, 1, 1]"),
        ("a.json", "[1, 2, 3]", "a.json: expected a table of key, fill, rim lights, got an array [1, 2, 3]"),
        ("a.json", "{key: 1}", "a.json: expected a JSON lights file, got invalid JSON (Expecting property name"),
        ("a.toml", "[key\n", "a.toml: expected a TOML lights file, got invalid TOML ("),
        ("a.yaml", "key: {}\n", "a.yaml: expected a lights file ending in .toml or .json, got '.yaml'"),
    ],
)
def test_a_bad_lights_file_is_one_line_naming_the_key(tmp_path, name, text, needle):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(RenderError) as e:
        read_lights(p)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg, msg


def test_undecodable_bytes_and_missing_files(tmp_path):
    p = tmp_path / "a.toml"
    p.write_bytes(b"[key]\nradiance = [\xff]\n")
    with pytest.raises(RenderError, match="expected a UTF-8 TOML lights file, got undecodable bytes"):
        read_lights(p)
    with pytest.raises(FileNotFoundError):  # the operating system's error, as the io readers give it
        read_lights(tmp_path / "none.toml")


@pytest.mark.parametrize(
    ("lights", "needle"),
    [
        (_with(DEFAULT_LIGHTS, 0, direction=(0, 0, 0)), "the key direction must be 3 finite numbers, not all zero"),
        (_with(DEFAULT_LIGHTS, 1, direction=(np.nan, 0, 1)), "the fill direction must be 3 finite numbers"),
        (_with(DEFAULT_LIGHTS, 2, radiance=(1, -1, 1)), "the rim radiance must be 3 finite numbers >= 0"),
        (_with(DEFAULT_LIGHTS, 0, radiance=(1, np.inf, 1)), "the key radiance must be 3 finite numbers >= 0"),
        ((("1", "0", "0"), (1, 1, 1)), "lights must be three (direction, radiance) pairs of 3 numbers"),
        (DEFAULT_LIGHTS[:2], "lights must be three (direction, radiance) pairs of 3 numbers"),
    ],
)
def test_the_renderer_refuses_lights_that_cannot_light(jaw, ctx, lights, needle):
    """Before: a zero direction normalised to NaN (or a FloatingPointError), and a negative
    radiance darkened the face below the ambient term."""
    rig = jaw[0]
    with pytest.raises(RenderError) as e:
        Renderer(rig, width=16, height=16, lights=lights, ctx=ctx)
    assert needle in str(e.value)


def test_scale_lights_multiplies_the_radiances_only():
    s = scale_lights(DEFAULT_LIGHTS, 2.0)
    for (d, r), (d0, r0) in zip(s, DEFAULT_LIGHTS):
        assert d == d0
        assert_allclose(r, 2.0 * np.asarray(r0))
    for bad in (0, -1, np.nan, np.inf, "2"):
        with pytest.raises(RenderError, match="light scale must be a finite number > 0"):
            scale_lights(DEFAULT_LIGHTS, bad)
    with pytest.raises(RenderError, match="light scale 1.2e\\+308 makes the key radiance infinite"):
        scale_lights(DEFAULT_LIGHTS, 1.2e308)
    with pytest.raises(RenderError, match="light scale 1e\\+300 makes the key radiance 1.55e\\+300, expected a radiance "
                       "of at most 1e\\+06"):
        scale_lights(DEFAULT_LIGHTS, 1e300)
    assert max(scale_lights(DEFAULT_LIGHTS, MAX_RADIANCE / 1.55)[0][1]) <= MAX_RADIANCE  # the bound itself is taken
    hot = ((DEFAULT_LIGHTS[0][0], (1e300, 1.0, 1.0)),) + DEFAULT_LIGHTS[1:]
    with pytest.raises(RenderError, match="lights: the key radiance must be a radiance of at most 1e\\+06"):
        check_lights(hot)
    assert check_lights(s) == s


# ----------------------------------------------------------------------------- what the lights do
def _float_frame(jaw, ctx, lights):
    rig, pos, *_ = jaw
    r = Renderer(rig, width=64, height=64, samples=0, skinning="cpu", lights=lights, ctx=ctx)
    try:
        return r.render_float(pos[0])
    finally:
        r.release()


def test_doubling_the_key_radiance_adds_the_keys_share_again_where_the_key_lights(jaw, ctx):
    dark = _float_frame(jaw, ctx, _with(DEFAULT_LIGHTS, 0, radiance=(0, 0, 0)))
    base = _float_frame(jaw, ctx, DEFAULT_LIGHTS)
    key2 = _float_frame(jaw, ctx, _with(DEFAULT_LIGHTS, 0, radiance=2 * np.asarray(DEFAULT_LIGHTS[0][1])))
    c0, c1, c2 = (d["RGBA"][..., :3].astype(np.float64) for d in (dark, base, key2))
    face = np.isfinite(base["Z"])  # (64, 64) pixels on the surface
    assert 0.2 < face.mean() < 0.95
    share = c1 - c0  # the key's light in the default frame
    # linear in the key's radiance: twice the key adds its share once more, background untouched
    assert_allclose(c2 - c1, share, rtol=1e-3, atol=2e-5)  # float32 in the shader: 5e-5 at most here
    np.testing.assert_array_equal(c2[~face], c1[~face])
    assert share.min() > -1e-6 and (share[face].max(-1) > 0.02).mean() > 0.5
    # the key is upper left in front (view space -x is the picture's left): the face's left half gets more
    cols = np.arange(64)[None, :].repeat(64, 0)
    mid = cols[face].mean()
    left, right = share.sum(-1)[face & (cols < mid)].mean(), share.sum(-1)[face & (cols > mid)].mean()
    assert left > 1.3 * right, (left, right)
    # where the surface clearly faces away from the key (the default camera's view is world-aligned,
    # so N is in view space), the key adds nothing: Lambert and the highlight are both cut at
    # n.l = 0. Lighting is per vertex (Gouraud), so a pixel whose triangle has a vertex still
    # facing the key gets a little (1 pixel of 53 here, 0.007)
    ldir = np.asarray(DEFAULT_LIGHTS[0][0]) / np.linalg.norm(DEFAULT_LIGHTS[0][0])
    away = face & (base["N"] @ ldir < -0.3)
    assert away.sum() > 20
    assert (share[away].max(-1) <= 1e-6).mean() > 0.95 and share[away].max() < 0.01


def test_a_directions_length_does_not_change_a_pixel(jaw, ctx):
    """Directions are normalised: four times the key's and the rim's (a power of two, exact in
    floating point) draw the default frame byte for byte, and a tiny one (1e-200, whose squares
    underflow) is still a direction."""
    rig, pos, *_ = jaw
    long = _with(_with(DEFAULT_LIGHTS, 0, direction=4 * np.asarray(DEFAULT_LIGHTS[0][0])),
                 2, direction=0.25 * np.asarray(DEFAULT_LIGHTS[2][0]))
    tiny = _with(DEFAULT_LIGHTS, 1, direction=1e-200 * np.asarray(DEFAULT_LIGHTS[1][0]))
    frames = []
    for lights in (DEFAULT_LIGHTS, long, tiny):
        r = Renderer(rig, width=48, height=48, skinning="cpu", lights=lights, ctx=ctx)
        frames.append(r.render(pos[0]))
        r.release()
    np.testing.assert_array_equal(frames[1], frames[0])
    assert np.abs(frames[2].astype(int) - frames[0].astype(int)).max() <= 1
