"""Shared fixtures: numpy raises on floating errors, a seeded rng, the bundled samples."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "samples"

settings.register_profile(
    "mimika",
    deadline=None,
    max_examples=int(os.environ.get("MIMIKA_HYPOTHESIS_EXAMPLES", "40")),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    derandomize=True,
)
settings.load_profile("mimika")


@pytest.fixture(autouse=True)
def _numpy_raises():
    """Floating-point errors are bugs: make numpy raise on them inside every test."""
    old = np.seterr(all="raise")
    yield
    np.seterr(**old)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261214)


@pytest.fixture(scope="session")
def samples() -> Path:
    return SAMPLES


@pytest.fixture(scope="session")
def animface_dir() -> Path:
    return SAMPLES / "animface"


@pytest.fixture(scope="session")
def layout_path() -> Path:
    return SAMPLES / "animface" / "animface41.layout.toml"


@pytest.fixture(scope="session")
def head_path() -> Path:
    return SAMPLES / "lee-perry-smith-head" / "LeePerrySmith.glb"


@pytest.fixture(scope="session")
def ict_dir() -> Path:
    return SAMPLES / "ict-facekit"
