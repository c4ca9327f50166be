"""Markers still missing after gap filling, made usable for Eq. 8 (METHOD.md §10).

"A frame in which a marker is missing after filling gets that marker's displacement
interpolated from its neighbours for Eq. 8, never a zero displacement."  The neighbours are the
marker's neighbours in the rig's marker mesh; the interpolation weights are inverse rest
distances.  A marker whose neighbours are all missing too takes the displacement of the nearest
ring that has any (the fill spreads ring by ring); a frame with no visible marker at all stays
NaN, and the caller says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mimika.engine._checks import freeze_arrays
from mimika.engine.rig import Rig
from mimika.errors import RecordError

__all__ = ["MissingFill", "fill_missing_displacements"]


@dataclass(frozen=True, slots=True, eq=False)
class MissingFill:
    """What :func:`fill_missing_displacements` did.

    Attributes
    ----------
    filled : (F, m) bool, the samples whose displacement was interpolated
    unfilled : (F, m) bool, the samples left NaN (no visible marker in the frame)
    """

    filled: np.ndarray
    unfilled: np.ndarray

    def __post_init__(self) -> None:
        freeze_arrays(self, "filled", "unfilled")

    @property
    def n_filled(self) -> int:
        return int(self.filled.sum())

    @property
    def n_unfilled(self) -> int:
        return int(self.unfilled.sum())


def _neighbour_weights(rig: Rig) -> np.ndarray:
    """(m, m) inverse-rest-distance weights between markers joined by a marker-mesh edge."""
    m = rig.n_markers
    t = rig.triangles.astype(np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])  # (3T, 2)
    d = np.linalg.norm(rig.rest_markers[e[:, 0]] - rig.rest_markers[e[:, 1]], axis=1)
    W = np.zeros((m, m))
    w = 1.0 / np.maximum(d, 1e-9)
    W[e[:, 0], e[:, 1]] = w
    W[e[:, 1], e[:, 0]] = w
    return W


def fill_missing_displacements(rig: Rig, positions, /) -> tuple[np.ndarray, MissingFill]:
    """Give missing markers the displacement of their marker-mesh neighbours (METHOD.md §10).

    Parameters
    ----------
    rig : Rig
    positions : (F, m, 3) or (m, 3) float, mm, the rig's label order, head space; NaN = missing

    Returns
    -------
    positions : same shape, float64, with missing markers at ``rest + interpolated displacement``
    report : MissingFill
    """
    pos = np.asarray(positions, dtype=np.float64)
    single = pos.ndim == 2
    P = pos[None] if single else pos
    m = rig.n_markers
    if P.ndim != 3 or P.shape[1:] != (m, 3):
        raise RecordError(f"marker positions must be ({m}, 3) or (F, {m}, 3) in the rig's label order, got {pos.shape}")
    D = P - rig.rest_markers  # (F, m, 3)
    valid = np.isfinite(D).all(axis=-1)  # (F, m)
    missing0 = ~valid
    if not missing0.any():
        out = P.copy()
        rep = MissingFill(np.zeros(valid.shape, bool), np.zeros(valid.shape, bool))
        return (out[0] if single else out), rep
    W = _neighbour_weights(rig)  # (m, m)
    D = np.where(valid[..., None], D, 0.0)
    for _ in range(m):  # ring by ring; at most m rings
        todo = ~valid
        if not todo.any():
            break
        den = valid.astype(np.float64) @ W.T  # (F, m) weight of visible neighbours
        num = np.einsum("jk,fkc->fjc", W, D * valid[..., None])  # (F, m, 3)
        take = todo & (den > 0)
        if not take.any():
            break
        D = np.where(take[..., None], num / np.where(den > 0, den, 1.0)[..., None], D)
        valid = valid | take
    out = np.where(valid[..., None], rig.rest_markers + D, np.nan)
    rep = MissingFill(missing0 & valid, ~valid)
    return (out[0] if single else out), rep
