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


@pytest.mark.parametrize("shape", [(0, 0), (0, 5), (3, 0)])
def test_an_empty_image_is_refused_and_nothing_is_written(tmp_path, shape):
    with pytest.raises(ExportError, match="at least 1x1 pixels"):
        write_png(tmp_path / "a.png", np.zeros(shape + (4,), np.uint8))
    with pytest.raises(ExportError, match="at least 1x1 pixels"):
        write_exr(tmp_path / "a.exr", np.zeros(shape + (4,), np.float32))
    assert list(tmp_path.iterdir()) == []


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


def test_16_bit_grey_png_is_refused_not_clipped(tmp_path):
    """Pillow's convert('RGBA') clips 16-bit grey to 255: two different 16-bit frames would diff
    as equal. Refused with what was expected."""
    from PIL import Image

    from mimika.errors import RenderError

    p = tmp_path / "g16.png"
    Image.fromarray(np.full((4, 4), 40000, dtype=np.uint16)).save(p)
    with pytest.raises(RenderError, match=r"expected an 8-bit PNG \(grey, RGB or RGBA\), got mode 'I;16"):
        read_png(p)


def test_uint16_images_compare_in_image_units():
    from mimika.render.diff import compare_images

    a = np.zeros((4, 4, 3), dtype=np.uint16)
    b = a.copy()
    b[0, 0, 0] = 65535
    fd, _ = compare_images(a, b)
    assert fd.max_abs == 1.0 and fd.pixels_over == 1  # 65535 counts = 1.0, the same scale as 255 in uint8
    b[0, 0, 0] = 100  # 0.0015 < 2/255: not a change
    assert compare_images(a, b)[0].pixels_over == 0
    # the strided (float) path agrees
    assert compare_images(a[:, ::2], b[:, ::2])[0].max_abs == compare_images(a[:, ::2].copy(), b[:, ::2].copy())[0].max_abs
