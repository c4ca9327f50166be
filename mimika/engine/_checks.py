"""Validation helpers shared by the engine's records (not public)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from mimika.errors import RecordError


def frozen_array(a, *, name: str, dtype, shape: tuple, allow_nan: bool = True) -> np.ndarray:
    """Return a read-only copy of ``a`` as ``dtype`` after checking its shape.

    ``shape`` holds ints for fixed sizes and ``None`` for free ones, e.g. ``(None, None, 3)``.
    """
    if np.dtype(dtype).kind in "iu":
        a = whole_numbers(a, name=name)
    elif np.asarray(a).dtype.kind == "c":
        raise RecordError(f"{name} must be real numbers, got complex values")
    try:
        arr = np.array(a, dtype=dtype, copy=True)
    except (TypeError, ValueError) as exc:
        raise RecordError(f"{name} must be numeric {np.dtype(dtype).name}, got {exc}") from None
    if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise RecordError(f"{name} must have shape {want}, got {arr.shape}")
    if not allow_nan and arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise RecordError(f"{name} must be finite, got {int((~np.isfinite(arr)).sum())} non-finite values")
    arr.setflags(write=False)
    return arr


def whole_numbers(a, *, name: str, error: type[Exception] = RecordError) -> np.ndarray:
    """``a`` as an array of whole numbers (int64 if it was float), refusing fractions and
    non-finite values instead of truncating them; anything else passes for the caller to convert
    (and refuse in its own words)."""
    try:
        src = np.asarray(a)
    except (TypeError, ValueError):  # ragged: not ours to name
        return a
    if src.dtype.kind not in "fc":
        return a
    bad = ~np.isfinite(src) | (np.round(src.real) != src) if src.size else np.zeros(src.shape, bool)
    if bad.any():
        raise error(f"{name} must be whole numbers, got {src[bad].ravel()[0]!r} among them")
    return src.real.astype(np.int64)


def is_number(value) -> bool:
    """True for a real number (int or float, numpy's too), not a bool, string, None or complex."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, np.integer, float, np.floating))


def check_positive(value, *, name: str, error: type[Exception] = RecordError, zero: bool = False) -> float:
    """``value`` as a float > 0 (or >= 0 with ``zero``); NaN, inf, strings and None are refused,
    so a threshold cannot quietly switch its rule off (every comparison with NaN is False)."""
    if not is_number(value) or not np.isfinite(value) or value < 0 or (value == 0 and not zero):
        raise error(f"{name} must be a finite number {'>=' if zero else '>'} 0, got {value!r}")
    return float(value)


def is_whole(value, minimum=None) -> bool:
    """True for a finite whole number (an int, or a float without a fraction) of at least ``minimum``."""
    if not is_number(value) or not np.isfinite(value) or int(value) != value:
        return False
    return minimum is None or value >= minimum


def unique_labels(labels: Iterable[str], *, name: str = "labels") -> tuple[str, ...]:
    """Return labels as a tuple of non-empty strings, refusing duplicates."""
    if isinstance(labels, str):
        raise RecordError(f"{name} must be a sequence of strings, got one string {labels!r}")
    try:
        out = tuple(labels)
    except TypeError:
        raise RecordError(f"{name} must be a sequence of strings, got {type(labels).__name__}") from None
    for lab in out:
        if not isinstance(lab, str) or not lab.strip():
            raise RecordError(f"{name} must be non-empty strings, got {lab!r}")
    seen: set[str] = set()
    dups = sorted({lab for lab in out if lab in seen or seen.add(lab)})
    if dups:
        raise RecordError(f"{name} must be unique, got duplicates {dups}")
    return out
