"""Checks shared by the take readers (C3D, CSV, TRC): one message per problem, naming the file."""

from __future__ import annotations

import numpy as np

from mimika.errors import TakeFormatError

__all__ = ["fail", "check_labels", "check_frame_numbers", "subject_labels", "UNIT_SCALE", "unit_scale", "file_unit"]

#: Factor from a file's length unit to mm (takes here; meshes as ``mesh.UNITS``, USD stages).
UNIT_SCALE: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
#: The spelt-out unit names some writers put in a file, for :data:`UNIT_SCALE`'s keys.
_UNIT_NAMES = {f"{stem}{end}": key for key, stem in (("mm", "millimet"), ("cm", "centimet"), ("m", "met"))
               for end in ("er", "ers", "re", "res")}


def file_unit(text: str) -> str:
    """A unit as a file states it, for :data:`UNIT_SCALE`: stripped, lower case, and a name
    spelt out (``Meters``, ``millimetres``) as its symbol; other text is returned as it is."""
    key = text.strip().lower()
    return _UNIT_NAMES.get(key, key)


def fail(path, msg: str) -> TakeFormatError:
    """``TakeFormatError("<path>: <msg>")``."""
    return TakeFormatError(f"{path}: {msg}")


def unit_scale(path, unit: str | None, override: str | None) -> float:
    """The factor to mm of ``override`` (the caller's ``units=``) if given, else of the file's
    ``unit`` (mm when it says none); an unknown unit is refused, naming whose it was."""
    key = override.strip().lower() if override is not None else file_unit(unit or "mm")
    if key not in UNIT_SCALE:
        who = "units" if override is not None else "the file's units"
        raise fail(path, f"expected {who} one of {sorted(UNIT_SCALE)}, got {key!r}")
    return UNIT_SCALE[key]


def check_frame_numbers(path, frames, first_line: int, column: str = "Frame") -> None:
    """Refuse frame numbers ``(F,)`` that are not whole, or not consecutive; ``first_line`` is the
    file line of the first data row (for the message)."""
    if np.isnan(frames).any() or (frames != np.round(frames)).any():
        raise fail(path, f"expected a whole frame number in every {column} cell, got empty or fractional cells")
    step = np.flatnonzero(np.diff(frames) != 1)
    if step.size:
        i = int(step[0])
        raise fail(path, f"line {first_line + i + 1}: expected consecutive frame numbers, got {frames[i + 1]:.0f} "
                         f"after {frames[i]:.0f}")


def subject_labels(labels) -> list[str]:
    """Marker labels without their subject prefixes: ``"Actor1:Chin"`` -> ``"Chin"``, stripped.

    Vicon (C3D, CSV, TRC) and other tools name markers ``Subject:Marker``. Every take reader
    keeps only the part after the last colon, so that one layout matches takes from any of them,
    unless that would make two labels one (two subjects with the same marker set) or a label
    empty: then every label keeps its prefix.
    """
    full = [str(s).strip() for s in labels]
    short = [s.rpartition(":")[2].strip() for s in full]
    return short if all(short) and len(set(short)) == len(short) else full


def check_labels(path, labels, *, where: str = "markers", line: str = "") -> tuple[str, ...]:
    """Refuse empty and duplicate marker labels; returns them as a tuple.

    ``line`` (such as ``"line 4: "``) goes before the message, for formats whose labels sit on
    one line of the file.
    """
    labels = list(labels)
    empty = [i for i, s in enumerate(labels) if not s]
    if empty:
        raise fail(path, f"{line}expected a label for every marker, got empty labels at {where} {empty}")
    seen: set[str] = set()
    dups = sorted({s for s in labels if s in seen or seen.add(s)})
    if dups:
        raise fail(path, f"{line}expected unique marker labels, got duplicates {dups}")
    return tuple(labels)
