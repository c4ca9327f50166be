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


def test_a_renderer_on_a_shared_context_frees_what_it_made_there():
    """Many renderers can come and go on one context: release() frees every buffer, texture,
    renderbuffer, framebuffer and program the guest made (GPU skinning, overlays, both passes),
    and the owner goes on drawing the same frame."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from scene import head_mesh, jaw_scene

    from mimika.render.renderer import _gl_objects

    rig, pos, H, _ = jaw_scene("Jaw")
    owner = Renderer(head_mesh(), width=32, height=32)
    before = owner.render()
    guest = Renderer(rig, mesh=head_mesh(), width=48, height=48, ctx=owner.ctx, overlays=("markers", "triangles"),
                     skinning="gpu")
    guest.render(pos[10])
    guest.render_both(pos[10])
    made = _gl_objects(guest.__dict__)
    kinds = {type(o).__name__ for o in made}
    assert {"Buffer", "Texture", "Renderbuffer", "Framebuffer", "Program", "VertexArray", "ComputeShader"} <= kinds
    guest.release()
    guest.release()  # a second call does nothing
    assert {type(o.mglo).__name__ for o in made} == {"InvalidObject"}
    np.testing.assert_array_equal(owner.render(), before)
    assert owner.ctx.error == "GL_NO_ERROR"
    owner.release()
