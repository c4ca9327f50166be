"""Fixtures the job tests share: a short real take with gaps and a spike, for the [cleanup] keys."""

from __future__ import annotations

import numpy as np
import pytest

from mimika.io import read_take, write_take


@pytest.fixture(scope="session")
def gappy_take(tmp_path_factory, animface_dir):
    """File frames 1-200 of the Jaw take as a CSV (``Gappy.csv``) with gaps of 8, 12 and 20 frames
    (Mouth_Up from frame 41, Chin from 101, Lcheek_Down from 151) and a 5-frame spike, 15 mm
    forward, on Chin_L1 over frames 61-65 (longer than the 3 frames despiking takes by default)."""
    take = read_take(animface_dir / "Jaw.csv")
    pos = np.array(take.positions[:200])
    for label, row, length in (("Mouth_Up", 40, 8), ("Chin", 100, 12), ("Lcheek_Down", 150, 20)):
        pos[row:row + length, take.index(label)] = np.nan
    pos[60:65, take.index("Chin_L1")] += [0.0, 0.0, 15.0]
    return write_take(take.replace(positions=pos), tmp_path_factory.mktemp("gappy") / "Gappy.csv")
