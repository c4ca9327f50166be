"""Validation helpers shared by the engine's records (not public)."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable

import numpy as np

from mimika.errors import RecordError


#: How a message names a parsed TOML/JSON value's type.
TYPE_NAMES = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
              dict: "a table"}


def kind_name(value) -> str:
    """``value``'s type as a message names it (TOML/JSON words: "a table", "an array", ...)."""
    return TYPE_NAMES.get(type(value), type(value).__name__)


def short_repr(value) -> str:
    """``value`` for a one-line message: lists rather than numpy's multi-line arrays, cut at 80."""
    text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    text = " ".join(text.split())
    return text if len(text) <= 80 else text[:77] + "..."


def frozen_array(a, *, name: str, dtype, shape: tuple, allow_nan: bool = True) -> np.ndarray:
    """Return a read-only copy of ``a`` as ``dtype`` after checking its shape.

    ``shape`` holds ints for fixed sizes and ``None`` for free ones, e.g. ``(None, None, 3)``.
    Integer fields refuse fractional values instead of truncating them (:func:`index_array`);
    float fields refuse complex ones instead of dropping the imaginary part.
    """
    if np.dtype(dtype).kind in "iu":
        a = index_array(a, name=name)
    try:
        if np.asarray(a).dtype.kind == "c":
            raise TypeError("complex values")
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


def freeze_arrays(record, *names: str) -> None:
    """Replace the named array fields of a frozen dataclass ``record`` by read-only copies (a
    field that is not an array, such as None, stays as it is): what a result record holds cannot
    be edited through it, as a Take's or a Rig's arrays cannot. Called from ``__post_init__``."""
    for name in names:
        a = getattr(record, name)
        if isinstance(a, np.ndarray):
            a = a.copy()
            a.setflags(write=False)
            object.__setattr__(record, name, a)


def index_array(a, *, name: str, error: type[Exception] = RecordError) -> np.ndarray:
    """``a`` as an int64 array of whole numbers (indices, faces, frame numbers).

    Floats without a fraction are taken; fractions, NaN, infinities, values beyond int64, text
    and ragged lists are refused with ``error`` in one line, instead of being truncated, wrapped
    or reshaped.
    """
    try:
        src = np.asarray(a)
    except (TypeError, ValueError):
        raise error(f"{name} must be an array of whole numbers, got {short_repr(a)}") from None
    if src.dtype.kind == "u" and src.size and int(src.max()) >= 2**63:
        raise error(f"{name} must be whole numbers within int64, got {int(src.max())} among them")
    if src.dtype.kind in "iub":
        return src.astype(np.int64)
    if src.dtype.kind == "O":  # a list of Python ints and floats mixed with None or text lands here
        try:
            src = src.astype(np.float64)
        except (TypeError, ValueError):
            raise error(f"{name} must be an array of whole numbers, got {short_repr(a)}") from None
    if src.dtype.kind in "fc":
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(src) | (np.round(src.real) != src) | (np.abs(src.real) >= 2.0**63)
        if bad.any():
            raise error(f"{name} must be whole numbers, got {src[bad].ravel()[0].item()!r} among them")
        return src.real.astype(np.int64)
    raise error(f"{name} must be an array of whole numbers, got {short_repr(a)}")


def real_array(value) -> np.ndarray | None:
    """``value`` as a float64 array, or None when it is not real numbers (text, ragged lists,
    complex values, None): for a caller that says in its own words what it expected."""
    try:
        a = np.asarray(value)
        if a.dtype.kind not in "fiub":
            return None
        return a.astype(np.float64)
    except (TypeError, ValueError):
        return None


def _scalar(value):
    """A 0-d numpy array (what ``np.load`` gives for a stored number) as its Python scalar."""
    return value.item() if isinstance(value, np.ndarray) and value.ndim == 0 else value


def as_float(value) -> float:
    """A real number as a float; an integer beyond the float range (10**400, which TOML allows)
    as an infinity of its sign instead of an OverflowError."""
    v = _scalar(value)
    try:
        return float(v)
    except OverflowError:
        return math.inf if v > 0 else -math.inf


