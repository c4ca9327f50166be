"""Motive CSV exports: the real takes written in OptiTrack's layout (Format Version 1.0, 1.23 and
1.25 headers, rigid bodies, their constraints, unlabelled markers beside the face markers) read
back to the take."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mimika.engine.records import Take
from mimika.errors import MimikaWarning, TakeFormatError
from mimika.io import read_take
from mimika.io.csvtake import read_csv
from mimika.io.motive import read_motive_csv
from mimika.io.takes import sniff_take

from tests.io.test_csv import gappy

UNITS = {"Meters": 1000.0, "Centimeters": 10.0, "Millimeters": 1.0}


def motive_export(take: Take, path, *, version="1.23", units="Meters", asset="Face", others=True,
                  row_names="second", eol="\r\n", settings=None, pad=0, head_rigid=True) -> None:
    """A take written the way Motive lays out a CSV export (OptiTrack's "Data Export: CSV").

    ``row_names``: where the Type/Name/ID row names stand ("second": ``,Type,...`` as Motive 2
    and 3 write; "first": ``Type,,...``; "none": Format Version 1.0, no row names). ``others``
    adds, around the face markers, a rigid body with its constraints and physical markers and
    two unlabelled markers, as a head-rig capture exports them.
    """
    scale = UNITS.get(units, 1.0)
    F = take.n_frames
    rng = np.random.default_rng(7)
    cols = []  # (type, name, id, component, axis, values (F,))

    def add(kind, name, ident, comp, axes, values):
        for k, ax in enumerate(axes):
            cols.append((kind, name, ident, comp, ax, values[:, k]))

    head = np.nanmean(take.positions, axis=1) / scale
    if others and head_rigid:
        quat = np.tile([0.0, 0.0, 0.0, 1.0], (F, 1))
        add("Rigid Body", "Head", "1", "Rotation", "XYZW", quat)
        add("Rigid Body", "Head", "1", "Position", "XYZ", head)
        add("Rigid Body", "Head", "1", "Mean Marker Error", ("",), np.full((F, 1), 0.0004))
        for k in range(3):
            p = head + (k + 1) * 0.01
            add("Rigid Body Marker", f"Head:Marker{k + 1}", f"1:{k + 1}", "Position", "XYZ", p)
            add("Rigid Body Marker", f"Head:Marker{k + 1}", f"1:{k + 1}", "Marker Quality", ("",), np.ones((F, 1)))
    for j, lab in enumerate(take.labels):
        add("Marker", f"{asset}:{lab}" if asset else lab, f"{asset}:{j + 100}", "Position", "XYZ",
            take.positions[:, j] / scale)
        if others and j == 3:
            junk = rng.normal(size=(F, 3))
            junk[F // 2:] = np.nan
            add("Marker", "Unlabeled 1001", "1001", "Position", "XYZ", junk)
    if others:
        add("Marker", "Unlabeled 1002", "1002", "Position", "XYZ", rng.normal(size=(F, 3)))
    n = len(cols)
    frames = take.first_frame + np.arange(F)
    base = {"Format Version": version, "Take Name": "Face_001", "Take Notes": "",
            "Capture Frame Rate": f"{take.rate:.6f}", "Export Frame Rate": f"{take.rate:.6f}",
            "Capture Start Time": "2026-12-15 09.41.56.863 AM", "Capture Start Frame": "46317",
            "Total Frames in Take": str(F), "Total Exported Frames": str(F), "Rotation Type": "Quaternion",
            "Length Units": units, "Coordinate Space": "Global"}
    base.update(settings or {})
    lines = [",".join(f"{k},{v}" for k, v in base.items() if v is not None), ""]
    rows = [("Type", [c[0] for c in cols]), ("Name", [c[1] for c in cols]), ("ID", [c[2] for c in cols])]
    if version >= "1.25":
        rows.append(("Parent", ["" for _ in cols]))
    for name, cells in rows:
        if row_names == "second":
            lines.append("," + name + "," + ",".join(cells))
        elif row_names == "first":
            lines.append(name + ",," + ",".join(cells))
        else:
            lines.append(",," + ",".join(cells))
    lines.append(",," + ",".join(c[3] for c in cols))
    lines.append("Frame,Time (Seconds)," + ",".join(c[4] for c in cols) + "," * pad)
    block = np.column_stack([c[5] for c in cols])
    for i in range(F):
        cells = [str(frames[i]), f"{i / take.rate:.6f}"]
        cells += ["" if np.isnan(v) else f"{v:.6f}" for v in block[i]]
        lines.append(",".join(cells) + "," * pad)
    assert all(ln.count(",") == n + 1 + pad for ln in lines[-F:])
    path.write_bytes((eol.join(lines) + eol).encode("utf-8"))


@pytest.fixture
def jaw(animface_dir, rng):
    src = read_take(animface_dir / "Jaw.c3d")
    return gappy(Take(src.labels, src.positions[:120], src.rate), rng, first=0)


@pytest.mark.parametrize("version,row_names", [("1.23", "second"), ("1.25", "second"), ("1.0", "none"),
                                              ("1.21", "first")])
def test_a_real_take_in_motive_layout_reads_back(jaw, tmp_path, version, row_names):
    path = tmp_path / "face.csv"
    motive_export(jaw, path, version=version, row_names=row_names)
    assert sniff_take(path) == "motive"
    back = read_take(path)
    assert back.labels[:len(jaw.labels)] == jaw.labels  # "Face:" stripped, unlabelled markers left out
    assert back.labels[len(jaw.labels):] == ()  # the rigid body's constraints are not markers
    assert back.rate == 60.0 and back.first_frame == 0
    np.testing.assert_array_equal(back.missing, jaw.missing)
    np.testing.assert_allclose(back.positions, jaw.positions, rtol=0, atol=5.01e-4)  # 6 decimals of a metre
    np.testing.assert_array_equal(read_csv(path).positions, back.positions)
    np.testing.assert_array_equal(read_motive_csv(path).positions, back.positions)


@pytest.mark.parametrize("units", sorted(UNITS))
def test_length_units(jaw, tmp_path, units):
    path = tmp_path / "u.csv"
    motive_export(jaw, path, units=units, others=False)
    np.testing.assert_allclose(read_take(path).positions, jaw.positions, rtol=0, atol=5.01e-4 * UNITS[units] / 1000)


def test_units_override_and_missing_units(jaw, tmp_path):
    path = tmp_path / "u.csv"
    motive_export(jaw, path, units="Millimeters")
    np.testing.assert_allclose(read_take(path, units="cm").positions, 10 * read_take(path).positions)
    old = tmp_path / "old.csv"
    motive_export(jaw, old, version="1.0", row_names="none", settings={"Length Units": None})
    with pytest.warns(MimikaWarning, match="no Length Units; taking metres"):
        back = read_take(old)
    np.testing.assert_allclose(back.positions, jaw.positions, rtol=0, atol=5.01e-4)
    bad = tmp_path / "inch.csv"
    motive_export(jaw, bad, settings={"Length Units": "Inches"})
    with pytest.raises(TakeFormatError, match=r"line 1: expected Length Units one of .*'Meters'.*, got 'Inches'"):
        read_take(bad)


def test_prefixes_kept_when_two_subjects_share_labels(jaw, tmp_path):
    two = Take(jaw.labels[:3], jaw.positions[:, :3], jaw.rate, first_frame=0)
    path = tmp_path / "two.csv"
    motive_export(two, path, others=False, asset="A")
    ln = lines_of(path)
    first, second = two.labels[:2]
    ln[3] = ln[3].replace(f"A:{first},", f"B:{second},", 3)  # subject B's marker has A's second marker's label
    path.write_text("\n".join(ln) + "\n")
    assert read_take(path).labels == (f"B:{second}", f"A:{second}", f"A:{two.labels[2]}")


def test_padded_rows_lf_and_a_byte_order_mark(jaw, tmp_path):
    path = tmp_path / "pad.csv"
    motive_export(jaw, path, pad=11, eol="\n")
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert sniff_take(path) == "motive"
    np.testing.assert_allclose(read_take(path).positions, jaw.positions, rtol=0, atol=5.01e-4)


def test_a_last_column_without_an_axis_is_part_of_the_header(jaw, tmp_path):
    """A rigid body's Mean Marker Error (or a Marker Quality) as the last column has no axis in the
    Frame row, only its trailing comma: the data rows fill it, and they are not too long."""
    path = tmp_path / "last.csv"
    motive_export(jaw, path, others=False, eol="\n")
    ln = lines_of(path)  # 3-5 Type/Name/ID, 6 components, 7 Frame
    for k, cell in ((2, "Rigid Body"), (3, "Head"), (4, "2"), (5, "Mean Marker Error"), (6, "")):
        ln[k] += "," + cell
    ln[7:] = [row + ",0.000400" for row in ln[7:]]
    path.write_text("\n".join(ln) + "\n")
    np.testing.assert_allclose(read_take(path).positions, jaw.positions, rtol=0, atol=5.01e-4)
    ln[9] += ",0.5"  # a cell past the header is still refused
    path.write_text("\n".join(ln) + "\n")
    with pytest.raises(TakeFormatError, match=r"line 10: expected 126 cells like the Frame row, got 127"):
        read_take(path)


@pytest.mark.parametrize("key,value", [("Take Name", "Face, take 2"), ("Take Notes", "chin marker loose, re-glued")])
def test_settings_are_found_by_name_past_an_unquoted_comma(jaw, tmp_path, key, value):
    """A comma in a Take Name or Take Notes shifts the later name, value pairs by one cell: the
    unit and rates are still read (not lost to a warning and taken as metres)."""
    path = tmp_path / "comma.csv"
    motive_export(jaw, path, units="Millimeters", settings={key: value}, eol="\n")
    assert f"{key},{value}," in path.read_text()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = read_take(path)
    np.testing.assert_allclose(back.positions, jaw.positions, rtol=0, atol=5.01e-7)
    assert back.rate == 60.0


def test_quoted_take_notes_over_several_lines(jaw, tmp_path):
    """CSV quoting lets a Take Notes cell hold commas and line breaks: the header is still read,
    and a cell the csv module cannot read is refused in one line, not an IndexError or csv.Error."""
    path = tmp_path / "notes.csv"
    motive_export(jaw, path, units="Millimeters", settings={"Take Notes": '"chin loose,\nre-glued"'}, eol="\n")
    back = read_take(path)
    np.testing.assert_allclose(back.positions, jaw.positions, rtol=0, atol=5.01e-7)
    assert back.rate == 60.0
    motive_export(jaw, path, settings={"Take Notes": '"' + "x" * 140_000 + '"'}, eol="\n")
    with pytest.raises(TakeFormatError, match=r"lines 1-7: expected Motive's header rows, got a cell CSV cannot "
                                              r"read: field larger than field limit") as info:
        read_take(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_thousands_of_unlabelled_columns_are_not_parsed(jaw, tmp_path):
    """A long take leaves thousands of unlabelled markers (each fragment its own columns, mostly
    empty). Only the labelled markers' cells are parsed: memory stays a few times the file (it
    was about 19 times, and 60 s for a 230 MB export), and an error names the file's column."""
    import tracemalloc

    path = tmp_path / "wide.csv"
    motive_export(jaw, path, others=False, eol="\n")
    ln = lines_of(path)  # 3-5 Type/Name/ID, 6 components, 7 Frame: unlabelled markers go first
    n = 1500
    extra = {2: ["Marker"] * 3 * n, 3: [f"Unlabeled {1000 + u}" for u in range(n) for _ in "XYZ"],
             4: [str(1000 + u) for u in range(n) for _ in "XYZ"], 5: ["Position"] * 3 * n, 6: ["X", "Y", "Z"] * n}
    for k, cells in extra.items():
        row = ln[k].split(",")
        ln[k] = ",".join(row[:2] + cells + row[2:])
    rng = np.random.default_rng(3)
    for i in range(7, len(ln)):
        cells = [""] * (3 * n)
        for u in rng.choice(n, size=30, replace=False):
            cells[3 * u:3 * u + 3] = ["0.123456", "1.234567", "-0.345678"]
        row = ln[i].split(",")
        ln[i] = ",".join(row[:2] + cells + row[2:])
    path.write_text("\n".join(ln) + "\n")
    size = path.stat().st_size
    tracemalloc.start()
    try:
        back = read_take(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    np.testing.assert_allclose(back.positions, jaw.positions, rtol=0, atol=5.01e-4)
    assert peak < 8 * size, (peak, size)
    cells = ln[12].split(",")
    cells[2 + 3 * n + 4] = "abc"
    ln[12] = ",".join(cells)
    path.write_text("\n".join(ln) + "\n")
    with pytest.raises(TakeFormatError, match=rf"line 13, column {3 + 3 * n + 4}: expected a number or an empty "
                                              r"cell, got 'abc'"):
        read_take(path)
    cells[2 + 3 * n + 4] = "inf"
    ln[12] = ",".join(cells)
    path.write_text("\n".join(ln) + "\n")
    with pytest.raises(TakeFormatError, match=rf"line 13, column {3 + 3 * n + 4}: expected a finite number, got inf"):
        read_take(path)


def test_layouts_of_real_exports_1_21_and_1_24(tmp_path):
    """Header variants seen in real exports: 1.21 with unnamed rows, quoted IDs, a plain 'Time'
    column, 'Unlabeled:108' and a rigid body's Error Per Marker and Marker Quality columns; 1.24
    with a TimeCode column after the time (its cells are not numbers and are not read)."""
    old = ("Format Version,1.21,Take Name,Take 1,Capture Frame Rate,120.000000,Export Frame Rate,120.000000,"
           "Total Frames in Take,2,Total Exported Frames,2,Rotation Type,Quaternion,Length Units,Meters,"
           "Coordinate Space,Global\n\n"
           ",,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,"
           "Rigid Body Marker,Rigid Body Marker,Rigid Body Marker,Rigid Body Marker,Marker,Marker,Marker,Marker,Marker,"
           "Marker\n"
           ",,RB,RB,RB,RB,RB,RB,RB,RB,RB_1,RB_1,RB_1,RB_1,Unlabeled:108,Unlabeled:108,Unlabeled:108,RB:Marker1,"
           "RB:Marker1,RB:Marker1\n"
           ",," + ",".join(['"CF51"'] * 12 + ['"8392"'] * 3 + ['"8393"'] * 3) + "\n"
           ",,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Error Per Marker,Position,Position,"
           "Position,Marker Quality,Position,Position,Position,Position,Position,Position\n"
           "Frame,Time,X,Y,Z,W,X,Y,Z,,X,Y,Z,,X,Y,Z,X,Y,Z\n"
           "0,0.000000,0,0,0,-1,0.06,0.02,0.08,0.000004,0.01,0.02,0.01,0.99,-0.7,0.7,2.8,0.011,0.021,0.012\n"
           "1,0.008333,0,0,0,-1,0.06,0.02,0.08,0.000011,0.01,0.02,0.01,0.99,,,,0.011,0.021,0.013\n")
    path = tmp_path / "v121.csv"
    path.write_text(old)
    back = read_take(path)
    assert back.labels == ("Marker1",) and back.rate == 120.0 and back.first_frame == 0
    np.testing.assert_allclose(back.positions[:, 0], [[11, 21, 12], [11, 21, 13]])
    new = ("Format Version,1.24,Take Name,t,Capture Frame Rate,120.000000,Export Frame Rate,120.000000,"
           "Total Exported Frames,2,Length Units,Centimeters,Coordinate Space,Global\n\n"
           ",Type,,Marker,Marker,Marker,Marker,Marker,Marker\n"
           ",Name,,Cam:Marker 001,Cam:Marker 001,Cam:Marker 001,Unlabeled 1189,Unlabeled 1189,Unlabeled 1189\n"
           ',ID,,"4C:1","4C:1","4C:1","1189","1189","1189"\n'
           ",,,Position,Position,Position,Position,Position,Position\n"
           "Frame,Time (Seconds),TimeCode,X,Y,Z,X,Y,Z\n"
           "0,0.000000,15:26:46:12.02,-92.0,311.5,134.1,,,\n"
           "1,0.008333,15:26:46:12.03,-92.0,311.5,,,,\n")
    path = tmp_path / "v124.csv"
    path.write_text(new)
    back = read_take(path)
    assert back.labels == ("Marker 001",)
    np.testing.assert_allclose(back.positions[0, 0], [-920, 3115, 1341])
    assert back.missing.tolist() == [[False], [True]]  # seen in X and Y only: missing as a whole, as every reader


def test_rate_falls_back_to_the_capture_rate_and_then_the_time_column(jaw, tmp_path):
    path = tmp_path / "r.csv"
    motive_export(jaw, path, settings={"Export Frame Rate": None})
    assert read_take(path).rate == 60.0
    motive_export(jaw, path, settings={"Export Frame Rate": None, "Capture Frame Rate": None})
    assert read_take(path).rate == 60.0


def lines_of(path):
    return path.read_text().splitlines()


@pytest.mark.parametrize("case,match", [
    ("no_labelled", r"expected labelled markers \(Type 'Marker', Position X, Y, Z\), got columns of type "
                    r"\['Marker', 'Rigid Body', 'Rigid Body Marker'\]: label the markers"),
    ("short_row", r"line 12: expected 151 cells like the Frame row, got 150"),
    ("extra_cell", r"line 12: expected 151 cells like the Frame row, got 152"),
    ("text_cell", r"line 13, column 23: expected a number or an empty cell, got 'abc'"),
    ("gap_in_frames", r"line 14: expected consecutive frame numbers, got 9 after 5"),
    ("cut_off", r"expected 120 rows \(Total Exported Frames\), got 119: a cut-off export\?"),
    ("wrong_rate", r"line 10: expected Time \(Seconds\) 0.033333 at 60 Hz \(Export Frame Rate\), got 0.008333"),
    ("bad_rate", r"line 1: expected a positive Export Frame Rate in Hz, got '0.000000'"),
    ("no_frame_row", r"expected a 'Frame,Time \(Seconds\),X,Y,Z,...' row within the first 64 lines"),
    ("no_y", r"line 7: expected Position X, Y and Z for every marker, got 'Face:\w+' with \['X', 'Z'\]"),
    ("twice_x", r"line 7, column 24: expected Position X, Y and Z once each for marker 'Face:\w+', got 'X' again"),
    ("no_name_row", r"expected Type and Name rows above the Frame row .*, got none for Name"),
])
def test_bad_exports_are_refused_in_one_line(jaw, tmp_path, case, match):
    path = tmp_path / f"{case}.csv"
    motive_export(jaw, path, eol="\n")
    ln = lines_of(path)  # line k is ln[k - 1]: 1 settings, 2 blank, 3-5 Type/Name/ID, 6 components, 7 Frame
    if case == "no_labelled":
        ln[3] = ln[3].replace("Face:", "Unlabeled ")
    elif case == "short_row":
        ln[11] = ln[11].rsplit(",", 1)[0]
    elif case == "extra_cell":
        ln[11] += ",1.0"
    elif case == "text_cell":
        cells = ln[12].split(",")
        j = next(k for k, c in enumerate(ln[3].split(",")) if c.startswith("Face:"))
        cells[j] = "abc"
        ln[12] = ",".join(cells)
    elif case == "gap_in_frames":
        ln[13] = "9" + ln[13][1:]
    elif case == "cut_off":
        ln = ln[:-1]
    elif case == "wrong_rate":
        cells = ln[9].split(",")
        cells[1] = "0.008333"
        ln[9] = ",".join(cells)
    elif case == "bad_rate":
        ln[0] = ln[0].replace("Export Frame Rate,60.000000", "Export Frame Rate,0.000000")
    elif case == "no_frame_row":
        ln[6] = "Fram" + ln[6][5:]
    elif case in ("no_y", "twice_x"):
        axes = ln[6].split(",")
        j = next(k for k, c in enumerate(ln[3].split(",")) if c.startswith("Face:"))
        axes[j + 1] = "" if case == "no_y" else "X"
        if case == "no_y":
            ln[5] = ",".join(c if k != j + 1 else "" for k, c in enumerate(ln[5].split(",")))
        ln[6] = ",".join(axes)
    elif case == "no_name_row":
        del ln[3]
    path.write_text("\n".join(ln) + "\n")
    with pytest.raises(TakeFormatError, match=match) as info:
        read_take(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_an_export_without_its_header_rows_says_so(jaw, tmp_path):
    path = tmp_path / "nohead.csv"
    motive_export(jaw, path, eol="\n")
    path.write_text("\n".join(lines_of(path)[6:]) + "\n")
    with pytest.raises(TakeFormatError, match="only the 'Frame,Time \\(Seconds\\)' row: export again with Header "
                                              "Information on"):
        read_take(path)


def test_no_warning_for_a_complete_export(jaw, tmp_path):
    path = tmp_path / "ok.csv"
    motive_export(jaw, path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_take(path)


def test_describe_says_what_the_export_holds_and_what_is_left_out(jaw, tmp_path):
    from mimika.io.motive import describe_motive_csv

    path = tmp_path / "d.csv"
    motive_export(jaw, path)
    d = describe_motive_csv(path)
    assert (d["format_version"], d["take_name"], d["length_units"], d["coordinate_space"]) == ("1.23", "Face_001", "Meters",
                                                                                             "Global")
    assert d["capture_rate"] == d["export_rate"] == 60.0 and d["capture_start_time"] == "2026-12-15 09.41.56.863 AM"
    assert d["left_out"] == ["1 rigid body", "3 rigid-body marker constraints", "2 unlabelled markers"]
    # a bone and its constraint, and no rigid body; the settings an old export lacks are empty
    ln = lines_of(path)
    ln[2] = ln[2].replace("Rigid Body Marker", "Bone Marker").replace("Rigid Body", "Bone")
    ln[0] = ",".join(c for c in ln[0].split(",")[:2])  # only Format Version
    path.write_text("\n".join(ln) + "\n")
    d = describe_motive_csv(path)
    assert d["left_out"] == ["1 bone", "3 bone marker constraints", "2 unlabelled markers"]
    assert d["take_name"] == "" and d["export_rate"] is None
    plain = tmp_path / "plain.csv"
    motive_export(jaw, plain, others=False)
    assert describe_motive_csv(plain)["left_out"] == []
