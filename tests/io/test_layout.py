"""Marker layout files: the sample reads, round-trips, and bad files give one clear line."""

from __future__ import annotations

import pytest

from mimika.errors import LayoutError
from mimika.io import format_layout, read_layout

ANIMFACE_LABELS = (
    "ForeHead_M ForeHead_L ForeHead_R Leyebrow_M Leyebrow_Inside Leyebrow_Outside Eyebrow_Center "
    "Reyebrow_M Reyebrow_Inside Reyebrow_Outside NoseTop NoseHead NoseHead_L NoseHead_R Leye_Up "
    "Leye_Down Leye_Inside Leye_Outside Reye_Up Reye_Down Reye_Inside Reye_Outside Lcheek_Up "
    "Lcheek_Down Lcheek_Outside Rcheek_up Rcheek_Down Rcheek_Outside Mouth_Up Mouth_Down Mouth_UpL1 "
    "Mouth_Lend Mouth_UpR1 Mouth_Rend Mouth_DownL Mouth_DownR Chin Chin_R1 Chin_R2 Chin_L1 Chin_L2"
).split()


def test_animface_layout(layout_path):
    lay = read_layout(layout_path)
    assert list(lay.labels) == ANIMFACE_LABELS
    assert set(lay.rigid) == {"ForeHead_M", "ForeHead_L", "ForeHead_R", "NoseTop"}
    assert lay.marker_on("pronasale") == "NoseHead" and lay.marker_on("pogonion") == "Chin"
    # subject's left is +X: the L eye corners carry the _L fiducials
    assert lay.fiducials["Leye_Inside"] == "endocanthion_L"
    assert set(lay.groups["upper_lip"]).isdisjoint(lay.groups["lower_lip"])
    assert ("upper_lip", "lower_lip") in lay.separations


def test_format_round_trip(layout_path, tmp_path):
    lay = read_layout(layout_path)
    p = tmp_path / "copy.toml"
    p.write_text(format_layout(lay))
    assert read_layout(p) == lay


def test_hand_triangles_round_trip(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text('[markers]\na = {}\nb = {}\n"c d" = {}\n[triangulation]\ntriangles = [["a", "b", "c d"]]\n')
    lay = read_layout(p)
    assert lay.triangles == (("a", "b", "c d"),)
    q = tmp_path / "u.toml"
    q.write_text(format_layout(lay))
    assert read_layout(q) == lay


@pytest.mark.parametrize(
    "text, match",
    [
        ("[markers\n", "syntax error"),
        ("[layout]\nname = 'x'\n", "at least one marker"),
        ("[markers]\na = {}\n[extra]\n", r"unknown tables \['extra'\]"),
        ("[markers]\na = { group = ['x'] }\n", r"unknown keys \['group'\] in markers.a"),
        ("[markers]\na = { groups = 'x' }\n", "list of strings"),
        ("[markers]\na = { fiducial = 'nose' }\n", "must be one of"),
        ("[markers]\na = 3\n", "must be a table"),
        ("[layout]\nseparations = [['a']]\n[markers]\na = {}\n", "pairs"),
        # a typo in a group name would silently drop the lips rule
        ("[layout]\nseparations = [['nosuch', 'lo']]\n[markers]\na = { groups = ['up'] }\nb = { groups = ['lo'] }\n",
         r"layout.separations name groups no marker has: \['nosuch'\]; the layout's groups are \['lo', 'up'\]"),
        ("[markers]\na = {}\n[triangulation]\ntriangles = [['a', 'b', 'c']]\n", "not in the layout"),
    ],
)
def test_bad_layouts(tmp_path, text, match):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(LayoutError, match=match) as exc:
        read_layout(p)
    assert "\n" not in str(exc.value) and str(p) in str(exc.value)


def test_a_layout_nested_too_deep_to_parse_is_one_line(tmp_path):
    p = tmp_path / "deep.toml"
    p.write_text("a = " + "[" * 100_000 + "]" * 100_000)
    with pytest.raises(LayoutError, match="nested too deep to parse") as exc:
        read_layout(p)
    assert "\n" not in str(exc.value)


def test_binary_layout(tmp_path):
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(LayoutError, match="UTF-8"):
        read_layout(p)


def test_format_layout_quotes_non_ascii_labels_and_escapes_control_characters(tmp_path):
    """A bare key 'Lèvre' or a raw control character is invalid TOML that read_layout refused."""
    from mimika.engine import MarkerLayout
    from mimika.io.layout import format_layout

    layout = MarkerLayout(("Lèvre", "日本", "A²", "tab\there", 'q"x'), groups={"g": ("Lèvre",)}, name="n\x01ame")
    path = tmp_path / "l.toml"
    path.write_text(format_layout(layout), encoding="utf-8")
    back = read_layout(path)
    assert back.labels == layout.labels and back.name == layout.name and back.groups == {"g": ("Lèvre",)}
