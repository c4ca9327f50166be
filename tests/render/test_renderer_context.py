"""A renderer releases only the GL context it made (a shared one stays the caller's)."""

from __future__ import annotations

import numpy as np
import trimesh

from mimika.render import Renderer


def test_releasing_a_sharing_renderer_keeps_the_owner_working():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=50.0)
    owner = Renderer(mesh, width=32, height=32, samples=0)
    guest = Renderer(mesh, width=32, height=32, samples=0, ctx=owner.ctx)
    first = guest.render()
    guest.release()
    again = owner.render()  # would fail on a released context
    np.testing.assert_array_equal(again, first)
    assert owner.ctx.error == "GL_NO_ERROR"
    owner.release()
