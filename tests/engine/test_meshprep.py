"""Mesh preprocessing (METHOD.md §2) on synthetic defects with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given
from hypothesis import strategies as st

from mimika.engine.meshprep import boundary_loops, mesh_summary, preprocess_mesh
from mimika.errors import MeshFormatError

R = 50.0  # sphere radius, mm


def sphere(subdivisions: int = 4, radius: float = R, center=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return trimesh.Trimesh(np.asarray(s.vertices) + center, np.asarray(s.faces), process=False)


def cut_caps(mesh: trimesh.Trimesh, axes, angles_deg) -> trimesh.Trimesh:
    """Remove the faces whose centroid direction lies within each angle of each axis."""
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    c = v[f].mean(axis=1)
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    keep = np.ones(len(f), bool)
    for axis, ang in zip(axes, angles_deg):
        keep &= c @ np.asarray(axis, float) < np.cos(np.radians(ang))
    return trimesh.Trimesh(v, f[keep], process=False)


def assert_vertex_map(out: trimesh.Trimesh, mesh: trimesh.Trimesh, vmap: np.ndarray) -> None:
    old = vmap >= 0
    np.testing.assert_allclose(out.vertices[old], np.asarray(mesh.vertices)[vmap[old]], rtol=0, atol=0)


def directed_edges_unique(faces: np.ndarray) -> bool:
    """Consistent winding: no directed edge occurs twice."""
    he = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    return len(np.unique(he, axis=0)) == len(he)


def flat_fan(points: np.ndarray) -> np.ndarray:
    """The rejected alternative: a fan around the rim's centroid (returns the new vertex)."""
    return points.mean(axis=0, keepdims=True)


AXES = [(0, 0, 1), (1, 0, 0), (0, 1, 0), (-1, 0, 0)]
ANGLES = [4, 10, 20, 40]  # the last hole is far above the perimeter limit used below
LIMIT = 150.0


@pytest.fixture(scope="module")
def holed_sphere():
    mesh = cut_caps(sphere(), AXES, ANGLES)
    out, report = preprocess_mesh(mesh, border_rings=0, max_hole_perimeter=LIMIT)
    return mesh, out, report


def test_smaller_component_is_dropped():
    a, b = sphere(3), sphere(1, radius=10.0, center=(200.0, 0.0, 0.0))
    mesh = trimesh.Trimesh(np.concatenate((b.vertices, a.vertices)), np.concatenate((b.faces, a.faces + len(b.vertices))), process=False)
    out, report = preprocess_mesh(mesh)
    assert report.components_dropped == 1
    assert report.component_vertices_dropped == len(b.vertices)
    assert (len(out.vertices), len(out.faces)) == (len(a.vertices), len(a.faces))
    assert_vertex_map(out, mesh, report.vertex_map)
    np.testing.assert_array_equal(report.vertex_map, np.arange(len(a.vertices)) + len(b.vertices))
    assert mesh_summary(mesh)["components"] == 2
    assert mesh_summary(out)["components"] == 1


def test_non_manifold_fin_is_removed_and_the_gap_filled():
    s = sphere(3)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    a, b = f[0, 0], f[0, 1]
    tip = 1.3 * v[[a, b]].mean(axis=0)  # a third face on edge (a, b), sticking out
    mesh = trimesh.Trimesh(np.vstack((v, tip)), np.vstack((f, [[a, b, len(v)]])), process=False)
    assert mesh_summary(mesh)["non_manifold_edges"] == 1
    out, report = preprocess_mesh(mesh, border_rings=0)
    assert report.non_manifold_edges == 1
    assert report.non_manifold_edge_faces_removed == 3
    assert len(report.holes_filled) == 1 and report.holes_filled[0].boundary_vertices == 4
    summary = mesh_summary(out)
    assert summary["non_manifold_edges"] == 0
    assert summary["watertight"]
    assert directed_edges_unique(np.asarray(out.faces))
    assert len(v) not in report.vertex_map  # the fin's tip is gone
    assert_vertex_map(out, mesh, report.vertex_map)


