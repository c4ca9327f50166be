"""The engine's result records are frozen with read-only arrays, as Take and Rig are (METHOD.md §1:
"plain data, immutable after construction"): an edit through a record's array is refused, and a
record does not change when the caller later edits the array it was made from.

Before, Retarget (head_transforms, jacobians, gains), StabilizeReport, Folds, MissingFill,
FiducialDetection.rotation and TriangulationReport.triangles handed out writeable arrays, so
``T = r.head_transforms; T[:, :3, 3] -= origin`` silently changed what a later
``write_skel(path, r.rig, r)`` exported; and ``rig.weight_matrix.data *= 2`` changed what
``deform`` computes while ``rig.weights`` said otherwise.
"""

from __future__ import annotations

import numpy as np
import pytest

from mimika.engine import (deform, detect_fiducials, explain_triangulation, fill_gaps, fill_missing_displacements, retarget,
                           stabilize_report, turned_faces)
from mimika.engine.folds import Folds
from mimika.io import load_fiducial_template, read_layout, read_mesh, read_take

FRAMES = 60


@pytest.fixture(scope="module")
def run(animface_dir, layout_path, head_path):
    take = read_take(animface_dir / "Jaw.c3d")
    take = take.replace(positions=take.positions[:FRAMES],
                        residuals=None if take.residuals is None else take.residuals[:FRAMES])
    layout = read_layout(layout_path)
    head = read_mesh(head_path)
    template = load_fiducial_template()
    r = retarget(fill_gaps(take, layout), layout, head, template=template)
    return take, layout, head, template, r


def _records(run):
    take, layout, head, template, r = run
    rig = r.rig
    pos = r.take.select(rig.labels)
    gappy = pos.copy()
    gappy[5, 3] = np.nan
    yield "Retarget", r, ("head_transforms", "jacobians", "gains")
    yield "StabilizeReport", stabilize_report(take, layout)[2], ("residual", "failed")
    yield "Folds", turned_faces(rig, pos[:10]), ("area", "frames", "frame_numbers")
    yield "MissingFill", fill_missing_displacements(rig, gappy)[1], ("filled", "unfilled")
    yield "FiducialDetection", detect_fiducials(head, template), ("rotation",)
    yield "TriangulationReport", explain_triangulation(rig.rest_markers, rig.labels, layout, mesh=(rig.vertices, rig.faces)), \
        ("triangles",)


def test_result_records_hold_read_only_arrays(run):
    seen = set()
    for name, record, fields in _records(run):
        seen.add(name)
        for f in fields:
            a = getattr(record, f)
            assert isinstance(a, np.ndarray) and a.size, (name, f)
            assert not a.flags.writeable, f"{name}.{f} is writeable"
            with pytest.raises(ValueError, match="read-only"):
                a.reshape(-1)[0] = a.reshape(-1)[0]
    assert len(seen) == 6


def test_a_record_keeps_its_values_when_the_callers_array_changes():
    area = np.array([0.0, 150.0, 20.0])
    per_face = np.array([0, 2, 1])
    numbers = np.array([1, 2, 3])
    folds = Folds(area, per_face, numbers)
    area[:] = 0.0  # the caller reuses its buffer
    numbers += 100
    np.testing.assert_allclose(folds.area, [0.0, 150.0, 20.0])
    assert folds.worst == (2, 150.0)


def test_the_retargets_head_transforms_cannot_be_edited_through_it(run):
    *_, r = run
    before = r.head_transforms.copy()
    with pytest.raises(ValueError, match="read-only"):
        r.head_transforms[:, :3, 3] -= 10.0  # what a pipeline moving the head to an origin would do in place
    np.testing.assert_array_equal(r.head_transforms, before)
    moved = r.head_transforms.copy()  # the way to do it: a copy of one's own
    moved[:, :3, 3] -= 10.0
    np.testing.assert_allclose(moved[:, :3, 3], before[:, :3, 3] - 10.0)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_the_rigs_cached_weight_matrix_is_read_only(run, dtype):
    *_, r = run
    rig = r.rig
    pos = r.take.select(rig.labels)[:4]
    want = deform(rig, pos, dtype=dtype)
    W = rig.weight_matrix if dtype == np.float64 else rig.weight_matrix32
    for a in (W.data, W.indices, W.indptr):
        with pytest.raises(ValueError, match="read-only"):
            a[0] = a[0]
    with pytest.raises(ValueError, match="read-only"):
        W.data *= 2.0
    np.testing.assert_array_equal(deform(rig, pos, dtype=dtype), want)
    own = rig.weight_matrix_as(dtype)  # a copy to edit
    own.data *= 2.0
    np.testing.assert_allclose((own @ (pos[0] - rig.rest_markers)) + rig.vertices, 2 * want[0] - rig.vertices,
                               rtol=0, atol=1e-3 if dtype == np.float32 else 1e-9)
