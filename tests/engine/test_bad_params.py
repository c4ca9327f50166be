"""Whole-number and label parameters of the engine's public API: NaN, infinities, fractions,
strings and None are refused in one line with a MimikaError, never a raw ValueError from
``int(nan)``, an OverflowError, a MemoryError or a silent truncation (found by a fuzz of the API)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import trimesh

from mimika.engine import MarkerLayout, Take, build_rig, fill_gaps, lowpass, resample, stabilize
from mimika.engine.falloff import smooth_weights
from mimika.engine.filters import check_resample_rate
from mimika.errors import MimikaError, RecordError

LABELS = ("R1", "R2", "R3", "X")
REST = np.array([[0.0, 0, 0], [60, 0, 0], [30, 40, 0], [30, 10, 30]])


@pytest.fixture
def take():
    rng = np.random.default_rng(0)
    return Take(LABELS, REST + rng.normal(0, 0.1, (20, 4, 3)), 60.0)


@pytest.fixture
def layout():
    return MarkerLayout(LABELS, groups={"rigid": LABELS[:3]})


BAD_WHOLE = [float("nan"), float("inf"), 2.5, "3", None]


@pytest.mark.parametrize("bad", BAD_WHOLE)
def test_gap_fill_counts(take, layout, bad):
    for kw in ({"neighbours": bad}, {"context": bad}, *([{"max_gap_frames": bad}] if bad is not None else [])):
        with pytest.raises(RecordError):
            fill_gaps(take, layout, **kw)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 1e308, "0.2", None, -1.0])
def test_gap_fill_seconds(take, layout, bad):
    with pytest.raises(RecordError, match="max_gap must be a non-negative number of seconds"):
        fill_gaps(take, layout, max_gap=bad)


@pytest.mark.parametrize("bad", BAD_WHOLE)
def test_filter_order_neutral_frame_and_smoothing(take, layout, bad):
    with pytest.raises(RecordError, match="filter order"):
        lowpass(take, 10.0, order=bad)
    with pytest.raises(RecordError, match="neutral_frame"):
        stabilize(take, layout, neutral_frame=bad)
    infl, w = np.zeros((3, 6), np.int32), np.eye(3, 6, dtype=np.float32)
    with pytest.raises(MimikaError, match="smooth_iterations"):
        smooth_weights(np.array([[0, 1, 2]]), infl, w, np.ones(3, bool), np.zeros(3, bool), bad)


@pytest.mark.parametrize("bad", BAD_WHOLE)
def test_take_first_frame(bad):
    with pytest.raises(RecordError, match="first_frame must be a whole frame number"):
        Take(LABELS, REST[None], 60.0, first_frame=bad)


@pytest.mark.parametrize("rate", [1e9, 1e15, 1e300])
def test_resample_refuses_an_absurd_rate_before_allocating(take, rate):
    with pytest.raises(RecordError, match="rate must be at most 16x"):
        resample(take, rate)


def test_resample_refuses_a_rate_that_keeps_one_frame(take):
    """A rate below (frames - 1) / duration would leave one frame of a take of many (mimika clean
    --rate 1e-9 wrote a one-frame take); the lowest rate that keeps two passes."""
    low = take.rate / (take.n_frames - 1)
    for rate in (1e-9, low * 0.99):
        with pytest.raises(RecordError, match=r"rate must keep at least two of the take's \d+ frames"):
            resample(take, rate)
    assert resample(take, low).n_frames == 2


@pytest.mark.parametrize("rate", [60.0, 59.94, 120.0, 29.97])
def test_the_lowest_rate_an_error_names_is_one_that_passes(rate):
    """The rate the one-frame error asks for, read back from it, is not refused itself (at 60 Hz
    and 14 frames it said 'at least 4.61538 Hz, got 4.61538': 4.615384... rounded down)."""
    for n in range(2, 400):
        t = Take(LABELS, np.zeros((n, len(LABELS), 3)), rate)
        with pytest.raises(RecordError) as exc:
            check_resample_rate(t, rate / n / 2)
        shown = float(re.search(r"at least ([0-9.e+-]+) Hz, got", str(exc.value)).group(1))
        check_resample_rate(t, shown)
        assert resample(t, shown).n_frames == 2


def test_integer_fields_refuse_fractions_instead_of_truncating():
    from mimika.engine import Fiducials, validate_triangulation

    with pytest.raises(MimikaError, match="whole numbers"):
        validate_triangulation([[0.2, 1.9, 3.5]], LABELS)
    with pytest.raises(MimikaError, match="triangles must be whole numbers"):
        sphere = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
        build_rig(sphere, {lab: sphere.vertices[i] for lab, i in zip(LABELS, (0, 1, 2, 3))}, MarkerLayout(LABELS),
                  triangles=[[0.5, 1, 2]])
    with pytest.raises(RecordError, match="whole numbers"):
        Fiducials(("pronasale",), [[0.0, 0, 0]], faces=[1.5])
    # whole floats are still fine
    np.testing.assert_array_equal(validate_triangulation([[0.0, 1.0, 2.0]], LABELS), [[0, 1, 2]])


def test_labels_given_as_one_string_are_refused():
    with pytest.raises(RecordError, match="one string 'R1R2'"):
        Take("R1R2", np.zeros((1, 4, 3)), 60.0)
    with pytest.raises(MimikaError):
        MarkerLayout("ABC")


def test_two_markers_on_one_vertex_are_refused_by_name():
    """A copy-pasted marker used to build a rig in which one of the two drives nothing."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    markers = {lab: sphere.vertices[i] for lab, i in zip(LABELS, (0, 1, 2, 3))}
    markers["X"] = markers["R1"] + 0.01
    with pytest.raises(MimikaError, match=r"'R1' and 'X' both nearest vertex 0 \(0.02 mm apart\)"):
        build_rig(sphere, markers, MarkerLayout(LABELS))


