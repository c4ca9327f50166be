"""CSV takes: the wide form of the samples (read and write) and a Vicon Nexus export (read)."""

from __future__ import annotations

import numpy as np
import pytest

from mimika.engine.records import Take
from mimika.errors import ExportError, TakeFormatError
from mimika.io import read_take, write_take
from mimika.io.csvtake import read_csv, read_vicon_csv

from tests.io.test_c3d import TAKES, source_labels


@pytest.mark.parametrize("name", sorted(TAKES))
def test_real_samples_agree_with_c3d(animface_dir, name):
    csv = read_take(animface_dir / f"{name}.csv")
    c3d = read_take(animface_dir / f"{name}.c3d")
    assert csv.n_frames == TAKES[name]
    assert csv.rate == 60.0 and csv.first_frame == 1
    assert list(csv.labels) == source_labels(animface_dir)
    assert not csv.missing.any()
    np.testing.assert_allclose(csv.positions, c3d.positions, rtol=0, atol=1e-3)


def gappy(take: Take, rng, first: int = 1) -> Take:
    pos = take.positions.copy()
    miss = rng.random(pos.shape[:2]) < 0.05
    miss[:4, 0] = True  # a gap at the start
    miss[-3:, -1] = True  # and at the end
    pos[miss] = np.nan
    return Take(take.labels, pos, take.rate, first_frame=first)


def test_round_trip_keeps_gaps_and_values(animface_dir, tmp_path, rng):
    src = read_take(animface_dir / "Nose.csv")
    take = gappy(Take(src.labels, src.positions[:200], src.rate), rng, first=33)
    out = write_take(take, tmp_path / "gaps.csv")
    back = read_take(out)
    assert back.labels == take.labels and back.first_frame == 33 and back.rate == 60.0
    np.testing.assert_array_equal(back.missing, take.missing)
    np.testing.assert_allclose(back.positions, take.positions, rtol=0, atol=1e-4)
    # gaps are empty cells, never 0 or "nan"
    row = out.read_text().splitlines()[1].split(",")
    assert row[2:5] == ["", "", ""]
    assert "nan" not in out.read_text().lower()


def test_c3d_and_csv_round_trips_agree(animface_dir, tmp_path, rng):
    src = read_take(animface_dir / "Eyebrows.c3d")
    take = gappy(Take(src.labels, src.positions[:100], src.rate), rng)
    a = read_take(write_take(take, tmp_path / "t.csv"))
    b = read_take(write_take(take, tmp_path / "t.c3d"))
    np.testing.assert_array_equal(a.missing, b.missing)
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-3)


def vicon_export(take: Take, path, *, rate_line=None, units="mm", subject="Subject1", scale=1.0) -> None:
    """A Vicon Nexus trajectory export written the way Nexus lays it out."""
    m = take.n_markers
    lines = ["Trajectories", str(rate_line if rate_line is not None else int(take.rate))]
    lines.append(",," + ",".join(f"{subject}:{lab},," for lab in take.labels))
    lines.append("Frame,Sub Frame," + ",".join(["X,Y,Z"] * m))
    lines.append(",," + ",".join([f"{units},{units},{units}"] * m))
    for i in range(take.n_frames):
        cells = [str(take.first_frame + i), "0"]
        for j in range(m):
            p = take.positions[i, j] / scale
            cells += ["", "", ""] if np.isnan(p).any() else [f"{v:.5f}" for v in p]
        lines.append(",".join(cells))
    lines.append("")
    lines.append("Model Outputs")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def test_vicon_export(animface_dir, tmp_path, rng):
    src = read_take(animface_dir / "Jaw.csv")
    take = gappy(Take(src.labels, src.positions[:80], src.rate), rng, first=101)
    path = tmp_path / "vicon.csv"
    vicon_export(take, path, units="m", scale=1000.0)
    back = read_take(path)
    assert back.labels == take.labels  # "Subject1:" stripped
    assert back.rate == 60.0 and back.first_frame == 101
    np.testing.assert_array_equal(back.missing, take.missing)
    np.testing.assert_allclose(back.positions, take.positions, rtol=0, atol=1e-2)  # 5 decimals of m
    np.testing.assert_allclose(read_vicon_csv(path).positions, back.positions)
    named = tmp_path / "vicon_named.csv"  # the unit spelt out, as some exports write it
    vicon_export(take, named, units="Meters", scale=1000.0)
    np.testing.assert_allclose(read_take(named).positions, back.positions)
    rows = named.read_text().splitlines()  # an export without its units row: said as such, one line
    (tmp_path / "no_units.csv").write_text("\n".join(r for r in rows if "Meters" not in r) + "\n")
    with pytest.raises(TakeFormatError, match=r"line 5: expected the units row \(',,mm,mm,mm,...'\) under "
                                              r"'Frame,Sub Frame,X,Y,Z', got a data row '101,0,"):
        read_take(tmp_path / "no_units.csv")
    text = named.read_text().splitlines()  # one column says m, the others Meters: one unit
    units_at = next(i for i, ln in enumerate(text) if "Meters" in ln)
    text[units_at] = text[units_at].replace("Meters", "m", 1)
    named.write_text("\n".join(text) + "\n")
    np.testing.assert_allclose(read_take(named).positions, back.positions)


