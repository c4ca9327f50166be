"""Eq. 8 (mimika.engine.deform) against a dense numpy gather, and the Rig file round trip."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mimika.engine import Rig, apply_transforms, deform, iter_deform
from mimika.engine.rigid import kabsch
from mimika.errors import RecordError, RigError


def _random_rig(rng, n=200, m=9, n_static=30) -> Rig:
    """A rig with random (not geometric) six-weight rows that sum to 1, some negative."""
    verts = rng.normal(size=(n, 3)) * 40.0
    faces = rng.integers(0, n, size=(n, 3))
    infl = np.stack([rng.permutation(m)[:6] for _ in range(n)]).astype(np.int32)
    w = rng.uniform(-0.2, 1.0, size=(n, 6))
    w[:, 4:] = 0.0  # padding-like zero slots
    w /= w.sum(axis=1, keepdims=True)
    order = np.argsort(-w, axis=1, kind="stable")
    infl = np.take_along_axis(infl, order, axis=1)
    w = np.take_along_axis(w, order, axis=1).astype(np.float32)
    w[:, 0] = (1.0 - w[:, 1:].astype(np.float64).sum(axis=1)).astype(np.float32)
    static = np.zeros(n, dtype=bool)
    static[:n_static] = True
    w[static] = 0.0
    infl[static] = 0
    return Rig(
        labels=tuple(f"M{i}" for i in range(m)),
        rest_markers=rng.normal(size=(m, 3)) * 30.0,
        vertices=verts,
        faces=faces,
        triangles=np.array([[0, 1, 2]], dtype=np.int32),
        owner=np.where(static, -1, 0).astype(np.int32),
        influences=infl,
        weights=w,
        static=static,
    )


def _dense(rig: Rig, positions) -> np.ndarray:
    """Eq. 8 by a dense gather: p0 + sum_k w_ik (m_k - m_k0), zero weights skipped (float64)."""
    d = np.asarray(positions, dtype=np.float64) - rig.rest_markers  # (..., m, 3)
    w = rig.weights.astype(np.float64)  # (n, 6)
    g = d[..., rig.influences, :]  # (..., n, 6, 3)
    contrib = np.where((w != 0)[..., None], w[..., None] * g, 0.0)
    return rig.vertices + contrib.sum(axis=-2)


@pytest.fixture
def rig(rng):
    return _random_rig(rng)


@pytest.mark.parametrize("dtype, rtol, atol", [(np.float64, 1e-12, 1e-9), (np.float32, 1e-5, 2e-3)])
def test_one_frame_matches_dense_gather(rig, rng, dtype, rtol, atol):
    pos = rig.rest_markers + rng.normal(size=rig.rest_markers.shape) * 5.0
    out = deform(rig, pos, dtype=dtype)
    assert out.dtype == dtype and out.shape == (rig.n_vertices, 3)
    np.testing.assert_allclose(out, _dense(rig, pos), rtol=rtol, atol=atol)


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-9), (np.float32, 2e-3)])
@pytest.mark.parametrize("F, chunk", [(1, 256), (7, 3), (7, 1), (7, 7), (8, 4), (5, 100)])
def test_many_frames_and_chunk_boundaries(rig, rng, dtype, atol, F, chunk):
    pos = rig.rest_markers + rng.normal(size=(F,) + rig.rest_markers.shape) * 5.0
    out = deform(rig, pos, dtype=dtype, chunk=chunk)
    assert out.shape == (F, rig.n_vertices, 3) and out.dtype == dtype
    np.testing.assert_allclose(out, _dense(rig, pos), rtol=1e-5, atol=atol)
    # frame f of the batch equals the single-frame call
    for f in (0, F - 1):
        np.testing.assert_allclose(out[f], deform(rig, pos[f], dtype=dtype), rtol=1e-6, atol=atol)


def test_iter_deform_streams_the_same_result(rig, rng):
    pos = rig.rest_markers + rng.normal(size=(10,) + rig.rest_markers.shape)
    whole = deform(rig, pos)
    parts = dict(iter_deform(rig, pos, chunk=4))
    assert sorted(parts) == [0, 4, 8]
    np.testing.assert_allclose(np.concatenate([parts[k] for k in sorted(parts)]), whole, rtol=0, atol=1e-12)


def test_out_argument_is_filled(rig, rng):
    pos = rig.rest_markers + rng.normal(size=(3,) + rig.rest_markers.shape)
    out = np.zeros((3, rig.n_vertices, 3))
    res = deform(rig, pos, out=out)
    assert res is out
    np.testing.assert_allclose(out, _dense(rig, pos), atol=1e-9)
    with pytest.raises(RecordError, match=r"out must be"):
        deform(rig, pos, out=np.zeros((2, rig.n_vertices, 3)))


def test_nan_marker_gives_nan_only_where_it_has_weight(rig, rng):
    F = 4
    pos = rig.rest_markers + rng.normal(size=(F,) + rig.rest_markers.shape)
    pos[2, 3] = np.nan
    for dtype in (np.float64, np.float32):
        out = deform(rig, pos, dtype=dtype, chunk=3)
        influenced = ((rig.influences == 3) & (rig.weights != 0)).any(axis=1)
        assert influenced.any() and not influenced.all()
        assert np.isnan(out[2][influenced]).all()
        assert np.isfinite(out[2][~influenced]).all()
        assert np.isfinite(out[[0, 1, 3]]).all()
        assert not np.isnan(out[2][rig.static]).any()


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-9), (np.float32, 2e-3)])
def test_row_blocks_and_frame_blocks_match_the_dense_gather(rng, dtype, atol):
    """A rig large enough for several cache-sized row blocks, more frames than one product
    takes, a NaN marker in one frame, and a given ``out``: every block lands in its place."""
    from mimika.engine.deform import CACHE_BYTES, FRAMES_PER_PRODUCT

    big = _random_rig(rng, n=int(2.5 * CACHE_BYTES // (3 * FRAMES_PER_PRODUCT * 4)) + 7, m=9, n_static=50)
    F = FRAMES_PER_PRODUCT * 2 + 3
    pos = big.rest_markers + rng.normal(size=(F,) + big.rest_markers.shape) * 5.0
    pos[F - 2, 4] = np.nan
    out = np.full((F, big.n_vertices, 3), -1.0, dtype=dtype)
    got = deform(big, pos, dtype=dtype, out=out)
    assert got is out
    ref = _dense(big, pos)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=atol)
    np.testing.assert_allclose(deform(big, pos, dtype=dtype, chunk=5), ref, rtol=1e-5, atol=atol)


def test_static_vertices_never_move_and_inputs_are_not_mutated(rig, rng):
    pos = rig.rest_markers + rng.normal(size=(6,) + rig.rest_markers.shape) * 20.0
    before = pos.copy()
    out = deform(rig, pos)
    np.testing.assert_array_equal(pos, before)
    np.testing.assert_array_equal(out[:, rig.static], np.broadcast_to(rig.vertices[rig.static], (6, rig.static.sum(), 3)))


def test_rest_markers_give_the_rest_mesh(rig):
    np.testing.assert_allclose(deform(rig, rig.rest_markers), rig.vertices, atol=1e-12)


@given(t=st.tuples(*[st.floats(-200, 200)] * 3))
def test_translation_moves_expressive_vertices_by_t(t):
    rig = _random_rig(np.random.default_rng(5), n=60, m=7, n_static=10)
    t = np.asarray(t)
    out = deform(rig, rig.rest_markers + t)
    ex = ~rig.static
    np.testing.assert_allclose(out[ex], rig.vertices[ex] + t, atol=1e-4)
    np.testing.assert_allclose(out[~ex], rig.vertices[~ex], atol=0)


def test_rigid_head_motion_through_stabilisation(rig, rng):
    """A rigid motion of all markers: estimate the head transform with Kabsch, deform in head
    space (zero displacement), then apply the transform: the mesh moves rigidly."""
    R = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [10.0, -4.0, 7.0]
    moved = rig.rest_markers @ R.T + T[:3, 3]
    H = kabsch(rig.rest_markers, moved)
    head = (moved - H[:3, 3]) @ H[:3, :3]  # back into head space: R^T (x - t)
    world = apply_transforms(deform(rig, head), H)
    np.testing.assert_allclose(world, rig.vertices @ R.T + T[:3, 3], atol=1e-6)


def test_apply_transforms_shapes(rng):
    p = rng.normal(size=(5, 3))
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, 3] = rng.normal(size=(3, 3))
    out = apply_transforms(p, T)
    assert out.shape == (3, 5, 3)
    np.testing.assert_allclose(out, p[None] + T[:, None, :3, 3])
    with pytest.raises(RecordError, match="transforms must be"):
        apply_transforms(p, np.eye(3))


def test_wrong_marker_count_is_refused(rig):
    with pytest.raises(RecordError, match=r"must be \(9, 3\) or \(F, 9, 3\)"):
        deform(rig, np.zeros((8, 3)))
    with pytest.raises(RecordError, match="dtype must be float32 or float64"):
        deform(rig, rig.rest_markers, dtype=np.int32)


def test_csr_matrix_matches_influences(rig):
    W = rig.weight_matrix.toarray()
    dense = np.zeros_like(W)
    np.add.at(dense, (np.repeat(np.arange(rig.n_vertices), 6), rig.influences.reshape(-1)), rig.weights.reshape(-1).astype(np.float64))
    np.testing.assert_allclose(W, dense, atol=0)
    np.testing.assert_allclose(W[~rig.static].sum(axis=1), 1.0, atol=1e-6)


def test_rig_save_load_round_trip(rig, tmp_path):
    path = rig.save(tmp_path / "r.npz")
    back = Rig.load(path, vertices=rig.vertices, faces=rig.faces, labels=list(reversed(rig.labels)))
    assert back.labels == rig.labels and back.mesh_hash == rig.mesh_hash
    for name in ("rest_markers", "vertices", "faces", "triangles", "owner", "influences", "weights", "static"):
        np.testing.assert_array_equal(getattr(back, name), getattr(rig, name))
    assert dict(back.provenance) == dict(rig.provenance)
    pos = rig.rest_markers + 1.5
    np.testing.assert_array_equal(deform(back, pos), deform(rig, pos))


def test_rig_load_refuses_another_mesh_and_other_markers(rig, tmp_path):
    path = rig.save(tmp_path / "r.npz")
    other = rig.vertices.copy()
    other[0, 0] += 0.05  # beyond APPEARANCE_TOLERANCE_MM (0.01 mm): not round-off of a re-export
    with pytest.raises(RigError, match=r"rig was built for mesh .*up to 0.05 mm from the rig's \(vertex 0\)"):
        Rig.load(path, vertices=other, faces=rig.faces)
    with pytest.raises(RigError, match="other faces"):  # faces alone are checked too
        Rig.load(path, faces=rig.faces[::-1])
    # a rig whose stored mesh hash is not its own mesh's (an edited file) is refused
    import dataclasses

    with pytest.raises(RigError, match="provenance names mesh deadbeef"):
        dataclasses.replace(rig, provenance={**rig.provenance, "mesh_hash": "deadbeef"})
    with pytest.raises(RigError, match="an edited or damaged rig"):
        dataclasses.replace(rig, vertices=other)
    with pytest.raises(RigError, match=r"lack rig markers \['M8'\]"):
        Rig.load(path, labels=rig.labels[:-1])
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(RigError, match="not a mimika rig file"):
        Rig.load(bad)


def test_one_frame_out_shape_is_checked(rig):
    with pytest.raises(RecordError, match="for one frame"):
        deform(rig, rig.rest_markers, out=np.zeros((2, rig.n_vertices, 3)))


@pytest.mark.parametrize(
    "meta, match",
    [
        ("[1, 2]", "must be a JSON object"),
        ('{"format": "mimika-rig/2"}', "marker labels"),
        ('{"format": "mimika-rig/9", "labels": []}', "rig format must be one of"),
        ('{"format": "mimika-rig/2", "labels": ["a"], "provenance": 3}', "provenance must be a JSON object"),
        ("[" * 100_000 + "]" * 100_000, "or a damaged one"),  # a RecursionError in json
    ],
)
def test_malformed_rig_metadata_is_one_clear_error(rig, tmp_path, meta, match):
    p = rig.save(tmp_path / "r.npz")
    with np.load(p, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "meta"}
    bad = tmp_path / "bad.npz"
    np.savez(bad, meta=np.array(meta), **arrays)
    with pytest.raises(RigError, match=match):
        Rig.load(bad)


@pytest.mark.parametrize("dtype, atol", [(np.float64, 1e-9), (np.float32, 2e-3)])
def test_threaded_row_blocks_are_byte_identical_to_one_thread(rng, monkeypatch, dtype, atol):
    """Forced threads on a small problem (several row blocks, frame blocks, a NaN marker, a
    given ``out``) give exactly the single-thread bytes, and the dense gather within float
    tolerance; NaN only on the vertices the missing marker influences."""
    mod = importlib.import_module("mimika.engine.deform")
    big = _random_rig(rng, n=int(2.5 * mod.CACHE_BYTES // (3 * mod.FRAMES_PER_PRODUCT * 4)) + 7, m=9, n_static=50)
    F = mod.FRAMES_PER_PRODUCT * 2 + 5
    pos = big.rest_markers + rng.normal(size=(F,) + big.rest_markers.shape) * 5.0
    pos[3, 2] = np.nan
    monkeypatch.setattr(mod, "THREADS", 1)
    one = deform(big, pos, dtype=dtype, chunk=20)
    monkeypatch.setattr(mod, "THREADS", 3)
    monkeypatch.setattr(mod, "PARALLEL_BYTES", 0)
    out = np.full((F, big.n_vertices, 3), -7.0, dtype=dtype)
    got = deform(big, pos, dtype=dtype, chunk=20, out=out)
    assert got is out
    assert len(mod._blocks_of(big.weight_matrix32 if dtype == np.float32 else big.weight_matrix,
                              mod._row_block(mod.FRAMES_PER_PRODUCT, np.dtype(dtype).itemsize))[0]) >= 3
    assert got.tobytes() == one.tobytes()
    assert deform(big, pos, dtype=dtype, chunk=20).tobytes() == one.tobytes()  # run to run
    ref = _dense(big, pos)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    influenced = ((big.influences == 2) & (big.weights != 0)).any(axis=1)
    assert np.isnan(got[3][influenced]).all() and np.isfinite(got[3][~influenced]).all()
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=atol)


def test_out_with_strided_xyz_or_another_dtype_is_filled(rig, rng, monkeypatch):
    """An ``out`` whose xyz axis is not contiguous, or of float64 for float32 arithmetic, takes
    the general (transposing add) path and gets the same values."""
    monkeypatch.setattr(importlib.import_module("mimika.engine.deform"), "PARALLEL_BYTES", 0)
    pos = rig.rest_markers + rng.normal(size=(5,) + rig.rest_markers.shape)
    want = deform(rig, pos, dtype=np.float32)
    wide = np.zeros((5, rig.n_vertices, 6), dtype=np.float32)
    res = deform(rig, pos, dtype=np.float32, out=wide[..., ::2])
    np.testing.assert_array_equal(wide[..., ::2], want)
    np.testing.assert_array_equal(wide[..., 1::2], 0.0)
    assert res.base is wide
    as64 = deform(rig, pos, dtype=np.float32, out=np.empty((5, rig.n_vertices, 3)))
    assert as64.dtype == np.float64
    np.testing.assert_array_equal(as64, want.astype(np.float64))


def test_a_marker_with_one_nan_coordinate_is_missing_as_a_whole(rig):
    """As in a Take: x and z from a sample whose y is missing are not data."""
    pos = rig.rest_markers.copy()
    pos[3, 1] = np.nan
    full = rig.rest_markers.copy()
    full[3] = np.nan
    got, want = deform(rig, pos), deform(rig, full)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    assert np.isnan(got).any(axis=1).sum() == np.isnan(got).all(axis=1).sum() > 0


def _readonly(shape):
    a = np.zeros(shape)
    a.setflags(write=False)
    return a


@pytest.mark.parametrize("make, match", [
    (lambda shape: np.zeros(shape, dtype=np.int64), "float32 or float64 numpy array, got int64"),
    (lambda shape: np.zeros(shape).tolist(), "float32 or float64 numpy array, got list"),
    (_readonly, "writeable"),
])
@pytest.mark.parametrize("frames", [None, 2])
def test_out_must_be_a_writeable_float_array(rig, make, match, frames):
    """An int ``out`` used to truncate 0.4 mm away and turn NaN into -2**63 with only a warning."""
    shape = (rig.n_vertices, 3) if frames is None else (frames, rig.n_vertices, 3)
    pos = rig.rest_markers + 0.4 if frames is None else (rig.rest_markers + 0.4)[None].repeat(frames, 0)
    with pytest.raises(RecordError, match=match):
        deform(rig, pos, out=make(shape))


def test_a_take_or_nan_chunk_is_refused_in_one_line(rig):
    from mimika.engine import Take
    take = Take(rig.labels, rig.rest_markers[None], 60.0)
    with pytest.raises(RecordError, match="pass take.select"):
        deform(rig, take)
    with pytest.raises(RecordError, match="chunk must be a whole number"):
        deform(rig, rig.rest_markers[None], chunk=float("nan"))
    with pytest.raises(RecordError, match="expected a Rig"):
        deform(None, rig.rest_markers)
