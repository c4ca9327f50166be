"""Burn-ins (``mimika.render.burnin``): the template is checked, only the box changes, the text
shows on any background, the same text gives the same pixels."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mimika.errors import RenderError
from mimika.render.burnin import DEFAULT_TEMPLATE, BurnIn


def _changed(a, b) -> np.ndarray:
    return np.argwhere((a != b).any(axis=-1))


def test_the_default_text_and_format_specs():
    assert BurnIn().text("Jaw", 442, 441 / 60, 60.0) == "Jaw  frame 442  7.350 s"
    assert BurnIn("{take}_{frame:05d} @{rate:g}Hz {time:.1f}").text("Nose", 7, 0.1, 60.0) == "Nose_00007 @60Hz 0.1"
    assert BurnIn().template == DEFAULT_TEMPLATE
    assert BurnIn("{take}|").text("Jaw\nv2\r\n", 1, 0.0, 60.0) == "Jaw v2|"  # a name is burnt in on one line


@pytest.mark.parametrize(("template", "needle"), [
    ("{shot} {frame}", "fields must be {take}, {frame}, {time}, {rate}, got {shot}"),
    ("{take.upper}", "got {take.upper}"),
    ("{frame[0]}", "got {frame[0]}"),
    ("{take", "balanced braces"),
    ("{frame:.2q}", "must format"),
    ("{take}\n{frame}", "one line"),
    (42, "must be text, got int"),
    # a field inside a format spec escaped the field check: KeyError, IndexError tracebacks, or a
    # width of the frame number (a line of 65,535 characters at frame 65535)
    ("{frame:{shot}}", "format specs must be plain, like {frame:05d}, got {frame:{shot}}"),
    ("{frame:{}}", "format specs must be plain"),
    ("{frame:{frame}d}", "format specs must be plain"),
    # a line Pillow refuses (ValueError: too many characters) or one that takes a gigabyte to format
    ("{frame:20000000d}", "a line of at most 4096 characters, got the width or precision {frame:20000000d}"),
    ("{frame:999999999d}", "a line of at most 4096 characters"),
    ("{time:.5000f}", "a line of at most 4096 characters"),
    ("{take} {take:>4096}", "a line of at most 4096 characters, got 4101"),
    # a width of over 4300 digits: int() of it raised ValueError (a traceback)
    ("{frame:" + "9" * 5000 + "d}", "a line of at most 4096 characters, got the width or precision"),
])
def test_a_bad_template_is_refused_in_one_line(template, needle):
    with pytest.raises(RenderError) as exc:
        BurnIn(template)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_only_the_box_at_the_bottom_left_changes_and_it_is_opaque_on_a_transparent_frame(rng):
    frame = rng.integers(0, 256, size=(480, 640, 4), dtype=np.uint8)
    frame[..., 3] = 0  # a transparent background
    b = BurnIn()
    out = b.draw(frame, b.text("Jaw", 442, 7.35, 60.0))
    assert out.shape == frame.shape and out.dtype == np.uint8
    where = _changed(out, frame)
    (y0, x0), (y1, x1) = where.min(axis=0), where.max(axis=0)
    assert y1 < 480 and y0 > 480 - 40 and x0 < 10 and 100 < x1 < 320  # 17 px text at 480 px: a strip at the bottom left
    box = out[y0:y1 + 1, x0:x1 + 1]
    assert (box[..., 3] == 255).all()
    assert (box[..., :3] >= 250).all(axis=-1).sum() > 50  # white glyphs
    assert (box[..., :3] <= np.ceil(0.4 * 255)).all(axis=-1).mean() > 0.5  # the darkened box around them
    np.testing.assert_array_equal(out, b.draw(frame, b.text("Jaw", 442, 7.35, 60.0)))  # the same pixels again
    other = b.draw(frame, b.text("Jaw", 443, 7.35 + 1 / 60, 60.0))
    assert _changed(other, out).size and (_changed(other, out)[:, 0] >= y0).all()


@given(h=st.integers(1, 120), w=st.integers(1, 160), channels=st.sampled_from([3, 4]),
       text=st.text(st.characters(blacklist_categories=("Cs",)), max_size=40))  # any text a take name may hold
def test_any_frame_size_keeps_its_shape_and_changes_only_its_bottom_left(h, w, channels, text):
    frame = np.full((h, w, channels), 200, np.uint8)
    out = BurnIn().draw(frame, text)
    assert out.shape == frame.shape
    where = _changed(out, frame)
    if where.size:
        pad = max(2, max(8, round(h / 28)) // 3)
        assert where[:, 0].max() < h - pad + 1 and where[:, 1].min() >= min(pad, w - 1)


def test_a_frame_that_is_not_uint8_rgb_or_rgba_is_refused():
    with pytest.raises(RenderError, match=r"an \(H, W, 3\|4\) uint8 frame, got \(4, 4\) float64"):
        BurnIn().draw(np.zeros((4, 4)), "x")


@pytest.mark.parametrize("take", ["Jaw_é", "顔_テイク", "Ünïcødé 😀"])
def test_a_take_name_outside_ascii_draws_boxes_in_the_strip_and_does_not_fail(take):
    """Pillow's default font has ASCII glyphs only (docs/render.md): the other characters are
    drawn as boxes, in the same bottom-left strip, the same pixels each time."""
    frame = np.full((120, 160, 3), 128, np.uint8)
    b = BurnIn()
    out = b.draw(frame, b.text(take, 1, 0.0, 60.0))
    where = _changed(out, frame)
    assert where.size and where[:, 0].min() > 120 - 20 and where[:, 1].min() < 10
    np.testing.assert_array_equal(out, b.draw(frame, b.text(take, 1, 0.0, 60.0)))


FONT = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"  # Debian's fonts-dejavu-core
needs_font = pytest.mark.skipif(not __import__("os").path.isfile(FONT), reason=f"no {FONT} on this machine")


@needs_font
def test_a_font_file_draws_the_glyphs_the_default_font_lacks():
    """Pillow's default font draws ``é`` and ``ж`` as the same empty box; a font file that has
    them draws each as itself, in the same bottom-left strip, the same pixels each time."""
    frame = np.full((120, 160, 3), 128, np.uint8)
    plain, own = BurnIn(), BurnIn(font=FONT)
    np.testing.assert_array_equal(plain.draw(frame, "Jaw_é"), plain.draw(frame, "Jaw_ж"))
    a, b = own.draw(frame, "Jaw_é"), own.draw(frame, "Jaw_ж")
    assert (a != b).any() and (a != own.draw(frame, "Jaw_e")).any()
    where = _changed(a, frame)
    assert where[:, 0].min() > 120 - 20 and where[:, 1].min() < 10
    np.testing.assert_array_equal(a, BurnIn(font=FONT).draw(frame, "Jaw_é"))
    assert (a != plain.draw(frame, "Jaw_é")).any()


def test_a_bad_font_is_refused_in_one_line(tmp_path):
    (tmp_path / "notes.ttf").write_text("not a font")
    for font, needle in ((tmp_path / "none.ttf", "which does not exist"), (tmp_path, "a folder"),
                         (tmp_path / "notes.ttf", "which FreeType cannot read"), (3, "the path of a font file, got int")):
        with pytest.raises(RenderError) as exc:
            BurnIn(font=font)
        assert needle in str(exc.value) and "\n" not in str(exc.value), exc.value


@needs_font
def test_a_font_file_changed_since_is_read_anew(tmp_path):
    """The font is the file's content when the BurnIn is made, not what a process read at that
    path before: another font copied onto the path draws as that font (a job keys its frames by
    the font's content), a file that is no longer a font is refused, and a face already made is
    not changed by a file rewritten in place under it."""
    frame = np.full((120, 160, 3), 128, np.uint8)
    bold = FONT.replace("DejaVuSans.ttf", "DejaVuSans-Bold.ttf")
    if not __import__("os").path.isfile(bold):
        pytest.skip(f"no {bold} on this machine")
    p = tmp_path / "house.ttf"
    p.write_bytes(open(FONT, "rb").read())
    first = BurnIn(font=p)
    regular = first.draw(frame, "Jaw 42")
    np.testing.assert_array_equal(regular, BurnIn(font=FONT).draw(frame, "Jaw 42"))
    with open(p, "r+b") as fh:  # rewritten in place: the same inode, another font
        fh.write(open(bold, "rb").read())
    np.testing.assert_array_equal(BurnIn(font=p).draw(frame, "Jaw 42"), BurnIn(font=bold).draw(frame, "Jaw 42"))
    np.testing.assert_array_equal(first.draw(frame, "Jaw 42"), regular)
    p.write_text("not a font any more")
    with pytest.raises(RenderError, match="which FreeType cannot read"):
        BurnIn(font=p)
