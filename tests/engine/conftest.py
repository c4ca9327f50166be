"""Fixtures the clean-up tests share: the four real AnimFace takes, and 400 frames of Cheeks."""

from __future__ import annotations

import pytest

from _takes import TAKES

from mimika.io import read_take


@pytest.fixture(scope="session")
def animface(animface_dir):
    return {n: read_take(animface_dir / f"{n}.c3d") for n in TAKES}


@pytest.fixture(scope="session")
def cheeks(animface):
    """400 frames of Cheeks (file frames 201-600), with its residuals."""
    t = animface["Cheeks"]
    return t.replace(positions=t.positions[200:600], residuals=t.residuals[200:600], first_frame=201)
