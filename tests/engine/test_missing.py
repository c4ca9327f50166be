"""Missing markers get their neighbours' displacement for Eq. 8 (METHOD §10), never zero."""

from __future__ import annotations

import numpy as np
import pytest

from mimika.engine import Rig
from mimika.engine.missing import fill_missing_displacements
from mimika.errors import RecordError


def _rig():
    # a 3 x 3 grid of markers, 8 triangles, one vertex per marker (weight 1 on it)
    g = np.array([[x, y, 0.0] for y in range(3) for x in range(3)]) * 10.0
    tri = []
    for y in range(2):
        for x in range(2):
            a, b, c, d = y * 3 + x, y * 3 + x + 1, (y + 1) * 3 + x, (y + 1) * 3 + x + 1
            tri += [[a, b, d], [a, d, c]]
    n = len(g)
    infl = np.zeros((n, 6), np.int32)
    infl[:, 0] = np.arange(n)
    w = np.zeros((n, 6), np.float32)
    w[:, 0] = 1
    return Rig(tuple(f"M{i}" for i in range(9)), g, g, [[0, 1, 4]], tri, np.zeros(n, np.int32), infl, w, np.zeros(n, bool))


def test_a_missing_marker_takes_its_neighbours_displacement():
    rig = _rig()
    t = np.array([1.0, -2.0, 3.0])
    pos = rig.rest_markers + t  # a pure translation of every marker
    pos[4] = np.nan
    out, rep = fill_missing_displacements(rig, pos)
    np.testing.assert_allclose(out[4], rig.rest_markers[4] + t, atol=1e-12)
    assert rep.n_filled == 1 and rep.n_unfilled == 0
    assert np.isnan(pos[4]).all()  # input not mutated


def test_clusters_fill_ring_by_ring_and_an_empty_frame_stays_nan():
    rig = _rig()
    F = 3
    pos = np.broadcast_to(rig.rest_markers + [0.0, 0.0, 5.0], (F, 9, 3)).copy()
    pos[0, [3, 4, 5, 7]] = np.nan  # a cluster: the centre 4 is filled only where visible neighbours remain
    pos[1] = np.nan  # nothing visible
    out, rep = fill_missing_displacements(rig, pos)
    np.testing.assert_allclose(out[0], rig.rest_markers + [0, 0, 5], atol=1e-12)
    assert np.isnan(out[1]).all() and rep.unfilled[1].all()
    np.testing.assert_allclose(out[2], pos[2])
    assert rep.n_filled == 4


def test_shape_is_checked():
    with pytest.raises(RecordError, match=r"\(9, 3\)"):
        fill_missing_displacements(_rig(), np.zeros((2, 8, 3)))


def _reference_fill(rig, disp, missing):
    """Plain-loop reference: ring by ring, each missing marker with visible marker-mesh
    neighbours takes their inverse-rest-distance-weighted mean displacement."""
    nb = {i: set() for i in range(rig.n_markers)}
    for t in rig.triangles.tolist():
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            nb[a].add(b)
            nb[b].add(a)
    d = {i: disp[i] for i in range(rig.n_markers) if i not in missing}
    todo = set(missing)
    while todo:
        ring = {}
        for i in sorted(todo):
            seen = [j for j in nb[i] if j in d]
            if seen:
                w = np.array([1.0 / np.linalg.norm(rig.rest_markers[i] - rig.rest_markers[j]) for j in seen])
                ring[i] = (w[:, None] * np.array([d[j] for j in seen])).sum(axis=0) / w.sum()
        if not ring:
            break
        d.update(ring)
        todo -= set(ring)
    return np.array([d[i] for i in range(rig.n_markers)])


def test_a_non_uniform_field_is_filled_from_the_marker_mesh_neighbours_ring_by_ring(rng):
    """A linear displacement field d = A x (not a translation): the filled displacement is the
    weighted mean of the marker-mesh neighbours, not of all markers; a corner whose neighbours
    are all missing takes ring 1's filled values."""
    rig = _rig()
    A = rng.normal(size=(3, 3))
    disp = rig.rest_markers @ A.T  # (9, 3)
    pos = np.stack([rig.rest_markers + disp] * 2)
    cluster = {0, 1, 3, 4}  # 0's neighbours (1, 3, 4) are all missing too
    pos[0, sorted(cluster)] = np.nan
    pos[1, 4] = np.nan
    out, rep = fill_missing_displacements(rig, pos)
    np.testing.assert_allclose(out[0] - rig.rest_markers, _reference_fill(rig, disp, cluster), atol=1e-12)
    np.testing.assert_allclose(out[1] - rig.rest_markers, _reference_fill(rig, disp, {4}), atol=1e-12)
    # marker 4 sits at the grid's centre with six neighbours placed symmetrically: the exact value
    np.testing.assert_allclose(out[1, 4], rig.rest_markers[4] + disp[4], atol=1e-12)
    # and the corner 0 (one ring further out) differs from a mean over every visible marker
    visible = [i for i in range(9) if i not in cluster]
    assert np.abs(out[0, 0] - rig.rest_markers[0] - disp[visible].mean(axis=0)).max() > 1e-3
    assert rep.n_filled == 5
