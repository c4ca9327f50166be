"""Where a deformation folds: faces turned over against their rest orientation (a QC measure).

A face is *turned over* in a frame when its deformed normal points against its rest normal
(``n_frame . n_rest < 0``). Measured in head space, so head motion does not count. The measure
is the faces' rest area, so it does not depend on how finely a region is meshed. docs/rig.md
("Known limits: the mouth, closed eyes and the body") says where and why a rig folds; ``mimika render``
and the job report print the worst frame, so a TD knows which frames to look at.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mimika.engine._checks import check_whole, freeze_arrays, index_array
from mimika.engine.deform import iter_deform
from mimika.engine.rig import Rig
from mimika.errors import RecordError

__all__ = ["Folds", "turned_faces", "FOLD_REPORT_MM2"]

#: A frame counts as folded in reports when more than this rest area (mm²) is turned over:
#: about a 1 cm square, well above the slivers a closed lip seam turns in most frames.
FOLD_REPORT_MM2 = 100.0


@dataclass(frozen=True, eq=False)
class Folds:
    """Faces turned over, per frame and per face (:func:`turned_faces`).

    Attributes
    ----------
    area : (F,) float64, mm²
        Rest area of the faces turned over in each frame. A face with a missing (NaN) vertex in
        a frame is not judged in that frame; a frame in which no face that can move is judged
        (every one has a missing vertex) is NaN, not 0.
    frames : (f,) int64
        For each mesh face, in how many frames it is turned over.
    frame_numbers : (F,) int64
        The file frame number of each row of ``area``.
    """

    area: np.ndarray
    frames: np.ndarray
    frame_numbers: np.ndarray

    def __post_init__(self) -> None:
        freeze_arrays(self, "area", "frames", "frame_numbers")

    @property
    def worst(self) -> tuple[int, float]:
        """(file frame number, mm²) of the frame with the most turned-over area: the first of the
        frames that tie with it (the same faces turned, equal but for float rounding). Frames
        that could not be judged (NaN) are passed over; with none judged, the first frame and NaN."""
        if not self.area.size:
            return 0, 0.0
        if np.isnan(self.area).all():
            return int(self.frame_numbers[0]), float("nan")
        top = float(np.nanmax(self.area))
        k = int(np.flatnonzero(self.area >= top * (1.0 - 1e-9))[0])
        return int(self.frame_numbers[k]), float(self.area[k])

    @property
    def not_judged(self) -> int:
        """How many frames could not be judged (NaN in :attr:`area`)."""
        return int(np.isnan(self.area).sum())

    def frames_over(self, threshold: float = FOLD_REPORT_MM2) -> int:
        """How many frames turn more than ``threshold`` mm² of rest area over."""
        return int((self.area > threshold).sum())

    def lines(self, *, threshold: float = FOLD_REPORT_MM2) -> list[str]:
        """One line for a summary: the worst frame and how many frames pass ``threshold``."""
        if self.area.size and self.not_judged == len(self.area):
            return [f"folds: none of the {len(self.area)} frames could be judged (every face that can move has a "
                    "missing vertex in each)"]
        frame, mm2 = self.worst
        over = self.frames_over(threshold)
        unjudged = (f"; {self.not_judged} frame{'s' * (self.not_judged != 1)} not judged (missing markers)"
                    if self.not_judged else "")
        return [f"folds: faces turned over in head space, worst frame {frame} ({mm2:.0f} mm² of rest area); "
                f"{over} of {len(self.area)} frames over {threshold:g} mm²{unjudged} (docs/rig.md, Known limits)"]


def turned_faces(rig: Rig, positions, /, *, frame_numbers=None, chunk: int | None = None) -> Folds:
    """Faces of ``rig``'s mesh turned over by Eq. 8 in each frame of head-space ``positions``.

    Parameters
    ----------
    rig : Rig
    positions : (F, m, 3) or (m, 3) float, mm, head space, in ``rig.labels`` order
    frame_numbers : (F,) int, optional
        File frame number of each row (for :attr:`Folds.worst`); default 0, 1, 2, ...
    chunk : int, optional
        Frames deformed at once; default about 128k face-frames per chunk.

    Returns
    -------
    Folds
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim == 2:
        pos = pos[None]
    if pos.ndim != 3 or pos.shape[1:] != (rig.n_markers, 3):
        raise RecordError(f"positions must be (F, {rig.n_markers}, 3) in the rig's label order, got {pos.shape}")
    if chunk is not None:
        check_whole(chunk, name="chunk")
    if frame_numbers is None:
        numbers = np.arange(len(pos))
    else:
        numbers = index_array(frame_numbers, name="frame_numbers")
    if numbers.shape != (len(pos),):
        raise RecordError(f"frame_numbers must be ({len(pos)},), got {numbers.shape}")
    f = np.asarray(rig.faces, dtype=np.int64)
    v0 = rig.vertices
    rest = np.cross(v0[f[:, 1]] - v0[f[:, 0]], v0[f[:, 2]] - v0[f[:, 0]])  # (faces, 3), |.| = 2 area
    area = 0.5 * np.linalg.norm(rest, axis=1)
    active = np.flatnonzero(~rig.static[f].all(axis=1))  # a face of static vertices never moves
    fa, ra, aa = f[active], rest[active], area[active]
    per_frame = np.zeros(len(pos))
    per_face = np.zeros(len(f), dtype=np.int64)
    # about 128k face-frames per chunk: each (c, faces) array stays in cache (measured fastest)
    step = max(int(chunk), 1) if chunk is not None else int(np.clip((1 << 17) // max(len(fa), 1), 1, 256))
    for f0, v in iter_deform(rig, pos, chunk=step):  # chunks of frames, vectorised inside
        x, y, z = (v[:, :, k] for k in range(3))  # (c, n) each
        # edges from corner 0, one coordinate at a time: (c, active faces) arrays, no (.., 3) temporaries
        ax, ay, az = x[:, fa[:, 0]], y[:, fa[:, 0]], z[:, fa[:, 0]]
        ux, uy, uz = x[:, fa[:, 1]] - ax, y[:, fa[:, 1]] - ay, z[:, fa[:, 1]] - az
        wx, wy, wz = x[:, fa[:, 2]] - ax, y[:, fa[:, 2]] - ay, z[:, fa[:, 2]] - az
        dot = (uy * wz - uz * wy) * ra[:, 0] + (uz * wx - ux * wz) * ra[:, 1] + (ux * wy - uy * wx) * ra[:, 2]
        turned = dot < 0  # NaN compares False: a face with a missing vertex is not judged
        per_frame[f0 : f0 + len(v)] = turned @ aa
        if len(fa):
            per_frame[f0 : f0 + len(v)][np.isnan(dot).all(axis=1)] = np.nan  # nothing judged: not 0
        per_face[active] += turned.sum(axis=0)
    return Folds(per_frame, per_face, numbers)
