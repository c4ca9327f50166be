"""A corpus of bad takes, generated here from a real one: each gives one line, exit 2, no output."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from mimika.cli import main
from mimika.engine.records import Take
from mimika.errors import MimikaError, OutputError, TakeFormatError
from mimika.io import read_take, write_take
from mimika.io.c3d import write_c3d


@pytest.fixture(scope="module")
def small_c3d(animface_dir, tmp_path_factory) -> bytes:
    t = read_take(animface_dir / "Nose.c3d")
    path = tmp_path_factory.mktemp("c3d") / "small.c3d"
    write_c3d(Take(t.labels, t.positions[:20], t.rate), path)
    return path.read_bytes()


def _param_offset(buf: bytes, group_name: bytes, name: bytes) -> int:
    """Byte offset of parameter ``name``'s data in group ``group_name`` (scalar int16/float)."""
    start = (buf[0] - 1) * 512 + 4
    groups, pos = {}, start
    while True:
        n, gid = struct.unpack_from("<bb", buf, pos)
        if n == 0:
            raise KeyError(name)
        nm = buf[pos + 2 : pos + 2 + abs(n)]
        (nxt,) = struct.unpack_from("<H", buf, pos + 2 + abs(n))
        body = pos + 4 + abs(n)
        if gid < 0:
            groups[-gid] = nm
        elif nm == name and groups.get(gid) == group_name:
            ndim = buf[body + 1]
            return body + 2 + ndim
        pos = pos + 2 + abs(n) + nxt


def _mutate(buf: bytes, at: int, fmt: str, value) -> bytes:
    b = bytearray(buf)
    struct.pack_into(fmt, b, at, value)
    return bytes(b)


