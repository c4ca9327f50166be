"""TRC takes (OpenSim / Motion Analysis), from a file written here out of a real take."""

from __future__ import annotations

import numpy as np
import pytest

from mimika.engine.records import Take
from mimika.errors import TakeFormatError
from mimika.io import read_take

from tests.io.test_c3d import source_labels


def trc_file(take: Take, path, *, units="mm", scale=1.0, rate=None) -> None:
    """A TRC file laid out as OpenSim writes it (tab-separated, gaps as empty cells)."""
    m, F = take.n_markers, take.n_frames
    rate = take.rate if rate is None else rate
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate:.2f}\t{rate:.2f}\t{F}\t{m}\t{units}\t{rate:.2f}\t{take.first_frame}\t{F}",
        "Frame#\tTime\t" + "\t".join(f"{lab}\t\t" for lab in take.labels),
        "\t\t" + "\t".join(f"X{j + 1}\tY{j + 1}\tZ{j + 1}" for j in range(m)),
        "",
    ]
    for i in range(F):
        cells = [str(take.first_frame + i), f"{i / take.rate:.5f}"]
        for j in range(m):
            p = take.positions[i, j] / scale
            cells += ["", "", ""] if np.isnan(p).any() else [f"{v:.5f}" for v in p]
        lines.append("\t".join(cells))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


@pytest.fixture(scope="module")
def cheeks(animface_dir) -> Take:
    t = read_take(animface_dir / "Cheeks.c3d")
    return Take(t.labels, t.positions[:60], t.rate, first_frame=5)


@pytest.mark.parametrize("units,scale", [("mm", 1.0), ("m", 1000.0), ("cm", 10.0), ("Meters", 1000.0), ("millimeters", 1.0)])
def test_trc_read(cheeks, tmp_path, animface_dir, rng, units, scale):
    pos = cheeks.positions.copy()
    pos[rng.random(pos.shape[:2]) < 0.05] = np.nan
    pos[:, -1][-2:] = np.nan  # trailing gap cells at the end of a row
    take = cheeks.replace(positions=pos)
    path = tmp_path / "take.trc"
    trc_file(take, path, units=units, scale=scale)
    back = read_take(path)
    assert list(back.labels) == source_labels(animface_dir)
    assert back.rate == 60.0 and back.first_frame == 5 and back.n_frames == 60
    np.testing.assert_array_equal(back.missing, take.missing)
    np.testing.assert_allclose(back.positions, take.positions, rtol=0, atol=scale * 1e-5)


def test_trc_units_override(cheeks, tmp_path):
    path = tmp_path / "wrong.trc"
    trc_file(cheeks, path, units="mm", scale=1000.0)  # values in m, header says mm
    np.testing.assert_allclose(read_take(path, units="m").positions, cheeks.positions, atol=1e-2)


def test_a_cut_off_header_says_truncated_not_that_it_lacks_pathfiletype(tmp_path):
    """A TRC cut after its values line was refused as "expected a TRC file starting
    'PathFileType', got 'PathFileType...'", a line that contradicts itself."""
    p = tmp_path / "cut.trc"
    p.write_text("PathFileType\t4\t(X/Y/Z)\tcut.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n60\t60\t1\t2\tmm\n")
    with pytest.raises(TakeFormatError, match=r"cut\.trc: truncated TRC: expected 5 header lines .* got 3 lines$"):
        read_take(p)