def test_a_mesh_whose_every_vertex_is_a_marker_or_on_a_path_builds():
    """The graph method had no free vertex left (every one on a marker path) and raised IndexError."""
    v = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [10, 10, 0]])
    quad = trimesh.Trimesh(v, np.array([[0, 1, 2], [1, 3, 2]]), process=False)
    labels = ("a", "b", "c", "d")
    rig = build_rig(quad, dict(zip(labels, v)), MarkerLayout(labels))
    assert rig.expressive.all()
    np.testing.assert_allclose(rig.weight_matrix.toarray(), np.eye(4), atol=1e-6)  # each vertex its marker


def test_singular_systems_are_named_not_raised_from_linalg():
    from mimika.engine import FiducialWarp
    from mimika.errors import RetargetError

    src = np.array([[0.0, 0, 0], [0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]])
    with pytest.raises(RetargetError, match="source fiducials 0 and 1 are at one point"):
        FiducialWarp(src, src + 1.0)
    from _rigdata import curved_grid, jittered_markers

    v, f = curved_grid(30, 30)
    ids = jittered_markers(v, 4, 100.0, 0.0, np.random.default_rng(0))
    labels = tuple(f"M{i}" for i in range(len(ids)))
    grid = trimesh.Trimesh(v, f, process=False)
    with pytest.raises(MimikaError, match="lam_affine 1e-300 is too small"):
        build_rig(grid, dict(zip(labels, v[ids])), MarkerLayout(labels), lam_affine=1e-300)


def test_graph_helpers_refuse_wrong_shapes_and_indices_instead_of_reshaping():
    from mimika.engine import edge_graph, nearest_vertices, point_triangle_closest, shortest_paths

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=50.0)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    with pytest.raises(MimikaError, match=r"needs \(m, 3\) points, got shape \(6, 2\)"):
        nearest_vertices(v, np.arange(12.0).reshape(6, 2))  # used to become 4 bogus 3-D points
    with pytest.raises(MimikaError, match="finite points"):
        nearest_vertices(v, [[np.nan, 0, 0]])
    np.testing.assert_array_equal(nearest_vertices(v, v[7]), [7])  # one (3,) point is fine
    G = edge_graph(v, f)
    with pytest.raises(MimikaError, match=r"\(k, 2\) vertex indices, got shape \(2, 3\)"):
        shortest_paths(G, [[0, 1, 2], [3, 4, 5]])  # used to pair (0,1), (2,3), (4,5)
    with pytest.raises(MimikaError, match="must index the graph's"):
        shortest_paths(G, [[0, -1]])
    with pytest.raises(MimikaError, match="whole numbers"):
        shortest_paths(G, [[0.5, 3.7]])
    with pytest.raises(MimikaError, match="point_triangle_closest needs"):
        point_triangle_closest(np.zeros((2, 3)), np.zeros((3, 3, 3)))


