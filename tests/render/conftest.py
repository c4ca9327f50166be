"""Rendering fixtures: a GL-error check around every GL test, the Jaw scene, golden options.

Regenerate the golden images with ``pytest tests/render --regen-golden`` (or
``MIMIKA_REGEN_GOLDEN=1``); the regenerating run writes tests/render/golden/*.png and skips.
"""

from __future__ import annotations

import os

import pytest

from mimika.render import check_gl, create_context
from scene import head_mesh, jaw_scene  # tests/render/scene.py (this folder is on sys.path)


def pytest_addoption(parser):
    parser.addoption("--regen-golden", action="store_true", default=False,
                     help="rewrite tests/render/golden/*.png from the current renderer")


@pytest.fixture(scope="session")
def regen_golden(pytestconfig) -> bool:
    return bool(pytestconfig.getoption("--regen-golden")) or os.environ.get("MIMIKA_REGEN_GOLDEN") == "1"


@pytest.fixture(scope="session")
def gl_context():
    ctx = create_context()
    yield ctx
    ctx.release()


@pytest.fixture
def ctx(gl_context):
    """The shared EGL context; the test fails if it leaves a GL error behind."""
    with gl_context:  # current again, whatever other contexts were made or released meanwhile
        assert gl_context.error == "GL_NO_ERROR"
        yield gl_context
        err = gl_context.error
        assert err == "GL_NO_ERROR", f"test left an OpenGL error: {err}"
        check_gl(gl_context)


@pytest.fixture(scope="session")
def jaw():
    """(rig, head-space positions (F, m, 3), head transforms (F, 4, 4), take, head mesh)."""
    rig, pos, H, take = jaw_scene("Jaw")
    return rig, pos, H, take, head_mesh()
