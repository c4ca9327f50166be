"""Shaders are package data, loaded from the installed package with includes expanded."""

from __future__ import annotations

import importlib.resources
import re

import moderngl
import numpy as np
import pytest

import mimika
from mimika.errors import RenderError
from mimika.render.context import SHADER_PACKAGE, shader_source, shader_variant

SHADERS = ("mesh.vert", "mesh.frag", "skin.vert", "normals.comp", "overlay.vert", "overlay.frag",
           "resolve.vert", "resolve.frag")


@pytest.mark.parametrize("name", SHADERS)
def test_shaders_load_from_the_installed_package(name):
    res = importlib.resources.files(SHADER_PACKAGE).joinpath(name)
    assert res.is_file()
    # the package the resources come from is the imported mimika, wherever it is installed
    assert str(importlib.resources.files(SHADER_PACKAGE)).startswith(str(importlib.resources.files(mimika)))
    src = shader_source(name)
    assert src.startswith("#version 430")
    assert not re.search(r"^\s*#include", src, re.MULTILINE)


def test_includes_are_expanded_once_and_cached():
    src = shader_source("mesh.frag")
    assert src.count("vec3 linear_to_srgb(vec3 c)") == 1
    assert "// begin common.glsl" in src
    assert shader_source("mesh.frag") is src  # cached


def test_a_missing_shader_names_itself():
    with pytest.raises(RenderError, match="nope.glsl"):
        shader_source("nope.glsl")


def test_defines_go_after_the_version_line():
    src = shader_variant("mesh.frag", ("ALBEDO_TEXTURE", "FLOAT_TARGETS"))
    assert src.splitlines()[:3] == ["#version 430", "#define ALBEDO_TEXTURE", "#define FLOAT_TARGETS"]
    assert shader_variant("mesh.frag", ()) == shader_source("mesh.frag")
    with pytest.raises(RenderError, match="identifier"):
        shader_variant("mesh.frag", ("A B",))


VARIANTS = ((), ("ALBEDO_TEXTURE",), ("FLOAT_TARGETS",), ("ALBEDO_TEXTURE", "FLOAT_TARGETS"))


@pytest.mark.parametrize("defs", VARIANTS)
def test_all_shaders_compile(ctx, defs):
    ctx.program(vertex_shader=shader_variant("mesh.vert", defs), fragment_shader=shader_variant("mesh.frag", defs)).release()
    odefs = tuple(d for d in defs if d == "FLOAT_TARGETS")
    ctx.program(vertex_shader=shader_variant("overlay.vert", odefs),
                fragment_shader=shader_variant("overlay.frag", odefs)).release()
    ctx.program(vertex_shader=shader_source("skin.vert"), varyings=["out_pos"]).release()
    rdefs = ("MULTISAMPLE", "STRAIGHT") if "FLOAT_TARGETS" in defs else ("MULTISAMPLE",) if "ALBEDO_TEXTURE" in defs else ()
    ctx.program(vertex_shader=shader_source("resolve.vert"), fragment_shader=shader_variant("resolve.frag", rdefs)).release()
    ctx.compute_shader(shader_source("normals.comp")).release()


def test_shader_srgb_encoding_matches_the_exact_curve_to_one_step(ctx):
    """The pow-free linear -> sRGB of common.glsl, run on the GPU over 4097 values in [0, 1]."""
    vs = """#version 430
#include "common.glsl"
in float x; out vec3 y;
void main() { y = linear_to_srgb(vec3(x, x * x, sqrt(x))); }"""
    vs = vs.replace('#include "common.glsl"', shader_source("common.glsl"))
    prog = ctx.program(vertex_shader=vs, varyings=["y"])
    x = np.linspace(0.0, 1.0, 4097, dtype=np.float32)
    src = ctx.buffer(x.tobytes())
    dst = ctx.buffer(reserve=len(x) * 12)
    fbo = ctx.simple_framebuffer((1, 1))
    fbo.use()  # no default framebuffer: transform feedback writes nothing without one
    ctx.vertex_array(prog, [(src, "1f", "x")]).transform(dst, mode=moderngl.POINTS, vertices=len(x))
    got = np.frombuffer(dst.read(), np.float32).reshape(-1, 3)
    lin = np.stack([x, x * x, np.sqrt(x)], axis=1).astype(np.float64)
    want = np.where(lin <= 0.0031308, lin * 12.92, 1.055 * lin ** (1 / 2.4) - 0.055)
    np.testing.assert_allclose(got, want, atol=2e-4, rtol=0)  # 0.05/255
    assert np.abs(np.round(got * 255) - np.round(want * 255)).max() <= 1


def test_every_shader_file_is_package_data():
    """pyproject's package-data globs cover every file in mimika/shaders, so a wheel (not only
    an editable install) has them: a wheel built when only *.glsl was listed had no mesh.vert."""
    import fnmatch
    import tomllib
    from pathlib import Path

    root = Path(mimika.__file__).parent
    pyproject = root.parent / "pyproject.toml"
    if not pyproject.is_file():
        pytest.skip("mimika is installed without its source tree")
    globs = tomllib.loads(pyproject.read_text())["tool"]["setuptools"]["package-data"]["mimika"]
    files = [p.relative_to(root).as_posix() for p in (root / "shaders").iterdir() if p.suffix != ".py"]
    assert set(SHADERS) <= {Path(f).name for f in files}
    missing = [f for f in files if not any(fnmatch.fnmatch(f, g) for g in globs)]
    assert missing == []