def test_record_helpers_refuse_bad_indices_weights_and_matrices():
    from mimika.engine import ExampleShapes, invert_transforms, kabsch

    shapes = ExampleShapes(REST, np.stack([REST * 0 + 1.0, REST * 0 + 2.0]), ("a", "b"))
    assert shapes.subset([1]).names == ("b",) and shapes.subset(np.array([True, False])).names == ("a",)
    for bad, match in (([5], r"lie in \[-2, 2\)"), ([], "non-empty"), (np.array([True]), r"mask must be \(2,\)"),
                       (np.array([False, False]), "at least one shape"), (1, "1-D list")):
        with pytest.raises(RecordError, match=match):
            shapes.subset(bad)
    with pytest.raises(RecordError, match="finite and >= 0"):
        kabsch(REST, REST, weights=[-1.0, 1, 1, 1])
    with pytest.raises(RecordError, match=r"must broadcast to \(F, k\) = \(1, 4\)"):
        kabsch(REST, REST, weights=[1.0, 1])
    np.testing.assert_allclose(kabsch(REST, REST, weights=2.0), np.eye(4), atol=1e-12)  # a scalar broadcasts
    with pytest.raises(RecordError, match="invertible"):
        invert_transforms(np.zeros((4, 4)))
    with pytest.raises(RecordError, match=r"\(\.\.\., 4, 4\), got \(3, 3\)"):
        invert_transforms(np.eye(3))


@pytest.mark.parametrize("bad", [float("nan"), -1.0, "2"])
def test_thresholds_cannot_be_switched_off_by_nan(bad):
    """Every comparison with NaN is False: a NaN threshold used to drop its rule without a word."""
    from mimika.engine import (
        check_fiducials,
        intersect_lines,
        paraboloid_curvature,
        place_markers,
        triangulate_markers,
    )
    from mimika.engine import Fiducials

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=50.0)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    pos = v[[0, 1, 2, 3]]
    for kw in ("max_edge_factor", "min_angle_deg", "max_gap"):
        with pytest.raises(MimikaError, match=kw):
            triangulate_markers(pos, LABELS, **{kw: bad})
    with pytest.raises(MimikaError, match="relative placement tolerance"):
        place_markers(v, f, pos, relative=bad)
    with pytest.raises(MimikaError, match="max_distance"):
        intersect_lines(v, f, pos, pos, max_distance=bad)
    with pytest.raises(MimikaError, match="curvature radius"):
        paraboloid_curvature(v, f, radius=bad)
    with pytest.raises(MimikaError, match="fiducial check scale"):
        check_fiducials(Fiducials(("pronasale",), [[0.0, 0, 0]]), scale=bad)


def test_inf_switches_a_rule_off_where_that_means_something_and_not_elsewhere():
    from mimika.engine import Fiducials, check_fiducials, intersect_lines, paraboloid_curvature, triangulate_markers

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=50.0)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    pos = v[[0, 1, 2, 3]] * 1.0
    strict = triangulate_markers(pos, LABELS, max_gap=0.35)
    loose = triangulate_markers(pos, LABELS, max_edge_factor=np.inf, max_gap=np.inf)
    assert len(loose) >= len(strict)
    intersect_lines(v, f, pos, pos, max_distance=np.inf)
    with pytest.raises(MimikaError, match="curvature radius"):
        paraboloid_curvature(v, f, radius=np.inf)
    with pytest.raises(MimikaError, match="fiducial check scale"):
        check_fiducials(Fiducials(("pronasale",), [[0.0, 0, 0]]), scale=np.inf)


def test_zero_d_arrays_are_numbers_as_np_load_gives_them(take, layout):
    """``z["first_frame"]`` of an npz is a 0-d array: it must pass where the number would."""
    assert Take(LABELS, REST[None], 60.0, first_frame=np.array(5)).first_frame == 5
    fill_gaps(take, layout, neighbours=np.array(3), max_gap=np.array(0.2))
    lowpass(take, 10.0, order=np.array(2))
    stabilize(take, layout, neutral_frame=np.array(0))
    with pytest.raises(RecordError, match=r"neutral_frame \(a row of the take\) must be a whole number, got '3'"):
        stabilize(take, layout, neutral_frame="3")


def test_ragged_positions_are_one_clear_error():
    with pytest.raises(RecordError, match="positions must be numeric"):
        Take(LABELS, [[[0, 0, 0], [1, 1]]], 60.0)


def test_layout_groups_and_separations_given_as_strings_are_refused():
    with pytest.raises(MimikaError, match="group 'rigid' must list marker labels, got one string 'R1R2R3'"):
        MarkerLayout(LABELS, groups={"rigid": "R1R2R3"})
    with pytest.raises(MimikaError, match="each separation must be a pair of group names, got 'ab'"):
        MarkerLayout(LABELS, groups={"a": ("R1",), "b": ("R2",)}, separations=("ab",))
    with pytest.raises(MimikaError, match="groups must map names"):
        MarkerLayout(LABELS, groups=[1, 2])


