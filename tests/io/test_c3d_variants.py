"""C3D files as exporters in the field write them, made byte by byte (tests/io/_rawc3d.py) or by
ezc3d, read by mimika and cross-read by the ``c3d`` package: long takes, a header that disagrees
with its parameters, Windows label bytes, subject prefixes, float32 rates."""

from __future__ import annotations

import struct
import subprocess
import sys
import warnings

import c3d
import ezc3d
import numpy as np
import pytest
from numpy.testing import assert_allclose

from _rawc3d import write as write_raw
from mimika.cli import main
from mimika.engine.records import Take
from mimika.errors import TakeFormatError
from mimika.io import read_take, write_take
from mimika.io.c3d import read_c3d_extras


def package_read(path):
    """(labels, (F, m, 3) positions, NaN where the c3d package says the sample is invalid)."""
    with open(path, "rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = c3d.Reader(fh)
        pts = np.stack([p for _, p, _ in r.read_frames()])
        return [s.strip() for s in r.point_labels], np.where(pts[..., 3:4] < 0, np.nan, pts[..., :3])


@pytest.fixture(scope="module")
def jaw_take(animface_dir) -> Take:
    return read_take(animface_dir / "Jaw.c3d")


@pytest.fixture
def pos(rng):
    p = rng.uniform(-300, 300, (40, 4, 3))
    p[5:9, 2] = np.nan
    return p


def test_a_take_over_65535_frames_written_by_ezc3d_is_refused_not_cut(tmp_path):
    # ezc3d writes all 100000 frames but a 16-bit header: it reads back only 65535 of them
    p = tmp_path / "long.c3d"
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [60.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = ["A", "B"]
    c["data"]["points"] = np.ones((4, 2, 100_000))
    c.write(str(p))
    assert ezc3d.c3d(str(p))["data"]["points"].shape[2] == 65535
    with pytest.raises(TakeFormatError, match=r"longer than declared \(room for 1000[0-9][0-9] frames.*say 65535\)"):
        read_take(p)
    # a count that wrapped below the ceiling: 70000 frames declared as 70000 - 65536
    q = tmp_path / "wrapped.c3d"
    write_raw(q, np.zeros((70_000, 1, 3)), ["A"], point_frames=(2, [70_000 - 65536]), header_last=70_000 - 65536)
    with pytest.raises(TakeFormatError, match=r"room for 700[0-9][0-9] frames.*say 4464\)"):
        read_take(q)


def test_a_take_with_32_bit_trial_frames_is_refused(tmp_path, pos):
    F = 70_000
    big = np.repeat(pos[:1], F, axis=0)
    p = tmp_path / "trial.c3d"
    write_raw(p, big, ["A", "B", "C", "D"], header_last=0xFFFF, point_frames=(2, [F & 0xFFFF]),
              extra=[("TRIAL", "ACTUAL_START_FIELD", 2, [2], [1, 0]),
                     ("TRIAL", "ACTUAL_END_FIELD", 2, [2], [F & 0xFFFF, F >> 16])])
    with pytest.raises(TakeFormatError, match=r"TRIAL:ACTUAL_START_FIELD/END_FIELD give frames 1\.\.70000"):
        read_take(p)


def test_a_trial_range_that_fits_16_bits_reads(tmp_path, pos):
    p = tmp_path / "trial_small.c3d"
    write_raw(p, pos, ["A", "B", "C", "D"], first=11, extra=[("TRIAL", "ACTUAL_START_FIELD", 2, [2], [11, 0]),
                                                            ("TRIAL", "ACTUAL_END_FIELD", 2, [2], [50, 0])])
    t = read_take(p)
    assert (t.first_frame, t.n_frames) == (11, 40)
    assert_allclose(t.positions, pos, atol=1e-4)


@pytest.mark.parametrize("start, end, refused", [
    ([11.0, 0.0], [50.0, 0.0], None),
    ([1.0, 0.0], [float(70_000 & 0xFFFF), 1.0], r"TRIAL:ACTUAL_START_FIELD/END_FIELD give frames 1\.\.70000"),
    ([11.5, 0.0], [50.0, 0.0], r"TRIAL:ACTUAL_START_FIELD: expected two whole numbers 0\.\.65535"),
])
def test_trial_fields_stored_as_floats(tmp_path, pos, start, end, refused):
    """ezc3d's Python writes TRIAL:ACTUAL_START_FIELD/END_FIELD as floats (add_parameter with
    numbers); ezc3d reads them back, and mimika refused the file as 'expected int16'. Whole
    numbers are read as the two 16-bit words (the long-take check still applies)."""
    p = tmp_path / "trial_float.c3d"
    write_raw(p, pos, ["A", "B", "C", "D"], first=11, extra=[("TRIAL", "ACTUAL_START_FIELD", 4, [2], start),
                                                            ("TRIAL", "ACTUAL_END_FIELD", 4, [2], end)])
    if refused:
        with pytest.raises(TakeFormatError, match=refused):
            read_take(p)
        return
    t = read_take(p)
    assert (t.first_frame, t.n_frames) == (11, 40)
    assert_allclose(t.positions, pos, atol=1e-4)


def test_trial_fields_as_ezc3d_writes_them(tmp_path):
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [60.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = ["A", "B", "C"]
    pts = np.ones((4, 3, 5))
    pts[:3] = np.arange(45.0).reshape(3, 3, 5)
    c["data"]["points"] = pts
    c.add_parameter("TRIAL", "ACTUAL_START_FIELD", [1, 0])
    c.add_parameter("TRIAL", "ACTUAL_END_FIELD", [5, 0])
    c.write(str(tmp_path / "e.c3d"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no POINT:UNITS: taken as mm, with a warning
        t = read_take(tmp_path / "e.c3d")
    assert_allclose(t.positions, pts[:3].transpose(2, 1, 0))


def test_a_float_point_frames_is_unsupported_not_corrupted(tmp_path, pos):
    p = tmp_path / "fframes.c3d"
    write_raw(p, pos, ["A", "B", "C", "D"], point_frames=(4, [float(len(pos))]))
    assert len(package_read(p)[1]) == len(pos)  # a valid file
    with pytest.raises(TakeFormatError, match=r"unsupported C3D: POINT:FRAMES is stored as a float") as exc:
        read_take(p)
    assert "corrupted" not in str(exc.value)


@pytest.mark.parametrize(("scale", "header_scale"), [(-0.1, 1.0), (0.1, -1.0)])
def test_point_scale_decides_the_storage_when_the_header_disagrees(tmp_path, pos, scale, header_scale):
    p = tmp_path / "scale.c3d"
    write_raw(p, pos, ["A", "B", "C", "D"], scale=scale, header_scale=header_scale)
    t = read_take(p)
    want = pos if scale < 0 else np.round(pos / scale) * scale
    assert_allclose(t.positions, want, atol=1e-4)  # every sample, and the gap stays a gap
    np.testing.assert_array_equal(t.missing, np.isnan(pos).any(-1))
    ez = ezc3d.c3d(str(p))["data"]["points"][:3].transpose(2, 1, 0)
    ok = ~np.isnan(pos).any(-1)
    assert_allclose(t.positions[ok], ez[ok], atol=1e-4)


def test_windows_1252_labels_read_as_text_and_write_back(tmp_path, pos):
    p = tmp_path / "latin.c3d"
    write_raw(p, pos[:, :3], [b"Kinn_\xfc", b"N\xe4se", b"Lippe\x92s"])
    t = read_take(p)
    assert t.labels == ("Kinn_ü", "Näse", "Lippe’s")  # 0x92 is Windows-1252's quote, not Latin-1's control
    for suffix in (".c3d", ".csv"):
        out = tmp_path / f"out{suffix}"
        assert main(["clean", str(p), "-o", str(out)]) == 0
        assert read_take(out).labels == t.labels


@pytest.mark.parametrize("suffix", [".c3d", ".csv", ".trc"])
def test_subject_prefixes_are_stripped_by_every_reader(tmp_path, jaw_take, suffix, capsys):
    labels = tuple(f"Actor1:{lab}" for lab in jaw_take.labels)
    p = tmp_path / f"sub{suffix}"
    if suffix == ".c3d":
        write_raw(p, jaw_take.positions[:30], labels)
        assert package_read(p)[0] == list(labels)  # the file holds the prefixed labels
    elif suffix == ".csv":
        head = ",".join(["Frame", "Time_s"] + [f"{lab}_{a}" for lab in labels for a in "XYZ"])
        rows = [",".join([str(i + 1), f"{i / 60:.6f}"] + [f"{x:.4f}" for x in jaw_take.positions[i].ravel()]) for i in range(30)]
        p.write_text("\n".join([head, *rows]) + "\n")
    else:
        names = "\t".join(f"{lab}\t\t" for lab in labels)
        coords = "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(len(labels)))
        rows = ["\t".join([str(i + 1), f"{i / 60:.6f}"] + [f"{x:.4f}" for x in jaw_take.positions[i].ravel()]) for i in range(30)]
        p.write_text("\n".join([
            f"PathFileType\t4\t(X/Y/Z)\t{p.name}",
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
            f"60\t60\t30\t{len(labels)}\tmm\t60\t1\t30",
            f"Frame#\tTime\t{names}", f"\t\t{coords}", "", *rows]) + "\n")
    t = read_take(p)
    assert t.labels == jaw_take.labels
    assert_allclose(t.positions, jaw_take.positions[:30], atol=1e-3)


def test_a_float32_rate_reads_as_its_decimal(tmp_path, pos):
    p = tmp_path / "ntsc.c3d"
    write_raw(p, pos, ["A", "B", "C", "D"], rate=59.94)
    assert read_take(p).rate == 59.94
    assert struct.unpack("<f", struct.pack("<f", 59.94))[0] != 59.94  # what the file stores


def test_clean_refuses_a_c3d_output_it_cannot_number_before_the_work(tmp_path, pos, capsys):
    src = tmp_path / "motive.csv"
    write_take(Take(("A", "B", "C", "D"), pos, 60.0, first_frame=0), src)  # Motive numbers from 0
    out = tmp_path / "o.c3d"
    assert main(["clean", str(src), "-o", str(out)]) == 2
    cap = capsys.readouterr()
    assert cap.err.count("\n") == 1 and "C3D frame numbers must lie in 1..65535, got 0..39" in cap.err
    assert "read " not in cap.out  # refused before the gap filling
    assert not out.exists()
    assert main(["clean", str(src), "-o", str(tmp_path / "o.csv")]) == 0


def test_two_subjects_with_one_marker_set_keep_their_prefixes(tmp_path, pos):
    # stripping would make "S1:Chin" and "S2:Chin" one label: every label keeps its prefix
    p = tmp_path / "two.c3d"
    write_raw(p, pos, ["S1:Chin", "S1:Nose", "S2:Chin", "S2:Nose"])
    assert read_take(p).labels == ("S1:Chin", "S1:Nose", "S2:Chin", "S2:Nose")
    q = tmp_path / "colon.c3d"  # a label that is all prefix would come out empty
    write_raw(q, pos, ["S1:Chin", "S1:", "S1:Nose", "S1:Lip"])
    assert read_take(q).labels == ("S1:Chin", "S1:", "S1:Nose", "S1:Lip")


def test_a_big_endian_mips_file_is_refused_in_one_line(tmp_path, pos):
    p = tmp_path / "mips.c3d"
    write_raw(p, pos, ["A", "B", "C", "D"], proc=86)
    assert_allclose(package_read(p)[1], pos, atol=1e-4)  # a valid file
    with pytest.raises(TakeFormatError, match=r"MIPS") as exc:
        read_take(p)
    assert "\n" not in str(exc.value)


def _package_c3d_with_analogs(path, pos, *, scales: int | None, offsets: int | None, channels=2, ratio=10, shadow=False):
    """A float C3D of ``pos`` with ``channels`` analog channels, written by the ``c3d`` package;
    ``scales``/``offsets``: how many ANALOG:SCALE/OFFSET values to give (None: the package's
    default, which is none at all)."""
    w = c3d.Writer(point_rate=120.0, analog_rate=120.0 * ratio, point_scale=-0.1)
    frames = []
    for f, p in enumerate(pos):
        pt = np.zeros((len(p), 5), np.float32)
        pt[:, :3] = np.nan_to_num(p)
        pt[:, 3] = np.where(np.isnan(p).any(-1), -1, 0)
        frames.append((pt, np.full((channels, ratio), f, np.float32)))
    w.add_frames(frames)
    w.set_point_labels([f"M{j}" for j in range(pos.shape[1])])
    w.set_analog_labels([f"A{k}" for k in range(channels)])
    if scales is not None:
        w.set_analog_scales(np.ones(scales))
    if offsets is not None:
        w.set_analog_offsets(np.zeros(offsets, np.int16))
    if shadow:  # Motion Analysis's group
        w.add_group(4, "SHADOW", "")
    with open(path, "wb") as fh:
        w.write(fh)


@pytest.mark.parametrize("scales,offsets,missing", [(None, None, "SCALE"), (2, None, "OFFSET"), (1, 2, "SCALE"),
                                                    (2, 1, "OFFSET")])
def test_analog_scales_or_offsets_short_of_the_channels_are_one_line_not_a_crash(tmp_path, pos, scales, offsets,
                                                                                 missing):
    """The ``c3d`` package writes analog channels without ANALOG:SCALE and OFFSET values unless told
    (it reads the file back itself); ezc3d 1.7.2 indexes them per channel unchecked: with none it
    segfaulted, so `mimika info` died with status 139 and no message; with fewer than the
    channels it read garbage analogs, which clean would have carried into its output."""
    p = tmp_path / "analog.c3d"
    _package_c3d_with_analogs(p, pos, scales=scales, offsets=offsets)
    assert_allclose(package_read(p)[1], pos, atol=1e-4)  # a file the c3d package reads
    r = subprocess.run([sys.executable, "-m", "mimika", "info", str(p)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert f"ANALOG:{missing}: expected a value for each of the 2 analog channels" in r.stderr


def test_analog_scales_and_offsets_for_every_channel_read(tmp_path, pos):
    p = tmp_path / "analog.c3d"
    _package_c3d_with_analogs(p, pos, scales=2, offsets=2)
    assert_allclose(read_take(p).positions, pos, atol=1e-4)


def test_a_text_parameter_without_dimensions_is_one_line_not_a_crash(tmp_path, pos):
    """A character parameter of no dimensions is one character (the C3D manual's scalar), as the
    ``c3d`` package writes ``add_str(name, desc, "V")``; ezc3d 1.7.2 reads the first of its no
    dimensions: `mimika info` died of a segfault (status 139, no message)."""
    w = c3d.Writer(point_rate=120.0, point_scale=-0.1)
    w.add_frames([(np.column_stack([np.nan_to_num(p), np.where(np.isnan(p).any(-1), -1, 0), np.zeros(len(p))])
                   .astype(np.float32), np.zeros((0, 0), np.float32)) for p in pos])
    w.set_point_labels([f"M{j}" for j in range(pos.shape[1])])
    w.add_group(3, "MANUFACTURER", "").add_str("COMPANY", "", "V")
    p = tmp_path / "scalar_text.c3d"
    with open(p, "wb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "No analog data found"
        w.write(fh)
    assert_allclose(package_read(p)[1], pos, atol=1e-4)  # a file the c3d package reads
    r = subprocess.run([sys.executable, "-m", "mimika", "info", str(p)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "unsupported C3D parameter MANUFACTURER:COMPANY: a text value without dimensions" in r.stderr


def test_a_motion_analysis_file_without_analog_scales_still_reads(tmp_path, pos):
    """With a SHADOW group (Motion Analysis), ezc3d gives analogs without ANALOG:SCALE/OFFSET
    default ones rather than reading past them: such a file reads (in a subprocess: a crash would
    be a status, not an exception)."""
    p = tmp_path / "shadow.c3d"
    _package_c3d_with_analogs(p, pos, scales=None, offsets=None, shadow=True)
    r = subprocess.run([sys.executable, "-c", "import sys, numpy as np; from mimika.io import read_take; "
                        "np.save(sys.argv[2], read_take(sys.argv[1]).positions)", str(p), str(tmp_path / "p.npy")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, (r.returncode, r.stderr)
    assert_allclose(np.load(tmp_path / "p.npy", allow_pickle=False), pos, atol=1e-4)


def test_group_ids_with_holes_read(tmp_path, pos):
    """Group ids 1, 2, 3 and 9 (a manufacturer's group after a hole): ezc3d and the c3d package
    read such a file; it was refused as 'corrupted C3D parameter section: expected group ids 1..4'."""
    p = tmp_path / "holes.c3d"
    w = c3d.Writer(point_rate=120.0, point_scale=-0.1)
    w.add_frames([(np.c_[np.nan_to_num(q), np.where(np.isnan(q).any(-1), -1, 0), np.zeros(len(q))].astype(np.float32), np.zeros((0, 0)))
                  for q in pos])
    w.set_point_labels([f"M{j}" for j in range(pos.shape[1])])
    w.add_group(9, "MANUFACTURER", "").add_str("COMPANY", "", "Vicon", 5)
    with open(p, "wb") as fh:
        w.write(fh)
    assert_allclose(package_read(p)[1], pos, atol=1e-4)
    assert_allclose(read_take(p).positions, pos, atol=1e-4)


def _ezc3d_with_analogs(path, rate, ratio):
    """An ezc3d-written C3D at ``rate`` Hz with one analog channel of ``ratio`` samples per frame
    (ANALOG:RATE rate x ratio, as float32 stores it)."""
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = ["A", "B"]
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c["parameters"]["ANALOG"]["RATE"]["value"] = [rate * ratio]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ["X"]
    pts = np.ones((4, 2, 6))
    pts[:3] = np.arange(36.0).reshape(3, 2, 6)
    c["data"]["points"] = pts
    c["data"]["analogs"] = np.arange(6.0 * ratio).reshape(1, 1, -1)
    c.write(str(path))
    return pts[:3].transpose(2, 1, 0)


@pytest.mark.parametrize("rate, ratio", [(199.8, 6), (99.9, 3), (119.88, 10), (333.333, 3), (100.0, 10)])
def test_analog_rates_that_float32_makes_just_under_a_whole_ratio_read(tmp_path, rate, ratio):
    """ANALOG:RATE / POINT:RATE of float32 rates is 5.9999... for 1198.8 / 199.8: the check took
    int() of it and refused the file ('is not the header's 6 analog samples per frame'), though
    ezc3d reads it at 6."""
    p = tmp_path / "a.c3d"
    want = _ezc3d_with_analogs(p, rate, ratio)
    assert_allclose(read_take(p).positions, want)
    assert_allclose(read_c3d_extras(p).analogs[0], np.arange(6.0 * ratio))


def test_an_analog_rate_that_disagrees_with_the_header_is_refused(tmp_path):
    p = tmp_path / "a.c3d"
    _ezc3d_with_analogs(p, 100.0, 6)
    raw = p.read_bytes()  # ANALOG:RATE 600 -> 500 (ezc3d does not write a disagreeing file itself)
    at = raw.index(struct.pack("<f", 600.0), 512)
    assert raw.count(struct.pack("<f", 600.0)) == 1
    p.write_bytes(raw[:at] + struct.pack("<f", 500.0) + raw[at + 4 :])
    with pytest.raises(TakeFormatError, match=r"ANALOG:RATE 500 Hz is not the header's 6 analog samples per frame at 100 Hz"):
        read_take(p)


@pytest.mark.parametrize("trial, warned", [(11, False), (101, True)])
def test_a_trial_first_frame_other_than_the_headers_is_said(tmp_path, pos, trial, warned):
    """The header numbers the frames (as ezc3d reads them); where TRIAL:ACTUAL_START_FIELD says
    otherwise (the c3d package reads from it), a warning says both, so frame numbers that differ
    from another tool's are not a surprise."""
    p = tmp_path / "t.c3d"
    write_raw(p, pos, ["A", "B", "C", "D"], first=11, extra=[("TRIAL", "ACTUAL_START_FIELD", 2, [2], [trial, 0]),
                                                            ("TRIAL", "ACTUAL_END_FIELD", 2, [2], [trial + 39, 0])])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t = read_take(p)
    said = [str(w.message) for w in caught if "TRIAL" in str(w.message)]
    assert t.first_frame == 11
    if warned:
        assert said == [f"{p}: TRIAL:ACTUAL_START_FIELD says the first frame is 101, the header 11; the frames are "
                        f"numbered from the header's, as ezc3d reads them"]
    else:
        assert said == []
