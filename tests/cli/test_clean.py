"""``mimika clean`` on the real AnimFace takes: each step reports, outputs are atomic, inputs safe."""

from __future__ import annotations


import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from mimika.cli import main
from mimika.engine import Take, fill_gaps, stabilize
from mimika.io import read_layout, read_take, write_take


@pytest.fixture
def gappy_csv(tmp_path, animface_dir):
    """The Jaw take with a 10-frame gap in Mouth_Up and a 40-frame gap in Chin, as a CSV."""
    take = read_take(animface_dir / "Jaw.csv")
    pos = np.array(take.positions)
    pos[100:110, take.index("Mouth_Up")] = np.nan
    pos[300:340, take.index("Chin")] = np.nan
    path = tmp_path / "gappy.csv"
    write_take(take.replace(positions=pos), path)
    return path


def test_help_runs(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["clean", "--help"])
    assert exc.value.code == 0
    assert "--stabilize" in capsys.readouterr().out


def test_clean_fills_and_reports(gappy_csv, tmp_path, capsys):
    out = tmp_path / "clean.csv"
    assert main(["clean", str(gappy_csv), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "filled 1 gaps (10 samples" in text
    assert "left 1 gaps missing (40 samples)" in text
    got = read_take(out)
    want = fill_gaps(read_take(gappy_csv))
    assert_allclose(got.positions, want.positions, atol=1e-3)  # the CSV keeps 4 decimals
    assert int(got.missing.sum()) == 40


def test_clean_all_steps(gappy_csv, tmp_path, layout_path, capsys):
    out = tmp_path / "head.csv"
    npz = tmp_path / "head.npz"
    argv = ["clean", str(gappy_csv), "-o", str(out), "--layout", str(layout_path), "--max-gap", "1",
            "--stabilize", "--transforms", str(npz), "--lowpass", "10", "--rate", "30"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    for word in ("gaps:", "stabilize: residual RMS", "lowpass:", "resample: 60 Hz -> 30 Hz"):
        assert word in text
    got = read_take(out)
    assert got.rate == 30.0 and got.missing.sum() == 0
    with np.load(npz, allow_pickle=False) as z:
        T = z["transforms"]
    take = fill_gaps(read_take(gappy_csv), max_gap=1)
    head, T_want = stabilize(take, read_layout(layout_path))
    assert_allclose(T, T_want, atol=1e-9)


def test_refuses_to_overwrite_the_input(gappy_csv, capsys):
    before = gappy_csv.read_bytes()
    assert main(["clean", str(gappy_csv), "-o", str(gappy_csv)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mimika clean: error:") and "overwrite the input" in err
    assert gappy_csv.read_bytes() == before


def test_bad_input_is_one_line_and_exit_2(tmp_path, gappy_csv, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("not,a,take\n1,2\n")
    assert main(["clean", str(bad), "-o", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main(["clean", str(gappy_csv), "-o", str(tmp_path / "o.csv"), "--stabilize"])
    assert exc.value.code == 2
    assert "--stabilize needs --layout" in capsys.readouterr().err
    assert main(["clean", str(gappy_csv), "-o", str(tmp_path / "o.csv"), "--lowpass", "40"]) == 2
    out, err = capsys.readouterr()
    assert "cutoff must lie in" in err
    assert out == ""  # refused before reading on to the gap filling
    assert not (tmp_path / "o.csv").exists()
    # an absurd filter order wrecked the take (exit 0, markers metres off); refused before the work
    with pytest.raises(SystemExit) as exc:
        main(["clean", str(gappy_csv), "-o", str(tmp_path / "o.csv"), "--lowpass", "5", "--order", "300"])
    assert exc.value.code == 2
    out, err = capsys.readouterr()
    assert "--order must be 1..16, got 300" in err and out == ""
    assert not (tmp_path / "o.csv").exists()
    # a cutoff far below the rate made scipy's filter singular: a LinAlgError traceback (exit 1)
    assert main(["clean", str(gappy_csv), "-o", str(tmp_path / "o.csv"), "--lowpass", "1e-9"]) == 2
    out, err = capsys.readouterr()
    assert "cutoff must be at least" in err and err.count("\n") == 1 and out == ""
    assert not (tmp_path / "o.csv").exists()
    # --first-frame past 2**53 wrote a CSV that did not read back; past int64 it was an OverflowError
    for first in ("9007199254740993", "99999999999999999999"):
        assert main(["clean", str(gappy_csv), "-o", str(tmp_path / "o.csv"), "--first-frame", first]) == 2
        out, err = capsys.readouterr()
        assert "CSV frame numbers must lie within" in err and err.count("\n") == 1 and out == ""
        assert not (tmp_path / "o.csv").exists()


def test_a_c3d_output_is_checked_with_the_frames_resampling_gives(tmp_path, capsys):
    # 70,000 frames at 120 Hz do not fit a C3D header; resampled to 60 Hz (35,000) they do
    pos = np.random.default_rng(0).normal(0, 30, (70_000, 2, 3))
    src = tmp_path / "long.csv"
    write_take(Take(("a", "b"), pos, 120.0), src)
    assert main(["clean", str(src), "-o", str(tmp_path / "half.c3d"), "--rate", "60"]) == 0
    assert read_take(tmp_path / "half.c3d").n_frames == 35_000
    assert main(["clean", str(src), "-o", str(tmp_path / "full.c3d")]) == 2
    assert "C3D frame numbers must lie in 1..65535, got 1..70000" in capsys.readouterr().err
    assert not (tmp_path / "full.c3d").exists()


def _c3d_with_analogs_and_events(path, take):
    """The real take's markers, with two 240 Hz analog channels and two events, written by ezc3d."""
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [take.rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(take.labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, take.n_markers, take.n_frames))
    pts[:3] = take.positions.transpose(2, 1, 0)
    c["data"]["points"] = pts
    ratio = 4
    c["parameters"]["ANALOG"]["RATE"]["value"] = [take.rate * ratio]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ["audio", "sync"]
    c["parameters"]["ANALOG"]["UNITS"]["value"] = ["V", "V"]
    analogs = np.random.default_rng(7).normal(0, 1, (2, take.n_frames * ratio)).astype(np.float32).astype(np.float64)
    c["data"]["analogs"] = analogs[None]
    c.add_parameter("EVENT", "USED", [2])
    c.add_parameter("EVENT", "LABELS", ["Blink", "Jaw open"])
    c.add_parameter("EVENT", "CONTEXTS", ["General", "General"])
    c.add_parameter("EVENT", "TIMES", np.array([[0.0, 0.0], [0.5, 1.25]]))
    c.write(str(path))
    return analogs


def test_a_c3d_keeps_its_analog_channels_and_events_through_clean(tmp_path, animface_dir, capsys):
    """Checked with ezc3d and with the pure-Python c3d package; resampling leaves both out (the
    analogs are not resampled, and event times are kept only at the source's rate)."""
    import c3d as c3dpkg

    take = read_take(animface_dir / "Jaw.c3d")
    take = take.replace(positions=take.positions[:120], residuals=None)
    src = tmp_path / "with_analogs.c3d"
    analogs = _c3d_with_analogs_and_events(src, take)
    out = tmp_path / "clean.c3d"
    assert main(["clean", str(src), "-o", str(out)]) == 0
    assert "carried over from the source C3D: 2 analog channels at 240 Hz, 2 events" in capsys.readouterr().out
    from mimika.io.c3d import read_c3d_extras

    got = read_c3d_extras(out)
    assert got.analog_labels == ("audio", "sync") and got.analog_units == ("V", "V") and got.analog_rate == 240.0
    assert_allclose(got.analogs, analogs, rtol=0, atol=1e-6)
    assert got.events["LABELS"] == ["Blink", "Jaw open"]
    assert_allclose(got.events["TIMES"], [[0.0, 0.0], [0.5, 1.25]])
    assert_allclose(read_take(out).positions, read_take(src).positions, atol=1e-4)
    with open(out, "rb") as fh:  # an independent reader agrees
        r = c3dpkg.Reader(fh)
        assert r.analog_used == 2 and r.analog_rate == 240.0
        frames = list(r.read_frames())
    assert len(frames) == 120
    assert_allclose(np.concatenate([a for _, _, a in frames], axis=1), analogs, atol=1e-6)
    # resampled, even to a rate that keeps the frame count (120 frames at 60 -> 60.001 Hz): both
    # left out, and the lines say so (keeping the analogs at the old rate made ezc3d refuse the write)
    for rate, n_frames in (("30", 60), ("60.001", 120)):
        out_r = tmp_path / f"clean{rate}.c3d"
        assert main(["clean", str(src), "-o", str(out_r), "--rate", rate]) == 0
        text = capsys.readouterr().out
        assert "left out: 2 analog channels at 240 Hz (the points were resampled; analog samples are not)" in text
        assert "left out: 2 events (the points were resampled" in text and "carried over" not in text
        got_r = read_c3d_extras(out_r)
        assert got_r.n_channels == 0 and got_r.n_events == 0 and got_r.frames == n_frames
    # a take without either prints neither line
    assert main(["clean", str(animface_dir / "Jaw.c3d"), "-o", str(tmp_path / "plain.c3d")]) == 0
    assert "carried over" not in capsys.readouterr().out


def test_a_c3ds_extras_are_read_only_as_the_engines_records(tmp_path, animface_dir):
    """C3DExtras is frozen; its events (and their lists) and its analogs were a plain dict and a
    writeable array, which write_c3d writes into the next C3D: an edit through them is refused."""
    from mimika.io.c3d import read_c3d_extras

    take = read_take(animface_dir / "Jaw.c3d")
    src = tmp_path / "with_analogs.c3d"
    _c3d_with_analogs_and_events(src, take.replace(positions=take.positions[:30], residuals=None))
    got = read_c3d_extras(src)
    for edit in (lambda: got.events.__setitem__("LABELS", []), lambda: got.events["LABELS"].append("Smile"),
                 lambda: got.events["TIMES"][1].__setitem__(0, 9.0), lambda: got.events.pop("CONTEXTS")):
        with pytest.raises(TypeError, match="read-only"):
            edit()
    with pytest.raises(ValueError, match="read-only"):
        got.analogs[0, 0] = 1.0
    assert got.events["LABELS"] == ["Blink", "Jaw open"] and got.events.copy()["LABELS"] == ["Blink", "Jaw open"]


def test_an_analog_rate_that_is_not_the_headers_ratio_is_refused_not_misread(tmp_path, animface_dir):
    """ezc3d derives the samples per frame from ANALOG:RATE: at 239.99 against 60 Hz it read the
    point block at the wrong stride (markers hundreds of mm off, false gaps), without a word."""
    import struct

    from mimika.errors import TakeFormatError

    take = read_take(animface_dir / "Jaw.c3d")
    take = take.replace(positions=take.positions[:30], residuals=None)
    src = tmp_path / "a.c3d"
    _c3d_with_analogs_and_events(src, take)
    buf = bytearray(src.read_bytes())
    at = buf.find(struct.pack("<f", 240.0))
    assert at > 0 and buf.find(struct.pack("<f", 240.0), at + 1) < 0
    buf[at : at + 4] = struct.pack("<f", 239.99)
    src.write_bytes(bytes(buf))
    with pytest.raises(TakeFormatError, match=r"ANALOG:RATE 239.99 Hz is not the header's 4 analog samples per frame"):
        read_take(src)


def test_a_take_the_writer_refuses_leaves_no_head_transforms_behind(tmp_path, samples, layout_path, capsys):
    """A one-frame take cannot be a CSV; the head transforms were written before the CSV writer
    refused (exit 2 with t.npz on disk). The take is written first now."""
    t = read_take(samples / "animface" / "Jaw.c3d")
    one = write_take(t.replace(positions=t.positions[:1], residuals=None), tmp_path / "one.c3d")
    npz, out = tmp_path / "t.npz", tmp_path / "one_out.csv"
    assert main(["clean", str(one), "-o", str(out), "--stabilize", "--layout", str(layout_path), "--transforms", str(npz)]) == 2
    assert "at least 2 frames" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.c3d"]


def test_quiet_prints_nothing_and_writes_the_same_take(tmp_path, gappy_csv, capsys):
    assert main(["clean", str(gappy_csv), "-o", str(tmp_path / "a.csv")]) == 0
    assert "wrote" in capsys.readouterr().out
    assert main(["clean", str(gappy_csv), "-o", str(tmp_path / "b.csv"), "--quiet"]) == 0
    assert capsys.readouterr() == ("", "")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


def test_fix_swaps_mends_a_swapped_c3d_sample_for_sample(tmp_path, animface_dir, capsys):
    """Jaw with its upper and lower lip markers exchanged over frames 301-420 and its mouth
    corners from frame 901 to the end (under half the take): --fix-swaps gives Jaw back."""
    take = read_take(animface_dir / "Jaw.c3d")
    pos = np.array(take.positions)
    up, down, lend, rend = (take.index(x) for x in ("Mouth_Up", "Mouth_Down", "Mouth_Lend", "Mouth_Rend"))
    pos[300:420, [up, down]] = pos[300:420, [down, up]]
    pos[900:, [lend, rend]] = pos[900:, [rend, lend]]
    src = write_take(take.replace(positions=pos), tmp_path / "swapped.c3d")
    out = tmp_path / "mended.c3d"
    assert main(["clean", str(src), "-o", str(out), "--fix-swaps"]) == 0
    text = capsys.readouterr().out
    assert "swaps: mended 2 label swaps (1620 samples), tolerance 3 mm, ratio 1.5" in text
    assert "  Mouth_Up <-> Mouth_Down frames 301-420 (120)" in text
    assert "  Mouth_Lend <-> Mouth_Rend frames 901-1590 (690)" in text
    assert text.index("swaps:") < text.index("gaps:")  # the first step
    assert_array_equal(read_take(out).positions, take.positions)
    # without the flag the swaps stay, and a tolerance above both pairs' distances (up to 81 mm) finds nothing
    assert main(["clean", str(src), "-o", str(tmp_path / "kept.c3d")]) == 0
    assert "swaps:" not in capsys.readouterr().out
    assert_array_equal(read_take(tmp_path / "kept.c3d").positions, pos)
    assert main(["clean", str(src), "-o", str(tmp_path / "wide.c3d"), "--fix-swaps", "--swap-tolerance", "100"]) == 0
    assert "swaps: none found (tolerance 100 mm, ratio 1.5)" in capsys.readouterr().out


def test_despike_removes_spikes_and_the_gap_fill_restores_them(tmp_path, animface_dir, capsys):
    """Jaw with a 12 mm one-frame spike on Mouth_UpL1 and a two-frame one on Leyebrow_Outside:
    --despike makes them gaps, which the gap fill after it restores to the real samples."""
    take = read_take(animface_dir / "Jaw.c3d")
    pos = np.array(take.positions)
    a, b = take.index("Mouth_UpL1"), take.index("Leyebrow_Outside")
    pos[500, a] += [0.0, 12.0, 0.0]
    pos[800:802, b] += [9.0, 0.0, 3.0]
    src = write_take(take.replace(positions=pos), tmp_path / "spiky.c3d")
    out = tmp_path / "despiked.c3d"
    assert main(["clean", str(src), "-o", str(out), "--despike"]) == 0
    text = capsys.readouterr().out
    assert "spikes: removed 2 spikes (3 samples, now gaps), threshold 5 mm, up to 3 frames" in text
    assert "  Mouth_UpL1 frames 501-501 (12.0 mm)" in text and "  Leyebrow_Outside frames 801-802 (9.5 mm)" in text
    assert "gaps: filled 2 gaps (3 samples" in text
    got = read_take(out)
    assert_allclose(got.positions, take.positions, atol=0.05)  # the fill of 1-2 frames, and float32
    # with --max-gap 0 the spikes stay gaps (NaN, never 0); a threshold above them finds nothing
    assert main(["clean", str(src), "-o", str(tmp_path / "holes.csv"), "--despike", "--max-gap", "0", "--quiet"]) == 0
    holes = read_take(tmp_path / "holes.csv")
    assert int(holes.missing.sum()) == 3 and holes.missing[500, a] and holes.missing[800:802, b].all()
    assert main(["clean", str(src), "-o", str(tmp_path / "wide.c3d"), "--despike", "--spike-threshold", "20"]) == 0
    assert "spikes: none found (threshold 20 mm, up to 3 frames)" in capsys.readouterr().out


@pytest.mark.parametrize("argv,needle", [
    (["--swap-tolerance", "2"], "--swap-tolerance sets the test of --fix-swaps; add --fix-swaps"),
    (["--fix-swaps", "--swap-tolerance", "0"], "--swap-tolerance"),
    (["--spike-threshold", "2"], "--spike-threshold sets the test of --despike; add --despike"),
    (["--spike-frames", "2"], "--spike-frames sets the test of --despike; add --despike"),
    (["--despike", "--spike-frames", "0"], "--spike-frames must be 1..30, got 0"),
    (["--despike", "--spike-frames", "100000"], "--spike-frames must be 1..30, got 100000"),  # ran for hours
    (["--max-gap", "0.5", "--max-gap-frames", "10"], "--max-gap and --max-gap-frames are one limit in seconds or frames; give one"),
])
def test_swap_and_spike_options_need_their_step_and_sound_values(tmp_path, gappy_csv, capsys, argv, needle):
    with pytest.raises(SystemExit) as exc:
        main(["clean", str(gappy_csv), "-o", str(tmp_path / "o.csv"), *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not (tmp_path / "o.csv").exists()


def test_a_motive_export_numbered_from_0_is_renumbered_for_a_c3d(tmp_path, animface_dir, capsys):
    from tests.io.test_motive import motive_export

    src = read_take(animface_dir / "Nose.c3d")
    take = Take(src.labels, src.positions[:90], src.rate, first_frame=0)
    motive_export(take, tmp_path / "nose_motive.csv")
    out = tmp_path / "nose.c3d"
    assert main(["clean", str(tmp_path / "nose_motive.csv"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "got 0..89; write the take as CSV instead, or number it from 1 with --first-frame 1" in err
    assert not out.exists()
    assert main(["clean", str(tmp_path / "nose_motive.csv"), "-o", str(out), "--first-frame", "1"]) == 0
    assert "renumbered the frames: 0..89 -> 1..90" in capsys.readouterr().out
    back = read_take(out)
    assert back.first_frame == 1 and back.labels == take.labels
    assert_allclose(back.positions, take.positions, rtol=0, atol=6e-4)  # 6 decimals of a metre, then float32
    # a C3D past the header's range is refused with the range, before any work
    assert main(["clean", str(out), "-o", str(tmp_path / "far.c3d"), "--first-frame", "65500"]) == 2
    assert "got 65500..65589; write the take as CSV instead" in capsys.readouterr().err


def test_renumbering_a_c3d_leaves_its_analogs_and_events_out_and_says_so(tmp_path, animface_dir, capsys):
    from mimika.io.c3d import read_c3d_extras

    take = read_take(animface_dir / "Jaw.c3d")
    take = Take(take.labels, take.positions[:60], take.rate)
    src = tmp_path / "with_analogs.c3d"
    _c3d_with_analogs_and_events(src, take)
    out = tmp_path / "renumbered.c3d"
    assert main(["clean", str(src), "-o", str(out), "--first-frame", "101"]) == 0
    text = capsys.readouterr().out
    assert "left out: the source C3D's analog channels and events (--first-frame 101 renumbers the frames)" in text
    assert "carried over" not in text
    got = read_c3d_extras(out)
    assert got.n_channels == 0 and got.n_events == 0
    back = read_take(out)
    assert back.first_frame == 101
    assert_array_equal(back.positions, read_take(src).positions)
    # the same number is no renumbering: they are carried
    assert main(["clean", str(src), "-o", str(tmp_path / "same.c3d"), "--first-frame", "1"]) == 0
    assert "carried over from the source C3D: 2 analog channels at 240 Hz, 2 events" in capsys.readouterr().out


def test_renumbering_renumbers_the_head_transforms_alike(gappy_csv, tmp_path, layout_path, capsys):
    """--transforms' frames name OUT's frames: with --first-frame they are renumbered too, so
    transforms and head-space take still pair frame for frame (--neutral-frame keeps the input's)."""
    out, npz = tmp_path / "head.csv", tmp_path / "head.npz"
    argv = ["clean", str(gappy_csv), "-o", str(out), "--layout", str(layout_path), "--stabilize",
            "--neutral-frame", "11", "--transforms", str(npz), "--first-frame", "0"]
    assert main(argv) == 0
    got = read_take(out)
    with np.load(npz, allow_pickle=False) as z:
        frames, T = z["frames"], z["transforms"]
    assert got.first_frame == 0
    assert_array_equal(frames, got.frames)
    assert_allclose(T[10], np.eye(4), atol=1e-12)  # input frame 11, the neutral one, is OUT's frame 10


def test_the_first_frame_1_advice_only_where_it_would_fit(tmp_path, capsys):
    """A take from frame 0 too long for a C3D's 65,535 frames is not told to add --first-frame 1."""
    rng = np.random.default_rng(0)
    long = Take(("A", "B", "C"), rng.normal(size=(65_536, 3, 3)) * 10, 120.0, first_frame=0)
    src = tmp_path / "long.csv"
    write_take(long, src)
    assert main(["clean", str(src), "-o", str(tmp_path / "long.c3d")]) == 2
    err = capsys.readouterr().err
    assert "got 0..65535; write the take as CSV instead" in err and "--first-frame" not in err
    assert main(["clean", str(src), "-o", str(tmp_path / "long.c3d"), "--rate", "60"]) == 2  # 32,768 frames fit
    assert "got 0..32767; write the take as CSV instead, or number it from 1 with --first-frame 1" in \
        capsys.readouterr().err


def test_units_reads_a_take_whose_file_gives_the_wrong_unit_or_one_not_known(tmp_path, animface_dir, capsys):
    """A take in metres labelled mm, or a C3D whose POINT:UNITS is one mimika does not know: retarget's warning
    and the reader's error said 'check its units (read_take(..., units=...))' and 'override with
    units=', a keyword of Python's API; no command could read such a take in other units. ``mimika
    clean --units`` does, and writes it in mm."""
    import ezc3d

    take = read_take(animface_dir / "Jaw.csv")
    head = take.clip(take.first_frame, take.first_frame + 29)
    lying = write_take(head.replace(positions=head.positions / 1000.0), tmp_path / "metres.c3d")  # POINT:UNITS mm
    out = tmp_path / "mm.c3d"
    assert main(["clean", str(lying), "-o", str(out), "--units", "m", "--max-gap", "0"]) == 0
    assert "(read as m)" in capsys.readouterr().out
    assert_allclose(read_take(out).positions, head.positions, rtol=1e-6)  # float32 in both files

    c = ezc3d.c3d(str(write_take(head, tmp_path / "named.c3d")))
    c["parameters"]["POINT"]["UNITS"]["value"] = ["thou"]  # (spelt-out mm, cm and m read as such: docs/takes.md)
    c.write(str(tmp_path / "named.c3d"))
    assert main(["info", str(tmp_path / "named.c3d")]) == 2
    assert "got 'thou' (override with units=, or mimika clean --units)" in capsys.readouterr().err
    assert main(["clean", str(tmp_path / "named.c3d"), "-o", str(tmp_path / "fixed.csv"), "--units", "mm",
                 "--max-gap", "0"]) == 0
    assert_allclose(read_take(tmp_path / "fixed.csv").positions, head.positions, atol=1e-4)  # 4 decimals, float32
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(["clean", str(lying), "-o", str(tmp_path / "x.csv"), "--units", "inch"])
    assert exc.value.code == 2 and "invalid choice: 'inch'" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