def test_retarget_refuses_misnamed_or_mistyped_arguments_before_any_work():
    from mimika.engine import retarget
    from mimika.errors import RetargetError

    take = Take(LABELS, REST[None], 60.0)
    layout = MarkerLayout(LABELS)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=50.0)
    for kw, match in (({"rig_params": {"lam_fitt": 1.0}}, r"build_rig keywords .* got \['lam_fitt'\]"),
                      ({"rig_params": [1]}, "rig_params must be a mapping"),
                      ({"gains": [1, 2]}, "gains must map group names"),
                      ({"placement_tolerance": "x"}, "placement_tolerance")):
        with pytest.raises(RetargetError, match=match):
            retarget(take, layout, sphere, **kw)
    with pytest.raises(RetargetError, match="take must be a Take"):
        retarget(REST[None], layout, sphere)
    with pytest.raises(RetargetError, match="target_mesh must be a trimesh"):
        retarget(take, layout, (sphere.vertices, sphere.faces))


def test_geometry_parameters_refuse_nan_and_wrong_shapes():
    from mimika.engine import FiducialWarp, closest_points, preprocess_mesh, triangulate_markers
    from mimika.errors import MeshFormatError, RetargetError, TriangulationError

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=50.0)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    with pytest.raises(RecordError, match=r"k \(faces per point\) must be a whole number"):
        closest_points(v, f, v[:2], k=float("nan"))
    # squared distances overflow: the centroid trees found no face (an IndexError before)
    with pytest.raises(RecordError, match=r"markers must lie within 1e\+150 mm of the origin .* up to 1e\+300 mm"):
        closest_points(v, f, [[1e300, 0, 0]], name="markers")
    with pytest.raises(RecordError, match=r"mesh vertices must lie within 1e\+150 mm"):
        closest_points(v * 1e200, f, v[:2])
    assert closest_points(v, f, [[1e150, 0, 0]])[1][0] >= 0  # at the bound: a face
    with pytest.raises(TriangulationError, match="facing must be a finite non-zero 3-vector"):
        triangulate_markers(v[[0, 1, 2, 3]], LABELS, facing=[0, 1])
    for kw in ({"border_rings": float("nan")}, {"max_passes": float("nan")}, {"max_passes": -1}):
        with pytest.raises(MeshFormatError, match=next(iter(kw))):
            preprocess_mesh(sphere, **kw)
    src = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10], [5, 5, 5]])
    warp = FiducialWarp(src, src * 1.1)
    with pytest.raises(RetargetError, match=r"Jacobian points must be \(q, 3\)"):
        warp.jacobian(np.zeros(3))
    with pytest.raises(RetargetError, match="Jacobian step"):
        warp.jacobian(np.zeros((1, 3)), step=0.0)  # used to give all NaN
    np.testing.assert_allclose(warp.jacobian(np.ones((1, 3))), 1.1 * np.eye(3)[None], atol=1e-6)