def is_number(value) -> bool:
    """True for a real number (int, float, numpy's, a 0-d array of one), not a bool, string,
    None or complex."""
    value = _scalar(value)
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_whole(value, minimum=None) -> bool:
    """True for a finite whole number (an int, or a float without a fraction) of at least ``minimum``."""
    if not is_number(value):
        return False
    v = _scalar(value)
    if not math.isfinite(as_float(v)) or int(v) != v:
        return False
    return minimum is None or v >= minimum


def check_whole(value, *, name: str, minimum=None, error: type[Exception] = RecordError) -> int:
    """``value`` as an int, or ``error``: "``name`` must be a whole number [>= minimum], got ..."."""
    if not is_whole(value, minimum):
        least = "" if minimum is None else f" >= {minimum}"
        raise error(f"{name} must be a whole number{least}, got {short_repr(value)}")
    return int(_scalar(value))


#: The largest finite regularisation weight taken (lam_fit, lam_affine, the training ridge).
#: Beyond it the regularised result equals its ``inf`` limit to float32 precision, while
#: weights near the float64 maximum overflow when scaled by squared lengths.
MAX_REGULARISER = 1e12


def check_regulariser(value, *, name: str, error: type[Exception], minimum: float = 0.0) -> float:
    """A regularisation weight: a number > ``minimum`` (>= when ``minimum`` > 0) and at most
    :data:`MAX_REGULARISER`, or ``inf`` (the limit, where that rule is exact)."""
    ok = is_number(value)
    v = as_float(value) if ok else math.nan
    low_ok = v >= minimum if minimum > 0 else v > 0
    if not ok or math.isnan(v) or not low_ok or (math.isfinite(v) and v > MAX_REGULARISER):
        least = f">= {minimum:g}" if minimum > 0 else "> 0"
        raise error(f"{name} must be a number {least} and at most {MAX_REGULARISER:g}, or inf (the limit), got {short_repr(value)}")
    return v


def check_positive(value, *, name: str, error: type[Exception] = RecordError, zero: bool = False,
                   inf: bool = False) -> float:
    """``value`` as a float > 0 (>= 0 with ``zero``; ``inf`` allowed with ``inf``, for a rule that
    may be switched off). NaN, strings and None are refused, so a threshold cannot quietly
    switch its rule off (every comparison with NaN is False)."""
    ok = is_number(value)
    v = as_float(value) if ok else math.nan
    if not ok or math.isnan(v) or v < 0 or (v == 0 and not zero) or (math.isinf(v) and not inf):
        least = ">=" if zero else ">"
        raise error(f"{name} must be a {'' if inf else 'finite '}number {least} 0, got {short_repr(value)}")
    return v


def check_magnitude(value: float, *, name: str, maximum: float, minimum: float = 0.0, zero: bool = False,
                    error: type[Exception] = RecordError, why: str = "") -> float:
    """``value`` (a number whose sign a check such as :func:`check_positive` took already) when it
    lies within ``minimum..maximum`` (or is 0, with ``zero``), else a one-line ``error``: "``name``
    must be [0 or] from ``minimum`` to ``maximum`` (``why``), got ...". For the values whose
    absurd magnitudes (1e300, a denormal 1e-320) overflow, underflow or mean nothing."""
    v = as_float(value)
    if (zero and v == 0) or minimum <= v <= maximum:
        return v
    span = f"at most {maximum:g}" if minimum == 0 else f"{'0 or ' if zero else ''}from {minimum:g} to {maximum:g}"
    raise error(f"{name} must be {span}{f' ({why})' if why else ''}, got {short_repr(value)}")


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


def case_hint(missing, have, has: str = "the take has") -> str:
    """``"; the take has 'CHIN' for 'Chin' (labels match in case)"`` for the ``missing`` labels
    that ``have`` holds in another case (or with other spaces around them), else ``""``: for the
    messages that name labels a take or rig lacks."""
    near = {str(h).strip().lower(): h for h in have}
    pairs = [(m, near[str(m).strip().lower()]) for m in missing if str(m).strip().lower() in near]
    if not pairs:
        return ""
    shown = ", ".join(f"{h!r} for {m!r}" for m, h in pairs[:5]) + (f" and {len(pairs) - 5} more" if len(pairs) > 5 else "")
    return f"; {has} {shown} (labels must match exactly, case too)"
