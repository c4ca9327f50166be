"""Marker positions on a mesh from files: a positions CSV, a vertex-id CSV or one frame of a take.

What :func:`mimika.engine.build_rig` takes as ``markers`` (a mapping label -> (3,) mm), as
``mimika rig --markers`` reads it (docs/rig.md).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from mimika.engine._checks import is_whole
from mimika.errors import RigError
from mimika.io._csvtext import is_number_text
from mimika.io.takes import read_take

__all__ = ["read_markers"]


def _read_take_frame(path: Path, frame: int | None) -> dict[str, np.ndarray]:
    take = read_take(path)
    if frame is not None and not is_whole(frame):
        raise RigError(f"{path}: the frame must be a whole frame number, got {frame!r}")
    f = take.first_frame if frame is None else int(frame)
    last = take.first_frame + take.n_frames - 1
    if not take.first_frame <= f <= last:
        raise RigError(f"{path}: the frame must lie in the take's frames {take.first_frame}:{last}, got {f}")
    pos = take.positions[f - take.first_frame]
    return {lab: pos[i] for i, lab in enumerate(take.labels)}


def read_markers(path, vertices=None, *, frame: int | None = None) -> dict[str, np.ndarray]:
    """Marker positions (mm) on a mesh, for :func:`mimika.engine.build_rig`: from a positions CSV
    ``label,x,y,z`` (mm, the mesh's space; header optional), a vertex-id CSV ``label,vertex`` (ids
    of the mesh as :func:`mimika.io.read_mesh` reads it), or a take (``.c3d``, or a take CSV with a
    ``Frame`` column: the positions of one frame, as they are).

    Parameters
    ----------
    path : path-like
    vertices : (n, 3) float, mm, the mesh as read; needed for a vertex-id CSV
    frame : int, optional, the take's file frame number (default its first frame)

    Returns
    -------
    dict label -> (3,) float64. A marker missing (NaN) in the chosen take frame is refused.
    """
    path = Path(path)
    if vertices is not None:
        try:
            vertices = np.asarray(vertices, dtype=np.float64)
        except (TypeError, ValueError):
            raise RigError("the mesh vertices must be an (n, 3) array of numbers, got a ragged or non-numeric list") from None
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise RigError(f"the mesh vertices must be (n, 3), got {vertices.shape}")
    if path.suffix.lower() == ".c3d":
        out = _read_take_frame(path, frame)
    else:
        try:
            with open(path, newline="", encoding="utf-8-sig") as fh:
                rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
        except UnicodeDecodeError as exc:
            raise RigError(f"{path}: expected a UTF-8 text marker CSV, got undecodable bytes at byte {exc.start}") from None
        if not rows:
            raise RigError(f"{path}: expected marker rows label,x,y,z or label,vertex, got an empty file")
        head = [c.strip().lower() for c in rows[0]]
        if head and head[0] == "frame":
            return _check_finite(path, _read_take_frame(path, frame))
        if frame is not None:
            raise RigError(f"{path}: a frame is for takes, got a marker CSV")
        body = rows[1:] if not all(is_number_text(c) for c in rows[0][1:]) else rows
        width = len(body[0]) if body else 0
        if width not in (2, 4) or any(len(r) != width for r in body):
            raise RigError(f"{path}: expected rows label,x,y,z (mm) or label,vertex, got rows of {sorted({len(r) for r in body})} columns")
        out = {}
        if width == 2 and vertices is None:
            raise RigError(f"{path}: a label,vertex CSV needs the mesh's vertices, got none")
        n = 0 if vertices is None else len(vertices)
        for i, r in enumerate(body, start=2 if body is not rows else 1):
            lab = r[0].strip()
            if not lab:
                raise RigError(f"{path}: line {i}: expected a marker label in the first cell, got an empty one")
            if lab in out:
                raise RigError(f"{path}: line {i}: marker {lab!r} appears twice")
            try:
                vals = [float(c) for c in r[1:]] if width == 4 else int(r[1])
            except ValueError:
                want = "x,y,z numbers" if width == 4 else "an integer vertex id"
                raise RigError(f"{path}: line {i}: expected {want} after the label, got {r[1:]}") from None
            if width == 4:
                out[lab] = np.array(vals, dtype=np.float64)
            else:
                if not 0 <= vals < n:  # a RigError of its own, outside the parse's except
                    raise RigError(f"{path}: line {i}: vertex of {lab!r} must lie in 0..{n - 1}, got {vals}")
                out[lab] = np.asarray(vertices[vals], dtype=np.float64).copy()
    return _check_finite(path, out)


def _check_finite(path, markers: dict) -> dict:
    bad = sorted(lab for lab, p in markers.items() if not np.isfinite(p).all())
    if bad:
        raise RigError(f"{path}: markers must have finite positions, got missing, NaN or infinite values for {bad}")
    return markers