def _c3d_cases(buf: bytes) -> dict[str, tuple[bytes, str]]:
    labels_at = buf.find(b"NoseHead  ")  # a label, padded: rename it to a duplicate of the one before
    frames_at = _param_offset(buf, b"POINT", b"FRAMES")
    rate_at = _param_offset(buf, b"POINT", b"RATE")
    used_at = _param_offset(buf, b"POINT", b"USED")
    units_at = _param_offset(buf, b"POINT", b"UNITS")
    dup = bytearray(buf)
    dup[labels_at : labels_at + 10] = b"NoseTop   "
    badunits = bytearray(buf)
    badunits[units_at : units_at + 2] = b"in"
    zero_points = _mutate(_mutate(buf, 2, "<H", 0), used_at, "<H", 0)
    return {
        "truncated": (buf[: len(buf) // 2], "truncated C3D"),
        "header only": (buf[:300], "512-byte header"),
        "not c3d": (b"hello, this is not a motion file\n" * 40, "not a C3D file"),
        "wrong key byte": (_mutate(buf, 1, "<B", 0x51), "key byte 0x50"),
        "parameter block outside": (_mutate(buf, 0, "<B", 200), "parameter block 200"),
        "bad processor": (_mutate(buf, (buf[0] - 1) * 512 + 3, "<B", 7), "processor type"),
        "data start before parameters": (_mutate(buf, 16, "<H", 1), "data block 1"),
        "last before first": (_mutate(buf, 6, "<H", 500), "comes before first frame"),
        "absurd frames in header": (_mutate(buf, 8, "<H", 60000), "claims 60000 frames"),
        "absurd POINT:FRAMES": (_mutate(buf, frames_at, "<H", 65000), "POINT:FRAMES claims 65000 frames"),
        "absurd point count": (_mutate(_mutate(buf, 2, "<H", 65000), used_at, "<H", 65000), "65000 points"),
        "header and USED disagree": (_mutate(buf, 2, "<H", 40), "POINT:USED says 41"),
        "zero markers": (zero_points, "at least one 3D point, got 0"),
        "zero rate": (_mutate(buf, rate_at, "<f", 0.0), "positive POINT:RATE"),
        "duplicate labels": (bytes(dup), "duplicates ['NoseTop']"),
        "unknown units": (bytes(badunits), "POINT:UNITS"),
    }


CSV_HEAD = "Frame,Time_s,A_X,A_Y,A_Z,B_X,B_Y,B_Z\n"
CSV_CASES = {
    "ragged row": (CSV_HEAD + "1,0.0,1,2,3,4,5,6\n2,0.1,1,2,3,4,5\n", "line 3: expected 8 cells"),
    "non-numeric cell": (CSV_HEAD + "1,0.0,1,2,3,4,5,6\n2,0.1,1,2,abc,4,5,6\n", "line 3, column 5: expected a number or an empty cell, got 'abc'"),
    "duplicate labels": ("Frame,Time_s,A_X,A_Y,A_Z,A_X,A_Y,A_Z\n1,0,1,2,3,4,5,6\n2,0.1,1,2,3,4,5,6\n", "duplicates ['A']"),
    "zero rate": (CSV_HEAD + "1,0.0,1,2,3,4,5,6\n2,0.0,1,2,3,4,5,6\n", "positive rate"),
    "one row: no rate": (CSV_HEAD + "1,0.0,1,2,3,4,5,6\n", "at least 2 rows"),
    "zero markers": ("Frame,Time_s\n1,0.0\n2,0.1\n", "X, Y, Z columns for each marker, got 0"),
    "no header": ("1,0.0,1,2,3\n", "expected a CSV header"),
    "bad axis names": ("Frame,Time_s,A_X,A_Q,A_Z\n1,0,1,2,3\n2,0.1,1,2,3\n", "expected <label>_Y"),
    "infinite value": (CSV_HEAD + "1,0.0,1,2,3,4,5,6\n2,0.1,1,2,3,inf,5,6\n", "finite number"),
    "frames not consecutive": (CSV_HEAD + "1,0.0,1,2,3,4,5,6\n3,0.1,1,2,3,4,5,6\n", "consecutive frame numbers"),
    "vicon without rate": ("Trajectories\n\n,,S:A,,\nFrame,Sub Frame,X,Y,Z\n,,mm,mm,mm\n1,0,1,2,3\n", "line 2: expected the Trajectories rate"),
    "vicon zero rate": ("Trajectories\n0\n,,S:A,,\nFrame,Sub Frame,X,Y,Z\n,,mm,mm,mm\n1,0,1,2,3\n", "positive rate"),
    "vicon ragged": ("Trajectories\n100\n,,S:A,,\nFrame,Sub Frame,X,Y,Z\n,,mm,mm,mm\n1,0,1,2\n", "expected 5 cells"),
    "vicon duplicate": ("Trajectories\n100\n,,S:A,,,S:A,,\nFrame,Sub Frame,X,Y,Z,X,Y,Z\n,,mm,mm,mm,mm,mm,mm\n1,0,1,2,3,4,5,6\n", "duplicates ['S:A']"),
}

TRC_CASES = {
    "trc zero rate": (
        "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n0\t0\t1\t1\tmm\n"
        "Frame#\tTime\tA\t\t\n\t\tX1\tY1\tZ1\n\n1\t0\t1\t2\t3\n", "positive DataRate"),
    "trc zero markers": (
        "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n60\t60\t1\t0\tmm\n"
        "Frame#\tTime\n\t\n\n1\t0\n", "at least one marker"),
    "trc non-numeric": (
        "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n60\t60\t1\t1\tmm\n"
        "Frame#\tTime\tA\t\t\n\t\tX1\tY1\tZ1\n\n1\t0\t1\tx\t3\n", "expected numbers"),
    "trc duplicate labels": (
        "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n60\t60\t1\t2\tmm\n"
        "Frame#\tTime\tA\t\t\tA\t\t\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\n1\t0\t1\t2\t3\t4\t5\t6\n",
        "line 4: expected unique marker labels, got duplicates ['A']"),
    "trc frames not consecutive": (
        "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n60\t60\t2\t2\tmm\n"
        "Frame#\tTime\tA\t\t\tB\t\t\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\n" + "1\t0\t1\t2\t3\t4\t5\t6\n5\t0.0167\t1\t2\t3\t4\t5\t6\n",
        "line 8: expected consecutive frame numbers, got 5 after 1"),
    "trc row cut inside a marker": (
        "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n60\t60\t2\t2\tmm\n"
        "Frame#\tTime\tA\t\t\tB\t\t\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\n" + "1\t0\t1\t2\t3\t4\t5\t6\n2\t0.0167\t1\t2\t3\t4\n",
        "line 8: expected whole markers"),
    "trc file ends inside a marker of its last row": (
        "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n60\t60\t2\t2\tmm\n"
        "Frame#\tTime\tA\t\t\tB\t\t\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\n" + "1\t0\t1\t2\t3\t4\t5\t6\n2\t0.0167\t1\t2",
        "line 8: expected whole markers"),
}


def _corpus(buf: bytes):
    for name, (data, msg) in _c3d_cases(buf).items():
        yield f"c3d: {name}", "take.c3d", data, msg
    for name, (text, msg) in CSV_CASES.items():
        yield f"csv: {name}", "take.csv", text.encode(), msg
    for name, (text, msg) in TRC_CASES.items():
        yield name, "take.trc", text.encode(), msg


def test_every_bad_file_gives_one_clear_error(small_c3d, tmp_path, capsys):
    seen = 0
    for case, fname, data, msg in _corpus(small_c3d):
        d = tmp_path / case.replace(" ", "_").replace(":", "")
        d.mkdir()
        path = d / fname
        path.write_bytes(data)
        with pytest.raises(TakeFormatError) as info:
            read_take(path)
        text = str(info.value)
        assert msg in text, f"{case}: {text}"
        assert "\n" not in text, case
        # The command line: exit 2, one line on stderr, no traceback, no output file.
        capsys.readouterr()
        assert main(["info", str(path)]) == 2, case
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("mimika info: error: ") and "Traceback" not in err, (case, err)
        assert msg in err
        assert sorted(p.name for p in d.iterdir()) == [fname], case
        seen += 1
    assert seen == len(_c3d_cases(small_c3d)) + len(CSV_CASES) + len(TRC_CASES)


def test_clean_command_writes_nothing_on_bad_input(small_c3d, tmp_path, capsys):
    path = tmp_path / "bad.c3d"
    path.write_bytes(small_c3d[: len(small_c3d) // 2])
    out = tmp_path / "out" / "cleaned.c3d"
    code = main(["clean", str(path), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "truncated C3D" in err
    assert not out.exists()
    assert not out.parent.exists() or list(out.parent.iterdir()) == []


def test_unknown_file_and_suffix(tmp_path):
    path = tmp_path / "take.xyz"
    path.write_text("nothing here\n")
    with pytest.raises(TakeFormatError, match=r"expected a marker take \(.c3d, .csv, .trc\), got suffix '.xyz'"):
        read_take(path)


def test_write_errors_leave_no_file(animface_dir, tmp_path):
    take = read_take(animface_dir / "Nose.csv")
    with pytest.raises(OutputError, match="expected an output suffix"):
        write_take(take, tmp_path / "take.fbx")
    with pytest.raises(OutputError, match="overwrite the input"):
        write_take(take, animface_dir / "Nose.csv")
    bad = Take(("a,b",), np.zeros((2, 1, 3)), 60.0)
    with pytest.raises(MimikaError, match="commas"):
        write_take(bad, tmp_path / "x.csv")
    assert list(tmp_path.iterdir()) == []


def test_units_override_must_be_known(animface_dir):
    with pytest.raises(TakeFormatError, match="'inch'"):
        read_take(animface_dir / "Nose.c3d", units="inch")
    with pytest.raises(TakeFormatError, match="'inch'"):
        read_take(animface_dir / "Nose.csv", units="inch")


def test_units_of_the_wrong_type_are_one_line(tmp_path, animface_dir):
    from mimika.errors import MeshFormatError

    with pytest.raises(TakeFormatError, match=r"units must be one of 'mm', 'cm', 'm', got \['mm'\]"):
        read_take(animface_dir / "Jaw.c3d", units=["mm"])
    from mimika.io import read_mesh

    obj = tmp_path / "t.obj"
    obj.write_text("v 0 0 0\nv 10 0 0\nv 0 10 0\nf 1 2 3\n")
    with pytest.raises(MeshFormatError, match="unknown unit"):
        read_mesh(obj, units=["mm"])
    assert read_mesh(obj, scale=np.float32(2)).vertices.max() == 20.0  # a numpy scale is a number


def test_a_trc_whose_last_row_ends_in_a_gap_without_a_final_newline_reads(tmp_path):
    """Exporters drop a row's trailing empty cells (a gap) and some the final newline: that is data."""
    p = tmp_path / "t.trc"
    p.write_text("PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n60\t60\t2\t2\tmm\n"
                 "Frame#\tTime\tA\t\t\tB\t\t\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\n1\t0\t1\t2\t3\t4\t5\t6\n2\t0.0167\t1\t2\t3")
    take = read_take(p)
    assert take.missing.tolist() == [[False, False], [False, True]]


@pytest.mark.parametrize("suffix", [".c3d", ".csv"])
def test_a_marker_a_kilometre_away_is_refused_by_every_reader(animface_dir, tmp_path, capsys, suffix):
    """A coordinate beyond 1e6 mm (a damaged file, or metres read as mm... times a thousand): one
    line naming the marker and the frame; a marker at 1e30 mm used to render and export, exit 0.
    A take within the bound reads (a 900 m offset of the whole capture is still taken)."""
    t = read_take(animface_dir / "Nose.c3d")
    P = t.positions[:10].copy()
    far = write_take(Take(t.labels, P + 9e5, t.rate, first_frame=5), tmp_path / f"far{suffix}")
    assert read_take(far).n_frames == 10
    P[3, 7] = [0.0, 1e30, 0.0]
    bad = write_take(Take(t.labels, P, t.rate, first_frame=5), tmp_path / f"bad{suffix}")
    with pytest.raises(TakeFormatError, match=rf"within 1e\+06 mm of the origin \(a kilometre; wrong units\?\), got 1e\+30 mm "
                                             rf"at marker '{t.labels[7]}', file frame 8"):
        read_take(bad)
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
