"""C3D in and out: the real AnimFace takes, ezc3d and the pure-Python ``c3d`` package as peers."""

from __future__ import annotations

import re
import warnings

import c3d
import ezc3d
import numpy as np
import pytest

from mimika.engine.records import Take
from mimika.errors import OutputError, TakeFormatError
from mimika.io import read_take, write_take
from mimika.io.c3d import check_c3d, read_c3d, write_c3d

TAKES = {"Cheeks": 1499, "Eyebrows": 902, "Jaw": 1590, "Nose": 962}


def source_labels(animface_dir) -> list[str]:
    """The 41 labels as SOURCE.md lists them (its "Marker labels" section)."""
    text = (animface_dir / "SOURCE.md").read_text(encoding="utf-8")
    block = text.split("## Marker labels", 1)[1].split("(Note", 1)[0]
    block = block.split("\n", 1)[1]
    return [s.strip() for s in re.split(r"[,\n]", block) if s.strip()]


def c3d_package_read(path):
    """Read with the independent ``c3d`` package: (first_frame, labels, (F, m, 5) points)."""
    with open(path, "rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = c3d.Reader(fh)
        frames = np.stack([p for _, p, _ in r.read_frames()])
        return r.first_frame, [s.strip() for s in r.point_labels], frames


@pytest.fixture(scope="module")
def jaw(animface_dir) -> Take:
    return read_c3d(animface_dir / "Jaw.c3d")


def small_take(take: Take, frames: int = 50) -> Take:
    res = None if take.residuals is None else take.residuals[:frames]
    return Take(take.labels, take.positions[:frames], take.rate, first_frame=take.first_frame, residuals=res)


@pytest.mark.parametrize("name", sorted(TAKES))
def test_real_samples(animface_dir, name):
    take = read_take(animface_dir / f"{name}.c3d")
    assert take.n_frames == TAKES[name]
    assert take.rate == 60.0
    assert take.first_frame == 1
    assert list(take.labels) == source_labels(animface_dir)
    assert len(take.labels) == 41
    assert not take.missing.any()
    np.testing.assert_array_equal(take.residuals, 0.0)
    # The independent reader sees the same numbers.
    first, labels, pts = c3d_package_read(animface_dir / f"{name}.c3d")
    assert first == take.first_frame and labels == list(take.labels)
    np.testing.assert_allclose(take.positions, pts[:, :, :3], rtol=0, atol=1e-4)


def test_check_c3d_layout(animface_dir):
    lay = check_c3d(animface_dir / "Nose.c3d")
    assert (lay.points, lay.frames, lay.first_frame, lay.float_storage, lay.processor) == (41, 962, 1, True, "Intel")


def with_gaps(take: Take, rng) -> Take:
    pos = take.positions.copy()
    miss = rng.random(pos.shape[:2]) < 0.05
    miss[10:17, 3] = True
    pos[miss] = np.nan
    res = np.where(miss, np.nan, rng.integers(0, 40, pos.shape[:2]) / 10.0)  # 0 to 3.9 mm in the format's 0.1 mm steps
    return Take(take.labels, pos, take.rate, first_frame=17, residuals=res)


def test_write_read_back_by_ezc3d_and_c3d(jaw, tmp_path, rng):
    take = with_gaps(small_take(jaw, 120), rng)
    out = write_take(take, tmp_path / "gaps.c3d")
    # mimika itself
    back = read_take(out)
    assert back.labels == take.labels and back.first_frame == 17 and back.rate == take.rate
    np.testing.assert_array_equal(back.missing, take.missing)
    np.testing.assert_allclose(back.positions, take.positions, rtol=1e-7, atol=1e-4)  # float32 storage
    np.testing.assert_allclose(back.residuals, take.residuals, atol=1e-12)
    # ezc3d: (4, m, F), 0-based first frame, NaN for invalid points
    e = ezc3d.c3d(str(out))
    assert e["header"]["points"]["first_frame"] == 16
    assert list(e["parameters"]["POINT"]["LABELS"]["value"]) == list(take.labels)
    assert e["parameters"]["POINT"]["UNITS"]["value"][0].strip() == "mm"
    assert e["parameters"]["POINT"]["RATE"]["value"][0] == take.rate
    pts = e["data"]["points"][:3].transpose(2, 1, 0)
    np.testing.assert_allclose(pts, take.positions, rtol=1e-7, atol=1e-4)
    np.testing.assert_array_equal(e["data"]["meta_points"]["residuals"][0].T < 0, take.missing)
    # c3d package: 1-based first frame, invalid points as xyz 0 with residual -1
    first, labels, p = c3d_package_read(out)
    assert first == 17 and labels == list(take.labels)
    np.testing.assert_array_equal(p[:, :, 3] == -1, take.missing)
    np.testing.assert_array_equal(p[take.missing][:, :3], 0.0)
    np.testing.assert_allclose(p[~take.missing][:, :3], take.positions[~take.missing], rtol=1e-7, atol=1e-4)
    np.testing.assert_allclose(p[~take.missing][:, 3], take.residuals[~take.missing], atol=1e-6)  # its float32 scale
    assert e["parameters"]["POINT"]["SCALE"]["value"][0] == pytest.approx(-0.1)  # header and parameter agree


@pytest.mark.filterwarnings("ignore:No analog data")
def test_file_written_by_c3d_package(jaw, tmp_path, rng):
    take = small_take(jaw, 30)
    pts = np.zeros((30, take.n_markers, 5), dtype=np.float32)
    pts[..., :3] = take.positions
    pts[..., 3] = 2.0  # residual byte (low byte of the fourth word)
    pts[..., 4] = 6.0  # camera mask (high byte): must not be taken for the residual
    pts[5:9, 2, 3] = -1.0  # invalid
    pts[5:9, 2, :3] = 0.0
    w = c3d.Writer(point_rate=take.rate, point_units="cm  ")
    w.set_point_labels(list(take.labels))
    w.set_start_frame(40)
    w.add_frames([(p, np.zeros((0, 0), np.float32)) for p in pts])
    path = tmp_path / "pkg.c3d"
    with open(path, "wb") as fh:
        w.write(fh)
    back = read_take(path)
    assert back.first_frame == 40 and back.n_frames == 30 and back.labels == take.labels
    assert back.missing[5:9, 2].all() and back.missing.sum() == 4
    ok = ~back.missing
    np.testing.assert_allclose(back.residuals[ok], 20.0)  # 2 cm
    # POINT:UNITS cm -> mm
    np.testing.assert_allclose(back.positions[ok], 10 * pts[..., :3][ok], rtol=1e-6)
    # units= overrides a file that says the wrong unit
    again = read_take(path, units="mm")
    np.testing.assert_allclose(again.positions[ok], pts[..., :3][ok], rtol=1e-6)


def ezc3d_file(path, labels, positions, *, rate=60.0, units="mm", residuals=None):
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    pts = np.ones((4, len(labels), len(positions)))
    pts[:3] = np.asarray(positions).transpose(2, 1, 0)
    c["data"]["points"] = pts
    if residuals is not None:
        c["data"]["meta_points"] = {"residuals": np.asarray(residuals, float).T[None].copy()}
    c.write(str(path))
    return path


def test_more_than_255_markers_keep_labels2(tmp_path, rng):
    labels = [f"M{i:03d}" for i in range(300)]
    pos = rng.normal(0, 100, (4, 300, 3))
    path = ezc3d_file(tmp_path / "many.c3d", labels, pos)
    assert "LABELS2" in ezc3d.c3d(str(path))["parameters"]["POINT"]
    take = read_take(path)
    assert list(take.labels) == labels
    np.testing.assert_allclose(take.positions, pos, rtol=1e-6, atol=1e-4)
    # and mimika's own writer round-trips them
    back = read_take(write_take(take.replace(source=None), tmp_path / "many2.c3d"))
    assert back.labels == take.labels


@pytest.mark.parametrize("units,factor", [("m", 1000.0), ("cm", 10.0), ("mm", 1.0), ("MM", 1.0),
                                          ("meters", 1000.0), ("Millimetres", 1.0), ("centimeter", 10.0)])
def test_point_units_to_mm(tmp_path, rng, units, factor):
    pos = rng.normal(0, 1, (5, 3, 3))
    take = read_take(ezc3d_file(tmp_path / "u.c3d", ["a", "b", "c"], pos, units=units))
    np.testing.assert_allclose(take.positions, pos * factor, rtol=1e-6)


def test_negative_residual_or_nan_is_missing_in_all_coordinates(tmp_path, rng):
    pos = rng.normal(0, 10, (6, 2, 3))
    res = np.zeros((6, 2))
    res[2, 0] = -1
    pos[4, 1, 1] = np.nan  # one coordinate only
    take = read_take(ezc3d_file(tmp_path / "r.c3d", ["a", "b"], pos, residuals=res))
    expect = np.zeros((6, 2), bool)
    expect[2, 0] = expect[4, 1] = True
    np.testing.assert_array_equal(take.missing, expect)
    assert np.isnan(take.positions[expect]).all()
    assert np.isnan(take.residuals[expect]).all()
    np.testing.assert_array_equal(take.residuals[~expect], 0.0)


def test_missing_units_warns_and_takes_mm(tmp_path, rng):
    pos = rng.normal(0, 1, (3, 1, 3))
    path = ezc3d_file(tmp_path / "nounits.c3d", ["a"], pos, units="")
    with pytest.warns(UserWarning, match="POINT:UNITS"):
        take = read_take(path)
    np.testing.assert_allclose(take.positions, pos, rtol=1e-6)


def test_write_refuses_to_overwrite_its_source(tmp_path, jaw):
    path = write_c3d(small_take(jaw, 5), tmp_path / "a.c3d")
    take = read_take(path)
    before = path.read_bytes()
    with pytest.raises(OutputError, match="overwrite"):
        write_take(take, path)
    assert path.read_bytes() == before


def test_write_refuses_frames_beyond_the_header(tmp_path, jaw):
    with pytest.raises(TakeFormatError, match="1..65535"):
        write_c3d(small_take(jaw, 5).replace(first_frame=0), tmp_path / "zero.c3d")
    assert list(tmp_path.iterdir()) == []


# found by a mutation review: the suite missed a change here
def test_dec_float_residual_words():
    from mimika.io.c3d import C3DLayout, _residual_words
    words = np.array([[1.0, 2.0, 3.0, 7.0]], dtype="<f4")  # one frame, one point: x y z, fourth word
    vax = (words * 4).astype("<f4").view("<u2").reshape(-1, 2)[:, ::-1].copy().tobytes()
    lay = C3DLayout(1, 1, 1, True, "DEC", 0, 4, -1.0, 60.0)
    np.testing.assert_array_equal(_residual_words(vax, lay), [[7.0]])