def test_complex_or_text_positions_are_refused_not_cast():
    """numpy casts complex to real with only a ComplexWarning and drops the imaginary part."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    markers = {lab: sphere.vertices[i] for lab, i in zip(LABELS, (0, 1, 2, 3))}
    for bad in (["a", "b", "c"], np.array([1 + 1j, 0, 0])):
        with pytest.raises(MimikaError, match="marker 'R1' must be a finite \\(3,\\) position"):
            build_rig(sphere, {**markers, "R1": bad}, MarkerLayout(LABELS))
    v = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [10, 10, 0]])
    quad = trimesh.Trimesh(v, np.array([[0, 1, 2], [1, 3, 2]]), process=False)
    rig = build_rig(quad, dict(zip(LABELS, v)), MarkerLayout(LABELS))
    from mimika.engine import deform

    with pytest.raises(RecordError, match="real numbers, got complex"):
        deform(rig, rig.rest_markers.astype(complex))
    with pytest.raises(RecordError, match="got complex values"):
        Take(LABELS, REST[None].astype(complex), 60.0)


def test_absurd_orders_iterations_and_regularisers_are_refused_not_run():
    """A filter order of 300 moved markers by metres, 1e11 smoothing iterations ran for ever, and
    lam_fit 1e308 overflowed to a ValueError (a CLI fuzz found all three); the bounds hold, and
    the largest values inside them, and inf for the regularisers, still work."""
    from _rigdata import curved_grid, jittered_markers

    from mimika.engine._checks import MAX_REGULARISER
    from mimika.engine.falloff import MAX_SMOOTH_ITERATIONS
    from mimika.engine.filters import MAX_FILTER_ORDER
    from mimika.errors import RigError

    rng = np.random.default_rng(1)
    t = np.linspace(0, 4, 240)
    long = Take(LABELS, REST + np.sin(2 * np.pi * t)[:, None, None] + rng.normal(0, 0.1, (240, 4, 3)), 60.0)
    with pytest.raises(RecordError, match=rf"filter order must be an integer in 1\.\.{MAX_FILTER_ORDER}, got 300"):
        lowpass(long, 5.0, order=300)
    kept = lowpass(long, 5.0, order=MAX_FILTER_ORDER)  # a 1 Hz motion passes a 5 Hz cut-off
    np.testing.assert_allclose(kept.positions[40:-40], long.positions[40:-40], atol=0.5)
    infl, w = np.zeros((3, 6), np.int32), np.eye(3, 6, dtype=np.float32)
    with pytest.raises(RigError, match=rf"smooth_iterations must be an integer in 0\.\.{MAX_SMOOTH_ITERATIONS}"):
        smooth_weights(np.array([[0, 1, 2]]), infl, w, np.ones(3, bool), np.zeros(3, bool), 10**11)
    v, f = curved_grid(20, 20)
    ids = jittered_markers(v, 3, 100.0, 0.0, rng)
    labels = tuple(f"M{i}" for i in range(len(ids)))
    grid, markers, lay = trimesh.Trimesh(v, f, process=False), dict(zip(labels, v[ids])), MarkerLayout(labels)
    for name in ("lam_fit", "lam_affine"):
        with pytest.raises(RigError, match=rf"{name} must be a number > 0 and at most 1e\+12, or inf \(the limit\), got 1e\+308"):
            build_rig(grid, markers, lay, **{name: 1e308})
    edge = build_rig(grid, markers, lay, lam_fit=MAX_REGULARISER, lam_affine=MAX_REGULARISER)
    linear = build_rig(grid, markers, lay, lam_fit=float("inf"), lam_affine=float("inf"))
    np.testing.assert_allclose(edge.weights, linear.weights, atol=1e-6)  # the bound is the limit, to float32


def test_integers_beyond_the_float_range_are_refused_or_taken_as_infinite_not_overflow():
    """TOML and Python allow 10**400; float() of it raises OverflowError, which reached users."""
    from mimika.engine._checks import check_positive, check_regulariser, check_whole
    from mimika.errors import RigError

    assert check_regulariser(10**400, name="lam", error=RigError) == float("inf")  # the limit, as inf is
    with pytest.raises(RigError, match="lam must be a number > 0"):
        check_regulariser(-(10**400), name="lam", error=RigError)
    with pytest.raises(RecordError, match="x must be a finite number > 0"):
        check_positive(10**400, name="x")
    with pytest.raises(RecordError):
        check_whole(10**400, name="n")
    with pytest.raises(RecordError, match="filter order"):
        lowpass(Take(LABELS, np.zeros((30, 4, 3)), 60.0), 5.0, order=10**400)


def test_labels_that_differ_only_in_case_are_named_where_a_marker_is_missing(animface_dir, layout_path):
    """A take with CHIN where the layout and the rig say Chin: each refusal names what it has."""
    from _rigdata import ict_face, ict_markers

    from mimika.engine._checks import case_hint
    from mimika.errors import LayoutError, RigError
    from mimika.io import read_layout, read_take

    layout = read_layout(layout_path)
    take = read_take(animface_dir / "Jaw.c3d")
    caps = take.replace(labels=tuple({"Chin": "CHIN", "NoseTop": " nosetop"}.get(lab, lab) for lab in take.labels),
                        residuals=None)
    with pytest.raises(LayoutError) as exc:
        layout.check_take(caps.labels)
    assert str(exc.value) == ("the take lacks layout markers ['NoseTop', 'Chin']; the take has ' nosetop' for 'NoseTop', "
                              "'CHIN' for 'Chin' (labels must match exactly, case too)")
    with pytest.raises(LayoutError, match=r"the rigid markers \['NoseTop'\]; the take has ' nosetop' for 'NoseTop'"):
        stabilize(caps, layout)
    mesh, _, _ = ict_face()
    markers, _, ict_layout = ict_markers()
    rig = build_rig(mesh, markers, ict_layout)
    with pytest.raises(RigError, match=r"the markers lack rig markers \['Chin'\]; the markers have 'CHIN' for 'Chin'"):
        rig.order_of(["CHIN" if lab == "Chin" else lab for lab in rig.labels])
    assert case_hint(["Chin"], ["Brow", "chinny"]) == ""
