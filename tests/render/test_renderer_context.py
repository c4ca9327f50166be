"""A renderer releases only the GL context it made (a shared one stays the caller's)."""

from __future__ import annotations

import gc

import moderngl
import numpy as np
import pytest
import trimesh

from mimika.errors import RenderError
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


def _live_contexts() -> int:
    """GL contexts this process holds that were not released (moderngl's gc_mode is off: a
    Context the garbage collector drops is never released)."""
    gc.collect()
    return sum(1 for o in gc.get_objects() if isinstance(o, moderngl.Context) and not isinstance(o.mglo, moderngl.InvalidObject))


def test_a_renderer_that_fails_to_set_up_releases_the_context_it_made():
    """A pipeline that catches the RenderError of a bad option (and goes on) kept an unreleased
    EGL context per try: the skinning and samples checks ran after the context was made, and
    nothing released it. Now the options are checked first, and a failure after the context
    is made (too many samples for the driver) releases it."""
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=50.0)
    before = _live_contexts()
    for kw, match in (({"skinning": "fast"}, "skinning must be"), ({"samples": 3}, "power of two"),
                      ({"samples": 1024}, "samples must be at most")):
        for _ in range(2):
            with pytest.raises(RenderError, match=match):
                Renderer(mesh, width=8, height=8, **kw)
            assert _live_contexts() == before, kw
    ok = Renderer(mesh, width=8, height=8, samples=0)  # the process can still make and use one
    assert ok.render().shape == (8, 8, 4)
    ok.release()
    assert _live_contexts() == before


def test_a_released_renderer_says_so():
    """render() after release() (or after its with block) was moderngl's AttributeError:
    'InvalidObject' object has no attribute '__enter__'."""
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=50.0)
    with Renderer(mesh, width=8, height=8, samples=0) as r:
        r.render()
    for call in (r.render, r.render_float, r.render_both):
        with pytest.raises(RenderError, match="released"):
            call()
    owner = Renderer(mesh, width=8, height=8, samples=0)
    guest = Renderer(mesh, width=8, height=8, samples=0, ctx=owner.ctx)
    guest.release()  # on a shared context: the context lives on, the guest's objects do not
    with pytest.raises(RenderError, match="released"):
        guest.render()
    assert owner.render().shape == (8, 8, 4)
    owner.release()


def _draw_in_threads(jobs, repeats: int):
    """Run ``jobs`` (callables) in one thread each, started together, ``repeats`` times each;
    return what each call gave (a list per job) and the exceptions raised."""
    import threading

    start = threading.Barrier(len(jobs))
    got = [[] for _ in jobs]
    errors = []

    def run(k):
        start.wait()
        try:
            for _ in range(repeats):
                got[k].append(jobs[k]())
        except Exception as exc:  # noqa: BLE001 - reported by the test
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(k,)) for k in range(len(jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return got, errors


def test_renderers_sharing_a_context_draw_from_two_threads_at_once():
    """A context holds one GL state: two threads drawing on it at once read back each other's
    frames (on llvmpipe 1 to 27 of 30 frames came out wrong, with no GL error). Each draw holds
    the context's lock, so every frame equals the one drawn alone, whichever renderer and thread."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from scene import jaw_scene

    from mimika.render import context_lock, create_context

    rig, pos, _, _ = jaw_scene("Jaw")
    ctx = create_context()
    try:
        a = Renderer(rig, width=96, height=96, skinning="cpu", ctx=ctx)
        b = Renderer(rig, width=80, height=64, skinning="cpu", ctx=ctx, samples=0)
        frames = list(range(0, 400, 40))
        want_a = [a.render(pos[f]) for f in frames]
        want_b = [b.render(pos[f]) for f in frames]
        got, errors = _draw_in_threads([lambda: [a.render(pos[f]) for f in frames],
                                        lambda: [b.render(pos[f]) for f in frames]], repeats=4)
        assert not errors
        for run in got[0]:
            assert all(np.array_equal(x, w) for x, w in zip(run, want_a))
        for run in got[1]:
            assert all(np.array_equal(x, w) for x, w in zip(run, want_b))
        # one renderer drawn from two threads at once, float frames too
        want = a.render_float(pos[120])["RGBA"]
        got, errors = _draw_in_threads([lambda: a.render_float(pos[120])["RGBA"]] * 2, repeats=6)
        assert not errors and all(np.array_equal(x, want) for run in got for x in run)
        with context_lock(ctx):  # the caller's own GL work holds the same, re-entrant lock
            with context_lock(ctx):
                assert ctx.error == "GL_NO_ERROR"
        a.release()
        b.release()
    finally:
        ctx.release()


def test_a_release_from_another_thread_waits_for_the_draw():
    """release() takes the context's lock, so it never frees objects under a draw in progress;
    the draws after it are refused with the released renderer's error."""
    import threading

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    r = Renderer(mesh, width=64, height=64, samples=0)
    want = r.render()
    drawn, refused, other = [], [], []
    stop = threading.Event()

    def draw():
        while not stop.is_set():
            try:
                drawn.append(r.render())
            except RenderError as exc:
                refused.append(str(exc))
                return
            except Exception as exc:  # noqa: BLE001 - a draw on freed objects
                other.append(exc)
                return

    t = threading.Thread(target=draw)
    t.start()
    while not drawn and t.is_alive():  # a thread that failed before its first frame ends the wait
        pass
    r.release()
    stop.set()
    t.join()
    assert not other and all(np.array_equal(x, want) for x in drawn)
    assert not refused or "released" in refused[0]
