"""The render lights (key, fill, rim) and the lights file of ``mimika render --lights`` and jobs.

A light is ``(direction, radiance)``: the direction towards the light in view space (any length
but zero; the renderer normalises it) and a linear RGB radiance >= 0. A lights file (TOML or
JSON) holds up to three tables, ``key``, ``fill`` and ``rim``, each with ``direction`` and/or
``radiance`` as three numbers; whatever it leaves out keeps :data:`DEFAULT_LIGHTS`::

    [key]
    direction = [-0.5, 0.6, 1.0]
    radiance = [1.0, 0.95, 0.9]
    [rim]
    radiance = [0.0, 0.0, 0.0]        # the rim off; the fill is the default one
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mimika.engine._checks import as_float, is_number, kind_name, real_array, short_repr
from mimika.errors import RenderError

__all__ = ["DEFAULT_LIGHTS", "LIGHT_NAMES", "MAX_RADIANCE", "Lights", "check_lights", "lights_from_mapping", "read_lights",
           "scale_lights", "lights_record"]

Lights = tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]

#: The three lights in the order the shader takes them (the key also has the highlight).
LIGHT_NAMES = ("key", "fill", "rim")
#: (direction towards the light in view space, linear radiance): key, fill, rim.
DEFAULT_LIGHTS: Lights = (
    ((-0.55, 0.55, 0.65), (1.55, 1.48, 1.38)),  # key: upper left, in front
    ((0.75, 0.05, 0.55), (0.42, 0.45, 0.52)),  # fill: right, cooler, weaker
    ((0.30, 0.65, -0.75), (0.80, 0.80, 0.80)),  # rim: above, behind
)
#: The largest radiance component taken (linear; the default key's is 1.55, and about 1 already
#: lights a surface to white in the 8-bit frame). The shader works in float32: a radiance of 1e300
#: (or a --light-scale that makes one) became infinite there and drew NaN pixels, black in the PNG.
MAX_RADIANCE = 1e6
_FIELDS = ("direction", "radiance")
_EXPECT = {"direction": "3 finite numbers, not all zero (towards the light, view space)",
           "radiance": "3 finite numbers >= 0 (linear)"}
_TOO_BRIGHT = f"a radiance of at most {MAX_RADIANCE:g} (linear; the default key's is 1.55)"


def _problem(field: str, v: tuple[float, ...]) -> str | None:
    """What a direction or radiance ``v`` (three floats) was expected to be, when it is not."""
    if not all(math.isfinite(x) for x in v):
        return _EXPECT[field]
    if field == "direction":  # hypot does not underflow on tiny components, as a sum of squares would
        return None if 0 < math.hypot(*v) < math.inf else _EXPECT[field]
    return _EXPECT[field] if min(v) < 0 else _TOO_BRIGHT if max(v) > MAX_RADIANCE else None


def check_lights(lights, *, error: type[Exception] = RenderError) -> Lights:
    """``lights`` (three (direction, radiance) pairs, key, fill, rim) as tuples of floats, or a
    one-line ``error``: not three pairs of three real numbers, a direction not finite or all zero,
    a radiance not finite or negative."""
    a = real_array(lights)
    if a is None or a.shape != (3, 2, 3):
        raise error(f"lights must be three (direction, radiance) pairs of 3 numbers, got {short_repr(lights)}")
    out = tuple((tuple(map(float, d)), tuple(map(float, r))) for d, r in a)
    for name, pair in zip(LIGHT_NAMES, out):
        for field, v in zip(_FIELDS, pair):
            why = _problem(field, v)
            if why:
                raise error(f"lights: the {name} {field} must be {why}, got {short_repr(list(v))}")
    return out  # type: ignore[return-value]


def lights_from_mapping(data, *, prefix: str, base: Lights = DEFAULT_LIGHTS,
                        error: type[Exception] = RenderError) -> Lights:
    """The lights a parsed lights table gives: ``base`` with what ``data`` sets.

    ``data`` maps any of ``key``, ``fill``, ``rim`` to a table of ``direction`` and/or
    ``radiance`` (three numbers each). Messages start with ``prefix`` followed by the key path
    (``"studio.toml: "`` gives ``studio.toml: key.direction: expected ...``;
    ``"output.frames.lights."`` gives ``output.frames.lights.key.direction: ...``); unknown keys
    are named, all of them, in one line.
    """
    if not isinstance(data, Mapping):
        raise error(f"{prefix.rstrip(': .')}: expected a table of key, fill, rim lights, got {kind_name(data)} {short_repr(data)}")
    bad = [str(k) for k in data if k not in LIGHT_NAMES]
    if bad:
        raise error(f"{prefix}{', '.join(bad)}: unknown key{'s' * (len(bad) > 1)} (expected key, fill, rim)")
    out = [list(pair) for pair in base]
    for i, name in enumerate(LIGHT_NAMES):
        if name not in data:
            continue
        light = data[name]
        if not isinstance(light, Mapping):
            raise error(f"{prefix}{name}: expected a table with direction and/or radiance, got {kind_name(light)} {short_repr(light)}")
        bad = [str(k) for k in light if k not in _FIELDS]
        if bad:
            raise error(f"{prefix}{name}.{', '.join(bad)}: unknown key{'s' * (len(bad) > 1)} (expected direction, radiance)")
        for j, field in enumerate(_FIELDS):
            if field not in light:
                continue
            v = light[field]
            vec = tuple(as_float(x) for x in v) if isinstance(v, (list, tuple)) and all(is_number(x) for x in v) else None
            why = _EXPECT[field] if vec is None or len(vec) != 3 else _problem(field, vec)
            if why:
                raise error(f"{prefix}{name}.{field}: expected {why}, got {short_repr(v)}")
            out[i][j] = vec
    return check_lights(out, error=error)


def read_lights(path, *, base: Lights = DEFAULT_LIGHTS) -> Lights:
    """The lights of a lights file (``.toml`` or ``.json``, see the module's docstring).

    The operating system's error comes through for a path that cannot be opened; anything in the
    file that is not a lights table is a one-line :class:`~mimika.errors.RenderError` that names
    the file and the key.
    """
    p = Path(path)
    kind = {".toml": "TOML", ".json": "JSON"}.get(p.suffix.lower())
    if kind is None:
        raise RenderError(f"{p}: expected a lights file ending in .toml or .json, got {p.suffix or 'no suffix'!r}")
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark (Windows editors) is not content
    except UnicodeDecodeError:
        raise RenderError(f"{p}: expected a UTF-8 {kind} lights file, got undecodable bytes") from None
    try:
        data = tomllib.loads(text) if kind == "TOML" else json.loads(text)
    except ValueError as exc:  # TOMLDecodeError and JSONDecodeError are ValueErrors
        raise RenderError(f"{p}: expected a {kind} lights file, got invalid {kind} ({' '.join(str(exc).split())})") from None
    except RecursionError:
        raise RenderError(f"{p}: expected a {kind} lights file, got tables or arrays nested too deep to parse") from None
    return lights_from_mapping(data, prefix=f"{p}: ", base=base)


def scale_lights(lights: Lights, factor: float, *, error: type[Exception] = RenderError) -> Lights:
    """``lights`` with every radiance multiplied by ``factor`` (finite, > 0): an exposure-like
    knob on the three lights (the small ambient term stays as it is)."""
    f = as_float(factor) if is_number(factor) else math.nan
    if not 0 < f < math.inf:
        raise error(f"light scale must be a finite number > 0, got {short_repr(factor)}")
    out = tuple((d, tuple(f * x for x in r)) for d, r in lights)
    for name, (_, r) in zip(LIGHT_NAMES, out):
        if not all(math.isfinite(x) for x in r):
            raise error(f"light scale {f:g} makes the {name} radiance infinite")
        if max(r) > MAX_RADIANCE:
            raise error(f"light scale {f:g} makes the {name} radiance {max(r):g}, expected {_TOO_BRIGHT}")
    return out


def lights_record(lights: Lights) -> dict:
    """The lights as a JSON-ready ``{"key": {"direction": [...], "radiance": [...]}, ...}``, the
    directions as given (the renderer uses them normalised)."""
    a = np.asarray(lights, dtype=np.float64)  # (3, 2, 3)
    return {name: {"direction": a[i, 0].tolist(), "radiance": a[i, 1].tolist()} for i, name in enumerate(LIGHT_NAMES)}
