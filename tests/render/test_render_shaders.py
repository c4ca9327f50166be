"""Shaders are package data, loaded from the installed package with includes expanded."""

from __future__ import annotations

import importlib.resources
import re

import pytest

import mimika
from mimika.errors import RenderError
from mimika.render.context import SHADER_PACKAGE, shader_source

SHADERS = ("mesh.vert", "mesh.frag", "skin.vert", "normals.comp", "overlay.vert", "overlay.frag")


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
    assert src.count("vec3 srgb_to_linear(vec3 c)") == 1
    assert "// begin common.glsl" in src
    assert shader_source("mesh.frag") is src  # cached


def test_a_missing_shader_names_itself():
    with pytest.raises(RenderError, match="nope.glsl"):
        shader_source("nope.glsl")


def test_all_shaders_compile(ctx):
    ctx.program(vertex_shader=shader_source("mesh.vert"), fragment_shader=shader_source("mesh.frag")).release()
    ctx.program(vertex_shader=shader_source("overlay.vert"), fragment_shader=shader_source("overlay.frag")).release()
    ctx.program(vertex_shader=shader_source("skin.vert"), varyings=["out_pos"]).release()
    ctx.compute_shader(shader_source("normals.comp")).release()
