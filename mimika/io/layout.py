"""Marker layout files (TOML): which marker sits on which fiducial, groups, triangles.

The format::

    [layout]
    name = "AnimFace 41"                       # optional
    separations = [["upper_lip", "lower_lip"]]  # optional; default: lips and both eyelids

    [markers]                                   # file order is the layout's marker order
    ForeHead_M = { groups = ["rigid", "forehead"] }
    NoseHead   = { fiducial = "pronasale", groups = ["nose"] }

    [triangulation]                             # optional: a hand-made marker triangulation
    triangles = [["NoseTop", "NoseHead", "NoseHead_L"], ...]

Unknown tables and keys are refused with a line that names them.
"""

from __future__ import annotations

import os
import re
import tomllib
from pathlib import Path

from mimika.engine.records import DEFAULT_SEPARATIONS, MarkerLayout
from mimika.errors import LayoutError

__all__ = ["read_layout", "format_layout"]

_TOP = {"layout", "markers", "triangulation"}
_LAYOUT_KEYS = {"name", "separations"}
_MARKER_KEYS = {"groups", "fiducial"}


def _fail(path, msg: str) -> LayoutError:
    return LayoutError(f"{path}: {msg}")


def read_layout(path: str | os.PathLike) -> MarkerLayout:
    """Read a marker layout TOML file into a :class:`~mimika.engine.MarkerLayout`."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except UnicodeDecodeError:
        raise _fail(path, "expected a UTF-8 TOML layout file, got undecodable bytes") from None
    except tomllib.TOMLDecodeError as exc:
        raise _fail(path, f"expected a TOML layout file, got a syntax error: {exc}") from None
    except RecursionError:
        raise _fail(path, "expected a TOML layout file, got tables or arrays nested too deep to parse") from None
    unknown = sorted(set(data) - _TOP)
    if unknown:
        raise _fail(path, f"unknown tables {unknown}; expected {sorted(_TOP)}")
    head = data.get("layout", {})
    if not isinstance(head, dict):
        raise _fail(path, f"[layout] must be a table, got {type(head).__name__}")
    unknown = sorted(set(head) - _LAYOUT_KEYS)
    if unknown:
        raise _fail(path, f"unknown keys {unknown} in [layout]; expected {sorted(_LAYOUT_KEYS)}")
    name = head.get("name", path.stem)
    if not isinstance(name, str):
        raise _fail(path, f"layout.name must be a string, got {type(name).__name__}")
    seps = head.get("separations", [list(p) for p in DEFAULT_SEPARATIONS])
    if not isinstance(seps, list) or not all(
        isinstance(p, list) and len(p) == 2 and all(isinstance(g, str) for g in p) for p in seps
    ):
        raise _fail(path, f"layout.separations must be a list of [group, group] pairs, got {seps!r}")

    markers = data.get("markers")
    if not isinstance(markers, dict) or not markers:
        raise _fail(path, "expected a [markers] table with at least one marker, got none")
    labels: list[str] = []
    fiducials: dict[str, str] = {}
    groups: dict[str, list[str]] = {}
    for label, spec in markers.items():
        if not isinstance(spec, dict):
            raise _fail(path, f"markers.{label} must be a table like {{ groups = [...] }}, got {spec!r}")
        unknown = sorted(set(spec) - _MARKER_KEYS)
        if unknown:
            raise _fail(path, f"unknown keys {unknown} in markers.{label}; expected {sorted(_MARKER_KEYS)}")
        labels.append(label)
        fid = spec.get("fiducial")
        if fid is not None:
            if not isinstance(fid, str):
                raise _fail(path, f"markers.{label}.fiducial must be a string, got {fid!r}")
            fiducials[label] = fid
        gl = spec.get("groups", [])
        if not isinstance(gl, list) or not all(isinstance(g, str) for g in gl):
            raise _fail(path, f"markers.{label}.groups must be a list of strings, got {gl!r}")
        for g in gl:
            groups.setdefault(g, []).append(label)

    unknown = sorted({g for pair in seps for g in pair} - set(groups)) if "separations" in head else []
    if unknown:  # a typo would silently drop the lips or eyelids rule
        raise _fail(path, f"layout.separations name groups no marker has: {unknown}; the layout's groups are {sorted(groups)}")

    triangles = None
    tri = data.get("triangulation")
    if tri is not None:
        if not isinstance(tri, dict) or set(tri) - {"triangles"}:
            raise _fail(path, "[triangulation] must hold only 'triangles = [[a, b, c], ...]'")
        triangles = tri.get("triangles", [])
        if not isinstance(triangles, list) or not all(
            isinstance(t, list) and all(isinstance(x, str) for x in t) for t in triangles
        ):
            raise _fail(path, "triangulation.triangles must be a list of [label, label, label]")
    try:
        return MarkerLayout(
            labels=tuple(labels),
            fiducials=fiducials,
            groups={g: tuple(v) for g, v in groups.items()},
            separations=tuple(tuple(p) for p in seps),
            triangles=None if triangles is None else tuple(tuple(t) for t in triangles),
            name=name,
        )
    except LayoutError as exc:
        raise _fail(path, str(exc)) from None


def _q(s: str) -> str:
    """A TOML basic string: backslash, quote and every control character escaped."""
    body = s.replace("\\", "\\\\").replace('"', '\\"')
    return '"' + re.sub(r"[\x00-\x1f\x7f]", lambda m: f"\\u{ord(m.group()):04x}", body) + '"'


def format_layout(layout: MarkerLayout) -> str:
    """The TOML text of ``layout`` (what :func:`read_layout` reads back to an equal layout)."""
    lines = ["[layout]", f"name = {_q(layout.name)}"]
    if tuple(map(tuple, layout.separations)) != tuple(map(tuple, DEFAULT_SEPARATIONS)):  # the default is implied
        seps = ", ".join(f"[{_q(a)}, {_q(b)}]" for a, b in layout.separations)
        lines.append(f"separations = [{seps}]")
    lines += ["", "[markers]"]
    for lab in layout.labels:
        parts = []
        if lab in layout.fiducials:
            parts.append(f"fiducial = {_q(layout.fiducials[lab])}")
        gs = layout.group_of(lab)
        if gs:
            parts.append("groups = [" + ", ".join(_q(g) for g in gs) + "]")
        key = lab if re.fullmatch(r"[A-Za-z0-9_-]+", lab) else _q(lab)  # TOML bare keys are ASCII only
        lines.append(f"{key} = {{ {', '.join(parts)} }}")
    if layout.triangles is not None:
        lines += ["", "[triangulation]", "triangles = ["]
        lines += ["  [" + ", ".join(_q(x) for x in t) + "]," for t in layout.triangles]
        lines.append("]")
    return "\n".join(lines) + "\n"
