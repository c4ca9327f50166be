"""Head stabilisation (METHOD.md §10): markers into head space with the layout's rigid markers.

The rigid markers (layout group ``rigid``: forehead, nose bridge) of the neutral frame define
head space. For every frame f a rigid transform ``T_f`` (Kabsch, no scale) maps the neutral
rigid markers onto frame f's; ``T_f`` is the head transform (head space -> capture space), and
the stabilised markers are ``T_f^{-1} m_f``. So ``apply_transforms(head_space, T) == capture``
and the neutral frame's transform is the identity (up to rounding).
"""

from __future__ import annotations

import numpy as np

from mimika.engine._checks import case_hint, check_whole
from mimika.engine.cleanup import StabilizeReport
from mimika.engine.deform import apply_transforms
from mimika.engine.records import MarkerLayout, Take
from mimika.engine.rigid import invert_transforms, kabsch
from mimika.errors import LayoutError, RecordError

__all__ = ["stabilize", "stabilize_report", "MIN_RIGID_SPREAD"]

#: Least spread of the rigid markers off their main line (second over first singular value of
#: their centred rest positions) for a frame's fit: below it, noise turns the head about that
#: line freely (3 markers 60 mm apart and 1 µm off a line fitted 73° for a true 40°). The
#: AnimFace forehead markers alone have 0.26.
MIN_RIGID_SPREAD = 0.05


def stabilize_report(
    take: Take, layout: MarkerLayout, *, neutral_frame: int = 0, reference=None
) -> tuple[Take, np.ndarray, StabilizeReport]:
    """Stabilise a take; also return a report with the per-frame residual.

    Parameters
    ----------
    take : Take
        Positions (F, m, 3) mm in capture space. Not changed.
    layout : MarkerLayout
        Its group ``rigid`` names at least 3 markers of the take.
    neutral_frame : int
        Row (0-based, not the file frame number) whose pose defines head space; it needs at
        least 3 valid rigid markers, not on a line. Negative values count from the end.
    reference : (k, 3) array, optional
        The rigid markers' positions (in the order of ``layout.rigid``, capture space, mm) that
        define head space instead of the neutral row: another take's neutral frame, so that the
        takes of one session share one head space (:func:`mimika.engine.retarget.retarget`'s
        ``neutral_take``). NaN rows are markers it lacks; it needs 3 or more, not on a line.
        ``neutral_frame`` is then only the report's.

    Returns
    -------
    take : Take
        The markers in head space. Frames with fewer than 3 valid rigid markers, or whose valid
        ones lie nearly on a line (``MIN_RIGID_SPREAD``), are all NaN.
    transforms : (F, 4, 4) float64
        Head transforms, head space -> capture space (column vectors, ``x' = R x + t``);
        NaN for failed frames.
    report : StabilizeReport
        ``residual (F,)`` mm RMS over the frame's valid rigid markers of ``|T_f r_0 - r_f|``.
    """
    rigid = layout.rigid
    if len(rigid) < 3:
        raise LayoutError(f"stabilisation needs >= 3 markers in the layout group 'rigid', got {list(rigid)}")
    missing = [lab for lab in rigid if lab not in take.labels]
    if missing:
        raise LayoutError(f"the take lacks the rigid markers {missing}{case_hint(missing, take.labels)}")
    F = take.n_frames
    check_whole(neutral_frame, name="neutral_frame (a row of the take)")
    if not -F <= int(neutral_frame) < F:
        raise RecordError(f"neutral_frame must be a row in [0, {F}), got {neutral_frame}")
    nf = int(neutral_frame) % F
    r = take.select(rigid)  # (F, k, 3)
    if reference is None:
        ref = r[nf]  # (k, 3)
        where = f"the neutral frame (row {nf})"
    else:
        try:
            ref = np.asarray(reference, dtype=np.float64)
        except (TypeError, ValueError):
            raise RecordError(f"reference must be the {len(rigid)} rigid markers' positions, numbers, got "
                              f"{type(reference).__name__}") from None
        if ref.shape != (len(rigid), 3):
            raise RecordError(f"reference must be the {len(rigid)} rigid markers' positions, shape ({len(rigid)}, 3), "
                              f"got {ref.shape}")
        where = "the reference"
    ref_ok = np.isfinite(ref).all(-1)
    if ref_ok.sum() < 3:
        raise RecordError(f"{where} needs >= 3 valid rigid markers, got {int(ref_ok.sum())}")
    valid = np.isfinite(r).all(-1) & ref_ok  # (F, k) pairs usable in each frame's fit
    spread = _line_spread(ref, valid)  # (F,)
    ref_spread = _line_spread(ref, ref_ok[None])[0]  # the reference pose itself (the neutral row's: spread[nf])
    if ref_spread < MIN_RIGID_SPREAD:
        raise RecordError(f"the rigid markers {list(rigid)} lie nearly on one line in "
                          f"{'the neutral frame' if reference is None else 'the reference'} (spread "
                          f"{ref_spread:.3f} of their length, expected >= {MIN_RIGID_SPREAD}): the head's rotation "
                          "about that line is not determined; add a rigid marker off the line")
    ok = (valid.sum(axis=1) >= 3) & (spread >= MIN_RIGID_SPREAD)  # (F,)
    T = np.full((F, 4, 4), np.nan)
    if ok.any():
        T[ok] = kabsch(np.broadcast_to(ref, (int(ok.sum()),) + ref.shape), r[ok])  # (F_ok, 4, 4)
    fit = apply_transforms(ref, np.where(ok[:, None, None], T, np.eye(4)))  # (F, k, 3) neutral carried to f
    sq = np.where(valid, ((fit - np.where(valid[..., None], r, 0.0)) ** 2).sum(-1), 0.0)  # (F, k)
    residual = np.full(F, np.nan)
    residual[ok] = np.sqrt(sq[ok].sum(axis=1) / valid[ok].sum(axis=1))
    head = np.full(take.positions.shape, np.nan)
    if ok.any():
        head[ok] = apply_transforms(take.positions[ok], invert_transforms(T[ok]))  # (F_ok, m, 3)
    report = StabilizeReport(tuple(rigid), nf, residual, ~ok, first_frame=take.first_frame)
    return take.replace(positions=head), T, report


def _line_spread(ref: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(F,) second over first singular value of each frame's valid rest rigid markers, centred:
    0 for points on a line, 1 for a round cluster (3 or more points; 0 with fewer)."""
    masks, inverse = np.unique(valid, axis=0, return_inverse=True)  # a few distinct masks, not F
    n = masks.sum(axis=1, keepdims=True)  # (u, 1)
    x = np.where(masks[..., None], ref, 0.0)  # (u, k, 3)
    mu = x.sum(axis=1) / np.maximum(n, 1)  # (u, 3)
    s = np.linalg.svd(np.where(masks[..., None], x - mu[:, None], 0.0), compute_uv=False)  # (u, 3)
    spread = np.where((n[:, 0] >= 3) & (s[:, 0] > 0), s[:, 1] / np.where(s[:, 0] > 0, s[:, 0], 1.0), 0.0)
    return spread[np.ravel(inverse)]


def stabilize(take: Take, layout: MarkerLayout, *, neutral_frame: int = 0, reference=None) -> tuple[Take, np.ndarray]:
    """Bring a take into head space (METHOD.md §10).

    Returns ``(take_in_head_space, transforms (F, 4, 4))``; see :func:`stabilize_report`.
    """
    head, T, _ = stabilize_report(take, layout, neutral_frame=neutral_frame, reference=reference)
    return head, T
