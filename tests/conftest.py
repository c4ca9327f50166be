"""Shared fixtures: numpy raises on floating errors, a seeded rng, the bundled samples."""

from __future__ import annotations

import os
from pathlib import Path

import imageio_ffmpeg
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from mimika.engine import deform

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


@pytest.fixture(scope="session")
def example_deltas():
    """``make(rig, n, seed) -> (n, vertices, 3)`` example-shape deltas for a built rig (training
    tests): Eq. 8 of random marker displacements (sd 2 mm) plus a smooth bump (width 30 mm,
    amplitude sd 1.5 mm) that the built weights do not explain, so there is something to learn."""

    def make(rig, n: int, seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        dm = rng.normal(0.0, 2.0, (n, rig.n_markers, 3))
        deltas = np.stack([deform(rig, rig.rest_markers + d) - rig.vertices for d in dm])
        v = rig.vertices
        bump = np.exp(-np.sum((v - v[rig.expressive].mean(0)) ** 2, axis=1) / (2 * 30.0**2))
        return deltas + rng.normal(0.0, 1.5, (n, 1, 3)) * bump[None, :, None]

    return make


@pytest.fixture(scope="session")
def read_mp4():
    """``read(path) -> (frames, height, width, 3) uint8``: an MP4 decoded by imageio-ffmpeg's own
    ffmpeg (a test dependency), whatever ffmpeg wrote it."""

    def read(path) -> np.ndarray:
        gen = imageio_ffmpeg.read_frames(str(path))
        meta = next(gen)
        w, h = meta["size"]
        frames = [np.frombuffer(buf, np.uint8).reshape(h, w, 3) for buf in gen]
        return np.stack(frames) if frames else np.zeros((0, h, w, 3), np.uint8)

    return read
