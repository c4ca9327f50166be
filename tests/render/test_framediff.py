"""The frame-diff engine: thresholds, fractions, metrics, sequences, point caches."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mimika.errors import RenderError
from mimika.render.diff import compare_images, compare_point_caches, compare_sequences, heatmap
from mimika.render.images import write_png


@pytest.fixture
def base(rng):
    return rng.integers(10, 240, size=(40, 50, 4), dtype=np.uint8)


def test_identical_images_pass_with_zero_error(base):
    fd, per_px = compare_images(base, base.copy())
    assert fd.passed and fd.max_abs == 0 and fd.pixels_over == 0 and fd.psnr == np.inf
    np.testing.assert_array_equal(per_px, 0)


def test_a_frame_diffs_passes_are_read_only(base):
    """FrameDiff is frozen; its ``passes`` (what ``mimika diff --report`` writes) was a plain dict."""
    fd, _ = compare_images(base, base.copy())
    given = {"Z": {"max_abs": 0.5, "fraction_over": 0.0, "tolerance": 1.0, "passed": True}}
    with_z = dataclasses.replace(fd, passes=given)
    given["Z"]["passed"] = False  # the caller's dict is not the record's
    for edit in (lambda: with_z.passes.__setitem__("N", {}), lambda: with_z.passes["Z"].update(passed=False)):
        with pytest.raises(TypeError, match="read-only"):
            edit()
    assert with_z.passes["Z"]["passed"] is True
    assert json.loads(json.dumps(dataclasses.asdict(with_z)))["passes"] == {"Z": {"max_abs": 0.5, "fraction_over": 0.0,
                                                                                 "tolerance": 1.0, "passed": True}}


def test_change_above_threshold_on_too_many_pixels_fails(base):
    out = base.copy()
    out[:2, :, 1] += 5  # 100 of 2000 pixels, 5/255 > 2/255
    fd, _ = compare_images(base, out)
    assert not fd.passed
    np.testing.assert_allclose(fd.fraction_over, 100 / 2000)
    np.testing.assert_allclose(fd.max_abs, 5 / 255)


def test_change_below_either_limit_passes(base):
    small = base.copy()
    small[..., 0] += 2  # every pixel, but exactly 2/255: not over the threshold
    assert compare_images(base, small)[0].passed
    few = base.copy()
    few[0, 0, 0] += 100  # far over the threshold, but 1 pixel of 2000 = 0.05 % < 0.1 %
    fd, _ = compare_images(base, few)
    assert fd.passed and fd.pixels_over == 1


def test_single_pixel_caught_when_no_fraction_allowed(base):
    out = base.copy()
    out[7, 9, 2] += 3
    fd, per_px = compare_images(base, out, max_fraction=0.0)
    assert not fd.passed and fd.pixels_over == 1
    assert np.argwhere(per_px > 2 / 255).tolist() == [[7, 9]]


def test_rmse_and_psnr(base):
    base = base.copy()
    base[..., 0] = 100
    out = base.copy()
    out[..., 0] += 51  # 0.2 on one channel of four (no uint8 wrap-around)
    fd, _ = compare_images(base, out)
    np.testing.assert_allclose(fd.rmse, np.sqrt(0.2**2 / 4))
    np.testing.assert_allclose(fd.psnr, 10 * np.log10(1 / (0.2**2 / 4)))


def _reference_metrics(ref, out, scale, threshold=2 / 255):
    """The float formula written out: per pixel max_c |ref - out| / scale, pixels over, RMSE."""
    d = np.abs(ref.astype(np.float64) - out.astype(np.float64)) / scale
    per_px = d.max(axis=-1) if d.ndim == 3 else d
    return per_px, int((per_px > threshold).sum()), float(np.sqrt(np.mean(d**2)))


@pytest.mark.parametrize("dtype, scale", [(np.uint8, 255.0), (np.uint16, 65535.0)])  # image units 0..1 both
@pytest.mark.parametrize("shape", [(36, 52, 4), (36, 52, 3), (36, 52, 1), (36, 52)])
def test_integer_images_match_the_float_formula_exactly(rng, dtype, scale, shape):
    hi = np.iinfo(dtype).max
    for _ in range(8):  # a few draws: the RMSE must agree to the last bit, not just to rounding
        a = rng.integers(0, hi, size=shape, dtype=dtype, endpoint=True)
        b = a.copy()
        some = rng.random(shape) < 0.2
        b[some] = rng.integers(0, hi, size=int(some.sum()), dtype=dtype, endpoint=True)  # both signs, full range
        b.flat[0], a.flat[0] = 0, hi  # the largest difference, without wrap-around
        thr = 2 / 255 if dtype == np.uint8 else 300 / 65535
        fd, per_px = compare_images(a, b, threshold=thr, max_fraction=1.0)
        want_px, want_over, want_rmse = _reference_metrics(a, b, scale, thr)
        assert per_px.dtype == np.float64 and per_px.shape == shape[:2]
        np.testing.assert_allclose(per_px, want_px, rtol=0, atol=0)
        np.testing.assert_allclose([fd.pixels_over, fd.max_abs, fd.rmse], [want_over, hi / scale, want_rmse], rtol=0, atol=0)
        np.testing.assert_allclose(fd.fraction_over, want_over / per_px.size)
        np.testing.assert_allclose(fd.psnr, 10 * np.log10(1 / want_rmse**2))


def test_integer_views_and_float_images_agree(rng):
    a = rng.integers(0, 256, size=(40, 60, 4), dtype=np.uint8)
    b = rng.integers(0, 256, size=(40, 60, 4), dtype=np.uint8)
    va, vb = a[::2, ::3], b[1::2, ::3]  # strided views take the float path
    fv, pv = compare_images(va, vb)
    fc, pc = compare_images(va.copy(), vb.copy())
    np.testing.assert_allclose(pv, pc, rtol=0, atol=0)
    np.testing.assert_allclose([fv.pixels_over, fv.max_abs, fv.rmse], [fc.pixels_over, fc.max_abs, fc.rmse], rtol=1e-15)
    thr = 2.5 / 255  # between levels: rounding cannot move a pixel across it
    ff, pf = compare_images(a / 255.0, b / 255.0, threshold=thr)  # float images: same numbers up to rounding
    fi, pi = compare_images(a, b, threshold=thr)
    np.testing.assert_allclose(pf, pi, atol=1e-15)
    np.testing.assert_allclose([ff.pixels_over, ff.rmse], [fi.pixels_over, fi.rmse], rtol=1e-12)


def test_heatmap_marks_failing_pixels():
    d = np.zeros((4, 4))
    d[1, 2] = 0.5
    h = heatmap(d)
    assert h.shape == (4, 4, 3) and h.dtype == np.uint8
    assert h[1, 2, 0] > 200 and h[0, 0, 0] == 0


def test_sequences_by_frame_number_and_bad_input(tmp_path, base):
    for k in (1, 2, 3):
        write_png(tmp_path / "ref" / f"a.{k:04d}.png", base)
        out = base.copy()
        if k == 2:
            out[:10] = 0
        write_png(tmp_path / "out" / f"b_{k}.png", out)
    rep = compare_sequences(tmp_path / "ref", tmp_path / "out", heatmap_dir=tmp_path / "hm")
    assert [f.frame for f in rep.frames] == [1, 2, 3]
    assert [f.passed for f in rep.frames] == [True, False, True] and not rep.passed
    assert rep.frames[1].heatmap and (tmp_path / "hm" / "diff.0002.png").exists()
    (tmp_path / "out" / "b_3.png").unlink()
    with pytest.raises(RenderError, match=r"lacks frames \[3\]"):
        compare_sequences(tmp_path / "ref", tmp_path / "out")
    write_png(tmp_path / "small.png", base[:20])
    with pytest.raises(RenderError, match="image sizes differ"):
        compare_sequences(tmp_path / "ref" / "a.0001.png", tmp_path / "small.png")


def test_point_caches(tmp_path, rng):
    a = rng.normal(size=(3, 20, 3)) * 50
    b = a.copy()
    b[1, 4] += [0.0, 0.002, 0.0]
    np.save(tmp_path / "a.npy", a)
    np.savez(tmp_path / "b.npz", points=b)
    g = compare_point_caches(tmp_path / "a.npy", tmp_path / "b.npz", tolerance=1e-3)
    assert not g.passed
    np.testing.assert_allclose(g.max_distance, [0.0, 0.002, 0.0], atol=1e-12)
    assert compare_point_caches(tmp_path / "a.npy", tmp_path / "b.npz", tolerance=0.01).passed
    np.save(tmp_path / "c.npy", a[:, :10])
    with pytest.raises(RenderError, match="differ in shape"):
        compare_point_caches(tmp_path / "a.npy", tmp_path / "c.npy")
    np.save(tmp_path / "o.npy", np.array([{"x": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(RenderError, match="point cache"):
        compare_point_caches(tmp_path / "a.npy", tmp_path / "o.npy")


def test_bad_thresholds_name_the_bad_one(tmp_path):
    with pytest.raises(RenderError, match=r"^max_fraction must lie in \[0, 1\], got 2.0$"):
        compare_sequences(tmp_path, tmp_path, max_fraction=2.0)
    with pytest.raises(RenderError, match=r"^threshold must be >= 0, got -1$"):
        compare_sequences(tmp_path, tmp_path, threshold=-1)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), d=st.floats(1e-6, 100.0), data=st.data())
def test_takes_compare_by_label_whatever_the_column_order(seed, d, data):
    """A take against itself with its markers in another order: every distance 0; one sample moved
    by d: that frame's distance is d, at that marker; a sample missing in one take only fails its
    frame."""
    from mimika.engine.records import Take
    from mimika.render.diff import compare_takes

    rng = np.random.default_rng(seed)
    F, m = data.draw(st.integers(1, 30)), data.draw(st.integers(1, 12))
    pos = rng.normal(0, 50, (F, m, 3))
    a = Take(tuple(f"m{i}" for i in range(m)), pos, 60.0, first_frame=5)
    perm = rng.permutation(m)
    b = Take(tuple(a.labels[i] for i in perm), pos[:, perm], 60.0, first_frame=5)
    same = compare_takes(a, b, tolerance=0.0)
    assert same.passed and max(same.max_distance) == 0.0
    f, k = data.draw(st.integers(0, F - 1)), data.draw(st.integers(0, m - 1))
    moved = pos.copy()
    u = rng.normal(size=3)
    moved[f, k] += d * u / np.linalg.norm(u)
    g = compare_takes(a, Take(a.labels, moved, 60.0, first_frame=5), tolerance=d / 2)
    np.testing.assert_allclose(g.max_distance[f], d, rtol=1e-9, atol=1e-9)
    assert g.worst_point[f] == k and g.failed() == (5 + f,)
    gap = pos.copy()
    gap[f, k] = np.nan
    h = compare_takes(a, Take(a.labels, gap, 60.0, first_frame=5))
    assert not h.passed and h.nan_mismatch[f] == 1 and h.failed() == (5 + f,)
