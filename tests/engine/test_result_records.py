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

import copy
import json
import pickle

import numpy as np
import pytest

from mimika.engine import (ExampleShapes, MarkerLayout, Rig, deform, detect_fiducials, explain_triangulation, fill_gaps,
                           fill_missing_displacements, retarget, stabilize_report, turned_faces)
from mimika.engine.folds import Folds
from mimika.engine.jaw import fit_jaw
from mimika.engine.solve import ShapeCurves, solve_shapes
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
    yield "JawMotion", fit_jaw(rig, pos, layout.groups["jaw"]), ("pivot", "transforms", "angles", "translation", "residual",
                                                                "visible")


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
    assert len(seen) == 7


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


# ---------------------------------------------------------------------------- read-only mappings
# A frozen dataclass refuses ``rig.provenance = ...`` but, before, not
# ``rig.provenance["parameters"]["falloff"] = 3``: a plain dict inside the record, which a later
# ``rig.save``, a USD export or a job's report read. Now each record's mapping (nested tables
# and lists too) refuses every edit with a TypeError.

def _mappings(run):
    """(name, mapping) for every mapping a frozen engine record hands out."""
    take, layout, head, template, r = run
    rig = r.rig
    shapes = ExampleShapes(rig.vertices, np.stack([rig.vertices * 0.01, -rig.vertices * 0.01]), ("up", "down"))
    curves = solve_shapes(rig, shapes, r.take.select(rig.labels)[:5], shape_bounds={"up": (-1.0, 2.0)})
    yield "MarkerLayout.groups", layout.groups
    yield "MarkerLayout.fiducials", layout.fiducials
    yield "Rig.provenance", rig.provenance
    yield "Retarget.report", r.report
    yield "ShapeCurves.parameters", curves.parameters
    yield "ShapeCurves.solver", curves.solver
    yield "JawMotion.summary", fit_jaw(rig, r.take.select(rig.labels), layout.groups["jaw"]).summary


def _nested(value):
    """Every dict and list inside ``value``, itself first."""
    if isinstance(value, (dict, list)):
        yield value
        for v in (value.values() if isinstance(value, dict) else value):
            yield from _nested(v)


def _edits(container):
    """Each way to change ``container`` in place."""
    if isinstance(container, dict):
        k = next(iter(container), "k")
        return [lambda: container.__setitem__(k, 3), lambda: container.__setitem__("new", 3),
                lambda: container.__delitem__(k), lambda: container.update(new=3), lambda: container.pop(k),
                lambda: container.popitem(), lambda: container.setdefault("new", 3), lambda: container.clear(),
                lambda: container.__ior__({"new": 3})]
    return [lambda: container.__setitem__(0, 3), lambda: container.__delitem__(0), lambda: container.append(3),
            lambda: container.extend([3]), lambda: container.insert(0, 3), lambda: container.pop(),
            lambda: container.remove(container[0] if container else 3), lambda: container.clear(),
            lambda: container.sort(), lambda: container.reverse(), lambda: container.__iadd__([3]),
            lambda: container.__imul__(2)]


def test_every_mapping_a_record_hands_out_is_read_only_nested_values_too(run):
    seen, lists = set(), 0
    for name, mapping in _mappings(run):
        seen.add(name)
        assert isinstance(mapping, dict) and mapping, name
        before = json.dumps(mapping, sort_keys=True)
        for inner in _nested(mapping):
            lists += isinstance(inner, list)
            for edit in _edits(inner):
                with pytest.raises(TypeError, match="read-only"):
                    edit()
        assert json.dumps(mapping, sort_keys=True) == before, name
    assert len(seen) == 7 and lists  # the reports' lists were reached too


def test_the_users_edits_of_a_rig_and_a_retarget_are_refused(run, tmp_path):
    *_, layout, _, _, r = run
    rig = r.rig
    rig.save(tmp_path / "a.npz")
    with pytest.raises(TypeError, match="read-only"):
        rig.provenance["parameters"]["falloff"] = 3.0
    with pytest.raises(TypeError, match="read-only"):
        layout.groups["rigid"] = ("Chin",)
    with pytest.raises(TypeError, match="read-only"):
        r.report["fiducials_shared"].append("nasion")
    rig.save(tmp_path / "b.npz")  # the saved rig is the one built
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    own = rig.provenance.copy()  # the way to edit: a copy of one's own, nested tables too
    own["parameters"]["falloff"] = 3.0
    assert type(own) is dict and type(own["parameters"]) is dict
    assert rig.provenance["parameters"]["falloff"] != 3.0


@pytest.mark.parametrize("indent", [None, 2])
def test_the_read_only_mappings_write_the_same_json_as_plain_ones(run, indent):
    for name, mapping in _mappings(run):
        plain = mapping.copy()  # the same values in plain dicts and lists
        assert type(plain) is dict and mapping == plain and plain == mapping, name
        assert json.dumps(mapping, indent=indent, sort_keys=True) == json.dumps(plain, indent=indent, sort_keys=True), name
        assert json.dumps(mapping, indent=indent) == json.dumps(plain, indent=indent), name  # the key order is kept
        if not name.startswith("MarkerLayout"):  # what is written to JSON files reads back equal (groups hold tuples)
            assert json.loads(json.dumps(mapping)) == mapping, name


def test_a_rigs_provenance_survives_save_and_load_and_pickle(run, tmp_path):
    *_, r = run
    rig = r.rig
    back = Rig.load(rig.save(tmp_path / "r.npz"))
    assert back.provenance == rig.provenance
    assert json.dumps(back.provenance, sort_keys=True) == json.dumps(rig.provenance, sort_keys=True)
    again = pickle.loads(pickle.dumps(rig.provenance))
    assert again == rig.provenance
    for value in (again, copy.deepcopy(rig.provenance)):
        with pytest.raises(TypeError, match="read-only"):
            value["parameters"]["falloff"] = 3.0


def test_a_record_keeps_its_mappings_when_the_callers_dict_changes():
    groups = {"rigid": ["a", "b", "c"], "lips": ["a"]}
    fids = {"a": "pronasale"}
    layout = MarkerLayout(("a", "b", "c"), fids, groups)
    groups["rigid"].append("d")
    groups["brows"] = ["b"]
    fids["b"] = "nasion"
    assert layout.groups == {"rigid": ("a", "b", "c"), "lips": ("a",)} and layout.fiducials == {"a": "pronasale"}
    params = {"ridge": 0.1, "shape_bounds": {"x": [0.0, 2.0]}}
    curves = ShapeCurves(("x",), np.zeros((2, 1)), np.zeros(2), np.ones(2, dtype=np.int64), parameters=params)
    params["shape_bounds"]["x"][1] = 5.0
    assert curves.parameters["shape_bounds"] == {"x": [0.0, 2.0]}
