"""PNG and OpenEXR files: round trips, contiguity, sRGB transfer functions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mimika.errors import ExportError, RenderError
from mimika.render.images import linear_to_srgb, read_exr, read_image, read_png, srgb_to_linear, write_exr, write_png


def test_png_round_trip_is_exact(tmp_path, rng):
    img = rng.integers(0, 256, size=(17, 23, 4), dtype=np.uint8)
    p = write_png(tmp_path / "a.png", img)
    np.testing.assert_array_equal(read_png(p), img)
    np.testing.assert_array_equal(read_image(p), img)


def test_png_same_pixels_same_bytes(tmp_path, rng):
    img = rng.integers(0, 256, size=(9, 8, 4), dtype=np.uint8)
    a, b = write_png(tmp_path / "a.png", img), write_png(tmp_path / "b.png", img.copy())
    assert a.read_bytes() == b.read_bytes()


def test_png_refuses_float(tmp_path):
    with pytest.raises(ExportError, match="uint8"):
        write_png(tmp_path / "a.png", np.zeros((4, 4, 4), np.float32))
    assert not (tmp_path / "a.png").exists()


def test_exr_round_trip_from_non_contiguous_views(tmp_path, rng):
    """Flipped and sliced views (the OpenEXR garbage trap) come back exactly."""
    big = rng.random((12, 10, 8)).astype(np.float32)
    rgba = np.flipud(big[..., :4])  # non-contiguous
    z = big[..., 4] * 1000  # strided
    n = big[..., 5:8][:, ::-1]
    p = write_exr(tmp_path / "f.exr", rgba, z=z, normals=n)
    d = read_exr(p)
    np.testing.assert_array_equal(d["RGBA"], rgba)
    np.testing.assert_array_equal(d["Z"], z)
    np.testing.assert_array_equal(d["N"], n)
    np.testing.assert_array_equal(read_image(p), rgba)


def test_exr_shape_errors(tmp_path):
    with pytest.raises(ExportError, match=r"Z must be \(2, 3\)"):
        write_exr(tmp_path / "f.exr", np.zeros((2, 3, 4)), z=np.zeros((3, 2)))


def test_unknown_image_kind(tmp_path):
    with pytest.raises(RenderError, match="expected a .png or .exr"):
        read_image(tmp_path / "x.tif")


@given(st.lists(st.floats(0, 1), min_size=1, max_size=50))
def test_srgb_transfer_functions_are_inverse(vals):
    v = np.array(vals, dtype=np.float32)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(v)), v, atol=2e-6)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(v)), v, atol=2e-6)
