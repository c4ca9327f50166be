"""Shared CLI argument types: frame ranges and output patterns."""

from __future__ import annotations

import pytest

from mimika.cli.common import OutputPattern, parse_frame_range


@pytest.mark.parametrize(
    "text, first, last, want",
    [
        ("1:5", 1, 10, [1, 2, 3, 4, 5]),
        ("1:9x4", 1, 10, [1, 5, 9]),
        ("8:", 1, 10, [8, 9, 10]),
        (":3", 1, 10, [1, 2, 3]),
        ("4", 1, 10, [4]),
        ("x5", 1, 12, [1, 6, 11]),
        # comma lists: the union, increasing, each frame once
        ("1,442,801,1211", 1, 1590, [1, 442, 801, 1211]),
        ("9,1:3", 1, 10, [1, 2, 3, 9]),
        ("1:9x4,5:6", 1, 10, [1, 5, 6, 9]),
        ("3,3,3", 1, 10, [3]),
    ],
)
def test_frame_ranges(text, first, last, want):
    assert parse_frame_range(text).resolve(first, last) == want


@pytest.mark.parametrize("text", ["", "a:b", "5:1", "1:4x0", "1-4", "1,,3", "1,", ",2", "1,5:2"])
def test_bad_frame_ranges(text):
    with pytest.raises(ValueError, match="frame"):
        parse_frame_range(text)


def test_range_outside_take():
    with pytest.raises(ValueError, match="within the take's frames 1:10"):
        parse_frame_range("5:20").resolve(1, 10)
    with pytest.raises(ValueError, match=r"frame range 20:20x1 must lie within the take's frames 1:10"):
        parse_frame_range("1,20").resolve(1, 10)  # each part must


def test_a_plain_range_reads_and_prints_as_before_lists():
    """One part: no rest, and the same text (job keys hash it), so existing jobs keep their keys."""
    r = parse_frame_range("1:240x2")
    assert r.rest == () and str(r) == "1:240x2" and not parse_frame_range(":").bounded
    lst = parse_frame_range("1, 442 ,801:811x5")
    assert str(lst) == "1:1x1,442:442x1,801:811x5" and parse_frame_range(str(lst)) == lst and lst.bounded


def test_output_patterns():
    assert OutputPattern("out.####.png").path(7) == "out.0007.png"
    assert OutputPattern("f_##.exr").path(123) == "f_123.exr"
    assert OutputPattern("frame.png").path(3) == "frame.0003.png"
    assert OutputPattern("out.####.png").suffix == "png"
    # the CLI's -o: the frame run is added once, so the summary line and --preview see the files' pattern
    from mimika.cli.common import output_pattern_type

    assert output_pattern_type("out/f.png").pattern == "out/f.####.png"
    assert output_pattern_type("out.v2/f").pattern == "out.v2/f.####"
    assert output_pattern_type("f_##.exr").pattern == "f_##.exr"
