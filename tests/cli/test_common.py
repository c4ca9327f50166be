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
    ],
)
def test_frame_ranges(text, first, last, want):
    assert parse_frame_range(text).resolve(first, last) == want


@pytest.mark.parametrize("text", ["", "a:b", "5:1", "1:4x0", "1-4"])
def test_bad_frame_ranges(text):
    with pytest.raises(ValueError, match="frame"):
        parse_frame_range(text)


def test_range_outside_take():
    with pytest.raises(ValueError, match="within the take's frames 1:10"):
        parse_frame_range("5:20").resolve(1, 10)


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