def test_units_override(animface_dir, tmp_path):
    take = read_csv(animface_dir / "Nose.csv")
    cm = read_take(animface_dir / "Nose.csv", units="cm")
    np.testing.assert_allclose(cm.positions, 10 * take.positions)


def test_sniffs_content_when_the_suffix_lies(animface_dir, tmp_path):
    lying = tmp_path / "really_c3d.csv"
    lying.write_bytes((animface_dir / "Nose.c3d").read_bytes())
    take = read_take(lying)
    assert take.n_frames == 962
    csv_named_trc = tmp_path / "really_csv.trc"
    csv_named_trc.write_bytes((animface_dir / "Nose.csv").read_bytes())
    np.testing.assert_allclose(read_take(csv_named_trc).positions, take.positions, atol=1e-3)


def test_rate_from_time_column_is_not_snapped_when_it_is_not_round(tmp_path):
    t = np.arange(5) / 29.97
    rows = [f"{i + 1},{t[i]:.6f},1,2,3" for i in range(5)]
    path = tmp_path / "ntsc.csv"
    path.write_text("Frame,Time_s,A_X,A_Y,A_Z\n" + "\n".join(rows) + "\n")
    np.testing.assert_allclose(read_take(path).rate, 29.97, rtol=1e-5)


@pytest.mark.parametrize("rate", [239.76, 479.52, 1001.3])
def test_a_short_take_at_an_odd_rate_reads_back_at_that_rate(tmp_path, rate):
    """Time_s with 6 decimals gave 239.75 or 239.765 back for a few frames at 239.76 Hz."""
    take = Take(("A",), np.zeros((5, 1, 3)), rate)
    write_take(take, tmp_path / "t.csv")
    assert read_take(tmp_path / "t.csv").rate == pytest.approx(rate, rel=1e-9)


def test_a_one_frame_take_is_not_written_as_a_csv_it_could_not_read_back(tmp_path):
    with pytest.raises(ExportError, match="at least 2 frames .* write a .c3d"):
        write_take(Take(("A",), np.zeros((1, 1, 3)), 60.0), tmp_path / "t.csv")
    assert not (tmp_path / "t.csv").exists()


def test_frame_numbers_a_csv_could_not_read_back_are_not_written(tmp_path):
    """The readers parse the Frame column as float64: frames past 2**53 were written rounded
    (9007199254740993 as ...992), a file mimika itself refused as not consecutive."""
    pos = np.zeros((3, 1, 3))
    with pytest.raises(ExportError, match=r"CSV frame numbers must lie within \+-9007199254740992 .* got 9007199254740991\.\.9007199254740993"):
        write_take(Take(("A",), pos, 60.0, first_frame=2**53 - 1), tmp_path / "t.csv")
    assert not (tmp_path / "t.csv").exists()
    for first in (2**53 - 2, -(2**53)):  # the last frame at 2**53, the first at -2**53: exact, and kept
        write_take(Take(("A",), pos, 60.0, first_frame=first), tmp_path / "t.csv")
        assert read_take(tmp_path / "t.csv").first_frame == first


def test_vicon_rows_must_be_whole_frames_and_not_continue_past_the_blank_line(animface_dir, tmp_path, rng):
    from mimika.errors import TakeFormatError

    src = read_take(animface_dir / "Jaw.csv")
    path = tmp_path / "vicon.csv"
    vicon_export(Take(src.labels, src.positions[:10], src.rate), path, units="mm", scale=1.0)
    lines = path.read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.split(",")[0].strip() == "1")
    frac = lines.copy()
    frac[first] = "1.5" + frac[first][1:]
    (tmp_path / "frac.csv").write_text("\n".join(frac) + "\n")
    with pytest.raises(TakeFormatError, match="whole frame number"):
        read_take(tmp_path / "frac.csv")
    split = lines[: first + 5] + [""] + lines[first + 5 :]
    (tmp_path / "split.csv").write_text("\n".join(split) + "\n")
    with pytest.raises(TakeFormatError, match="expected the Trajectories rows to end at the blank line"):
        read_take(tmp_path / "split.csv")