def test_bow_tie_vertex_is_removed():
    a, b = sphere(1, radius=10.0), sphere(2, radius=20.0, center=(30.0, 0.0, 0.0))
    va, vb = np.asarray(a.vertices), np.asarray(b.vertices)
    ia, ib = int(np.argmax(va[:, 0])), int(np.argmin(vb[:, 0]))  # touching points
    fb = np.asarray(b.faces) + len(va)
    fb[fb == ib + len(va)] = ia  # the two spheres share one vertex
    mesh = trimesh.Trimesh(np.vstack((va, vb)), np.vstack((a.faces, fb)), process=False)
    out, report = preprocess_mesh(mesh, border_rings=0)
    assert report.non_manifold_vertices == 1
    assert report.components_dropped == 1
    assert ia not in report.vertex_map
    np.testing.assert_array_less(len(va) - 1, report.vertex_map[report.vertex_map >= 0])  # all from b
    assert mesh_summary(out)["watertight"]
    assert_vertex_map(out, mesh, report.vertex_map)


def test_holes_are_filled_with_curvature_kept(holed_sphere):
    mesh, out, report = holed_sphere
    assert mesh_summary(mesh)["boundary_loops"] == 4
    assert len(report.holes_filled) == 3
    assert len(report.holes_open) == 1
    assert report.holes_open[0].perimeter > LIMIT
    assert all(h.perimeter <= LIMIT for h in report.holes_filled)
    summary = mesh_summary(out)
    assert (summary["boundary_loops"], summary["non_manifold_edges"]) == (1, 0)
    assert directed_edges_unique(np.asarray(out.faces))
    assert_vertex_map(out, mesh, report.vertex_map)
    new = report.vertex_map < 0
    assert new.sum() == sum(h.new_vertices for h in report.holes_filled)
    assert len(out.faces) == len(mesh.faces) + sum(h.new_faces for h in report.holes_filled)

    # Each filled hole: new vertices near the sphere, within 30 % of the hole's sagitta (its
    # depth below the rim plane); a flat fan's centre misses by about the whole sagitta.
    loops, _ = boundary_loops(np.asarray(mesh.faces), len(mesh.vertices))
    pts = np.asarray(out.vertices)[new]
    direction = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    owner = np.argmax(direction @ np.asarray(AXES[:3], float).T, axis=1)
    checked = 0
    for k, axis in enumerate(AXES[:3]):
        rim = next(mesh.vertices[lp] for lp in loops if np.mean(mesh.vertices[lp] @ np.asarray(axis, float)) > 0.5 * R)
        theta = np.arccos(np.clip(rim @ np.asarray(axis, float) / R, -1, 1)).mean()
        sagitta = R * (1 - np.cos(theta))
        err = np.abs(np.linalg.norm(pts[owner == k], axis=1) - R)
        fan_err = np.abs(np.linalg.norm(flat_fan(rim), axis=1) - R)
        if (owner == k).any():
            assert err.max() < 0.3 * sagitta, (axis, err.max(), sagitta)
            checked += 1
        if ANGLES[k] >= 10:  # holes wider than a few edges: the fan fails the same bound
            assert fan_err.max() > 0.9 * sagitta
    assert checked >= 2


def test_input_is_not_mutated():
    mesh = cut_caps(sphere(3), AXES[:2], [15, 30])
    v0, f0 = np.array(mesh.vertices), np.array(mesh.faces)
    preprocess_mesh(mesh)
    np.testing.assert_array_equal(mesh.vertices, v0)
    np.testing.assert_array_equal(mesh.faces, f0)


def test_border_rings_trim_boundary_vertices():
    mesh = cut_caps(sphere(3), [(0, 0, 1)], [60])
    loops, _ = boundary_loops(np.asarray(mesh.faces), len(mesh.vertices))
    out0, rep0 = preprocess_mesh(mesh, border_rings=0, max_hole_perimeter=0)
    out1, rep1 = preprocess_mesh(mesh, border_rings=1, max_hole_perimeter=0)
    out2, rep2 = preprocess_mesh(mesh, border_rings=2, max_hole_perimeter=0)
    assert rep0.border_vertices_trimmed == 0
    assert rep1.border_vertices_trimmed == len(loops[0])
    assert not np.isin(loops[0], rep1.vertex_map).any()
    assert rep2.border_vertices_trimmed > rep1.border_vertices_trimmed
    assert len(out2.vertices) < len(out1.vertices) < len(out0.vertices)
    for out, rep in ((out1, rep1), (out2, rep2)):
        assert mesh_summary(out)["boundary_loops"] == 1
        assert_vertex_map(out, mesh, rep.vertex_map)


