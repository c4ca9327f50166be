"""Validation helpers shared by the engine's records (not public)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from mimika.errors import RecordError


def frozen_array(a, *, name: str, dtype, shape: tuple, allow_nan: bool = True) -> np.ndarray:
    """Return a read-only copy of ``a`` as ``dtype`` after checking its shape.

    ``shape`` holds ints for fixed sizes and ``None`` for free ones, e.g. ``(None, None, 3)``.
    """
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


def unique_labels(labels: Iterable[str], *, name: str = "labels") -> tuple[str, ...]:
    """Return labels as a tuple of non-empty strings, refusing duplicates."""
    out = tuple(labels)
    for lab in out:
        if not isinstance(lab, str) or not lab.strip():
            raise RecordError(f"{name} must be non-empty strings, got {lab!r}")
    seen: set[str] = set()
    dups = sorted({lab for lab in out if lab in seen or seen.add(lab)})
    if dups:
        raise RecordError(f"{name} must be unique, got duplicates {dups}")
    return out
