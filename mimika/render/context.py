"""Headless OpenGL for rendering (METHOD.md §11): the EGL context, shader files, GL checks.

Shaders are package data (``mimika/shaders/*.vert``, ``.frag``, ``.comp`` and the ``.glsl`` files they
include) loaded with :mod:`importlib.resources`
and cached. A line ``#include "name.glsl"`` is replaced by that file's text (recursively, each
file once per shader), so the lighting and Eq. 8 code are written once.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.resources
import re
import threading
import weakref

import moderngl

from mimika.errors import RenderError

__all__ = ["create_context", "context_lock", "current", "is_software", "check_gl", "shader_source", "shader_variant",
           "SHADER_PACKAGE"]

#: The package that holds the shader files.
SHADER_PACKAGE = "mimika.shaders"

_INCLUDE = re.compile(r'^\s*#include\s+"([^"]+)"\s*$', re.MULTILINE)


def create_context() -> moderngl.Context:
    """A standalone OpenGL 4.3+ context on EGL (no display needed).

    Raises
    ------
    RenderError
        When no EGL context can be made or its GL version is below 4.3 (storage buffers and
        compute shaders are needed).
    """
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=430)
    except Exception as exc:  # moderngl raises plain Exception subclasses from the driver
        raise RenderError(f"could not create an EGL OpenGL 4.3 context: {exc}") from None
    return ctx


_LOCKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_LOCKS_LOCK = threading.Lock()


def context_lock(ctx: moderngl.Context) -> threading.RLock:
    """The lock that serialises work on ``ctx`` across threads (one per context, re-entrant).

    A GL context holds one state (bound framebuffer, programs, buffers), so two threads drawing
    on it at once mix their draws: on llvmpipe, renderers sharing a context in two threads read
    back each other's frames, without any GL error. Every draw, read-back, set-up and release of a
    :class:`~mimika.render.Renderer` holds this lock; code of the caller's own that uses a context
    it shares with renderers from another thread must hold it too (``with context_lock(ctx):``).
    """
    with _LOCKS_LOCK:
        lock = _LOCKS.get(ctx)
        if lock is None:
            lock = _LOCKS[ctx] = threading.RLock()
        return lock


@contextlib.contextmanager
def current(ctx: moderngl.Context):
    """``ctx`` made current in this thread, with :func:`context_lock` held for the block."""
    with context_lock(ctx), ctx:
        yield ctx


def is_software(ctx: moderngl.Context) -> bool:
    """True on a software rasteriser (Mesa llvmpipe/softpipe, SwiftShader)."""
    name = str(ctx.info.get("GL_RENDERER", "")).lower()
    return any(s in name for s in ("llvmpipe", "softpipe", "swiftshader", "software"))


def check_gl(ctx: moderngl.Context, what: str = "rendering") -> None:
    """Raise :class:`RenderError` when the context holds a GL error (``ctx.error``)."""
    err = ctx.error
    if err != "GL_NO_ERROR":
        raise RenderError(f"{what} left an OpenGL error: expected GL_NO_ERROR, got {err}")


@functools.lru_cache(maxsize=None)
def _raw(name: str) -> str:
    try:
        return importlib.resources.files(SHADER_PACKAGE).joinpath(name).read_text(encoding="utf-8")
    except (FileNotFoundError, IsADirectoryError):
        raise RenderError(f"shader {name!r} is not in the package {SHADER_PACKAGE}") from None


@functools.lru_cache(maxsize=None)
def shader_source(name: str) -> str:
    """The text of shader ``name`` with its ``#include`` lines expanded (cached)."""
    seen: set[str] = set()

    def expand(n: str, stack: tuple[str, ...]) -> str:
        if n in stack:
            raise RenderError(f"shader include cycle: {' -> '.join(stack + (n,))}")
        if n in seen:
            return f"// (already included: {n})\n"
        seen.add(n)
        text = _raw(n)
        return _INCLUDE.sub(lambda m: f"// begin {m.group(1)}\n{expand(m.group(1), stack + (n,))}// end {m.group(1)}", text)

    return expand(name, ())


@functools.lru_cache(maxsize=None)
def shader_variant(name: str, defines: tuple[str, ...] = ()) -> str:
    """:func:`shader_source` with ``#define NAME`` lines after its ``#version`` line (cached).

    Compile-time options keep the per-fragment code free of runtime switches (cheaper on a
    software rasteriser, where every fragment pays for every branch).
    """
    src = shader_source(name)
    if not defines:
        return src
    for d in defines:
        if not d.isidentifier():
            raise RenderError(f"shader define must be an identifier, got {d!r}")
    head, sep, rest = src.partition("\n")
    if not head.startswith("#version"):
        raise RenderError(f"shader {name!r} must start with #version, got {head[:40]!r}")
    return head + sep + "".join(f"#define {d}\n" for d in defines) + rest