def test_uvs_follow_surviving_faces_and_new_faces_get_interpolated_uvs():
    mesh = cut_caps(sphere(3), [(0, 0, 1)], [20])
    v = np.asarray(mesh.vertices)
    uv = np.stack((np.arctan2(v[:, 0], v[:, 1]) / (2 * np.pi) + 0.5, np.arccos(v[:, 2] / R) / np.pi), axis=1)
    mesh.metadata["mimika_uv"] = {"uv": uv.astype(np.float32), "uv_faces": np.asarray(mesh.faces, np.int32)}
    out, rep = preprocess_mesh(mesh, border_rings=0, max_hole_perimeter=200.0)
    assert len(rep.holes_filled) == 1 and rep.holes_filled[0].new_vertices > 0
    got = out.metadata["mimika_uv"]
    assert got["uv_faces"].shape == out.faces.shape
    assert got["uv"].dtype == np.float32 and got["uv_faces"].dtype == np.int32
    old = rep.face_map >= 0
    np.testing.assert_array_equal(got["uv"][got["uv_faces"][old]], uv.astype(np.float32)[mesh.faces[rep.face_map[old]]])
    # Harmonic UVs keep the maximum principle: the patch's v lies within the rim's v range.
    new_uv = got["uv"][got["uv_faces"][~old]]
    rim = boundary_loops(np.asarray(mesh.faces), len(v))[0][0]
    assert np.isfinite(new_uv).all()
    assert uv[rim, 1].min() - 1e-6 <= new_uv[..., 1].min() and new_uv[..., 1].max() <= uv[rim, 1].max() + 1e-6


def test_vertex_map_composes_with_the_readers_map():
    mesh = cut_caps(sphere(3), [(0, 0, 1)], [15])
    source = np.arange(len(mesh.vertices)) + 1000
    mesh.metadata["mimika_vertex_map"] = source
    out, rep = preprocess_mesh(mesh, border_rings=0)
    expected = np.where(rep.vertex_map >= 0, source[np.maximum(rep.vertex_map, 0)], -1)
    np.testing.assert_array_equal(out.metadata["mimika_vertex_map"], expected)
    assert out.metadata["mimika_preprocess"] is rep


def test_boundary_loops_follow_face_half_edges():
    mesh = cut_caps(sphere(3), AXES[:3], [10, 20, 30])
    f = np.asarray(mesh.faces)
    loops, bad = boundary_loops(f)
    assert len(loops) == 3 and len(bad) == 0
    he = {tuple(e) for e in f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)}
    for lp in loops:
        assert all((int(a), int(b)) in he for a, b in zip(lp, np.roll(lp, -1)))


@given(seed=st.integers(0, 2**32 - 1), fraction=st.floats(0.0, 0.15))
def test_random_damage_gives_a_manifold_mesh_mapped_to_the_input(seed, fraction):
    rng = np.random.default_rng(seed)
    s = sphere(2)
    f = np.asarray(s.faces)
    mesh = trimesh.Trimesh(np.asarray(s.vertices), f[rng.random(len(f)) >= fraction], process=False)
    out, rep = preprocess_mesh(mesh, border_rings=int(rng.integers(0, 2)))
    summary = mesh_summary(out)
    assert summary["non_manifold_edges"] == 0 and summary["components"] == 1
    assert directed_edges_unique(np.asarray(out.faces))
    assert_vertex_map(out, mesh, rep.vertex_map)
    old = rep.face_map >= 0
    np.testing.assert_array_equal(rep.vertex_map[np.asarray(out.faces)[old]], np.asarray(mesh.faces)[rep.face_map[old]])
    assert np.isfinite(out.vertices).all()


def test_mesh_summary_of_a_sphere():
    s = sphere(2)
    got = mesh_summary(s)
    assert (got["vertices"], got["faces"], got["components"], got["boundary_loops"]) == (162, 320, 1, 0)
    assert got["watertight"] and got["units"] == "mm"
    np.testing.assert_allclose(got["bbox_min"], -R * np.ones(3), rtol=1e-12)
    np.testing.assert_allclose(got["bbox_max"], R * np.ones(3), rtol=1e-12)


@pytest.mark.parametrize(
    ("mesh", "kwargs", "message"),
    [
        (trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), int), process=False), {}, "no faces"),
        (sphere(1), {"border_rings": -1}, "border_rings must be an integer >= 0"),
        (sphere(1), {"max_hole_perimeter": float("nan")}, "max_hole_perimeter must be >= 0"),
    ],
)
def test_bad_input_raises_one_line(mesh, kwargs, message):
    with pytest.raises(MeshFormatError, match=message) as info:
        preprocess_mesh(mesh, **kwargs)
    assert "\n" not in str(info.value)
