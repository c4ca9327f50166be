"""Fuzzing the take readers with mutated real files: a MimikaError or a valid Take, nothing else.

ezc3d aborts the process on some malformed parameter sections; these tests only survive because
mimika checks the header and parameter section before handing the file over.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mimika.engine.records import Take
from mimika.errors import MimikaError
from mimika.io import read_take
from mimika.io.c3d import write_c3d
from mimika.io.csvtake import write_csv
from test_motive import motive_export  # tests/io: the layout helpers of the reader tests
from test_trc import trc_file


@pytest.fixture(scope="module")
def seeds(animface_dir, tmp_path_factory) -> dict[str, bytes]:
    """The first 50 frames of a real take, as mimika writes them, and the real C3D itself."""
    real = read_take(animface_dir / "Jaw.c3d")
    small = Take(real.labels, real.positions[:50], real.rate)
    d = tmp_path_factory.mktemp("seeds")
    few = Take(small.labels[:6], small.positions[:20, :6], small.rate)
    motive_export(few, d / "motive.csv")
    trc_file(few, d / "ours.trc")
    return {
        "ours.c3d": write_c3d(small, d / "ours.c3d").read_bytes(),
        "real.c3d": (animface_dir / "Nose.c3d").read_bytes(),
        "ours.csv": write_csv(few, d / "ours.csv").read_bytes(),
        "motive.csv": (d / "motive.csv").read_bytes(),
        "ours.trc": (d / "ours.trc").read_bytes(),
    }


def _check(path) -> None:
    try:
        take = read_take(path)
    except MimikaError:
        return
    assert isinstance(take, Take)
    assert take.positions.shape == (take.n_frames, take.n_markers, 3) and take.n_frames >= 1
    assert take.rate > 0 and np.isfinite(take.rate)
    assert not np.isinf(take.positions).any()
    # a missing sample is missing in all three coordinates
    nan = np.isnan(take.positions)
    np.testing.assert_array_equal(nan.any(axis=-1), nan.all(axis=-1))


header_edits = st.lists(
    st.tuples(st.integers(0, 2047), st.integers(0, 255)), min_size=1, max_size=12
)


#: Raise for a longer local run, e.g. MIMIKA_FUZZ_EXAMPLES=3000.
N = int(os.environ.get("MIMIKA_FUZZ_EXAMPLES", "150"))


@pytest.mark.filterwarnings("ignore::mimika.errors.MimikaWarning")
@settings(max_examples=N)
@given(which=st.sampled_from(["ours.c3d", "real.c3d"]), edits=header_edits, cut=st.none() | st.integers(0, 40000))
def test_mutated_c3d(seeds, tmp_path_factory, which, edits, cut):
    buf = bytearray(seeds[which])
    for at, value in edits:
        if at < len(buf):
            buf[at] = value  # header (0-511) and parameter blocks (512-2047)
    if cut is not None:
        buf = buf[:cut]
    path = tmp_path_factory.mktemp("fz") / "m.c3d"
    path.write_bytes(bytes(buf))
    _check(path)


@pytest.mark.filterwarnings("ignore::mimika.errors.MimikaWarning")
@settings(max_examples=max(N // 2, 1))
@given(
    edits=st.lists(
        st.tuples(st.integers(0, 10**6), st.sampled_from(["", "x", "nan", "inf", "-", "1e400", ",", "\n", "1.5", " "])),
        min_size=1,
        max_size=6,
    ),
    cut=st.none() | st.integers(0, 6000),
    which=st.sampled_from(["ours.csv", "motive.csv", "ours.trc"]),
)
def test_mutated_text_takes(seeds, tmp_path_factory, edits, cut, which):
    """A wide CSV, a Motive export and a TRC, each cell edit in any row, header rows included."""
    sep = "\t" if which.endswith(".trc") else ","
    rows = [r.split(sep) for r in seeds[which].decode("utf-8-sig").splitlines()]
    for at, value in edits:
        r = at % len(rows)
        c = (at // len(rows)) % len(rows[r])
        rows[r][c] = value.replace(",", sep)
    text = "\n".join(sep.join(r) for r in rows) + "\n"
    if cut is not None:
        text = text[:cut]
    path = tmp_path_factory.mktemp("fz") / f"m{Path(which).suffix}"
    path.write_text(text)
    _check(path)


def test_the_unmutated_seeds_read_and_a_data_edit_is_read_as_written(seeds, tmp_path, animface_dir):
    """The fuzz tests accept a MimikaError as an answer; this is what keeps a reader that refuses
    everything from passing them: the seeds themselves read back, and an edit of one number in a
    CSV's data rows is read as that number (and "nan" as a missing sample)."""
    real = read_take(animface_dir / "Jaw.c3d")
    for name, data in seeds.items():
        path = tmp_path / name
        path.write_bytes(data)
        take = read_take(path)
        _check(path)
        assert take.n_frames == {"ours.c3d": 50, "real.c3d": read_take(animface_dir / "Nose.c3d").n_frames}.get(name, 20)
        if name != "real.c3d":
            np.testing.assert_allclose(take.positions, real.positions[: take.n_frames, : take.n_markers], atol=1e-3)
    rows = [r.split(",") for r in seeds["ours.csv"].decode().splitlines()]
    rows[3][2] = "1.5"  # frame 3, first marker, X
    rows[5][6] = "nan"  # frame 5, second marker, Y
    path = tmp_path / "edit.csv"
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    take = read_take(path)
    assert take.positions[2, 0, 0] == 1.5
    assert np.isnan(take.positions[4, 1]).all() and not np.isnan(take.positions[4, 0]).any()
