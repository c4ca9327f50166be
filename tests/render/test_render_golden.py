"""Golden images: the scanned head driven by the AnimFace Jaw take, on llvmpipe at 256x256.

Tolerance (per frame), for drivers other than the one that made the goldens:
- at most 0.1 % of pixels may differ by more than 2/255 in any channel (a flipped edge sample);
- and the mean signed difference, each value's capped at +-2/255, is at most 0.05/255 either
  way: a shift of one step over a tenth of the picture fails (a 1 % change of a light or a
  colour gain does), while rounding that flips either way on another driver averages out.
On llvmpipe the frames are byte-identical run to run. Skinning is pinned to the CPU, as CI
frame-diff jobs should pin it (docs/render.md). Regenerate with
``pytest tests/render --regen-golden`` (or ``MIMIKA_REGEN_GOLDEN=1``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mimika.render import Renderer, read_png, write_png
from mimika.render.diff import compare_images, heatmap

GOLDEN = Path(__file__).parent / "golden"
# file frame numbers of the take (row + first_frame), as `mimika render -o f.####.png` names its
# frames, so `mimika diff tests/render/golden/ frames/` compares the same frames; 442: the jaw at its widest
FRAMES = (1, 442, 801, 1211)
THRESHOLD, MAX_FRACTION = 2 / 255, 0.001
MAX_CAPPED_MEAN = 0.05  # in 1/255: |mean of clip(difference, -2, 2)| over every channel of every pixel


@pytest.fixture(scope="module")
def golden_renderer(jaw, gl_context):
    rig, pos, H, take, mesh = jaw
    return Renderer(rig, mesh=mesh, width=256, height=256, skinning="cpu", ctx=gl_context)


@pytest.mark.parametrize("frame", FRAMES)
def test_jaw_frame_matches_golden(jaw, golden_renderer, ctx, frame, regen_golden, tmp_path):
    rig, pos, H, take, _ = jaw
    row = frame - take.first_frame
    img = golden_renderer.render(pos[row], head_transform=H[row])
    path = GOLDEN / f"jaw.{frame:04d}.png"
    if regen_golden:
        write_png(path, img)
        pytest.skip(f"regenerated {path}")
    if not path.exists():
        pytest.fail(f"no golden image {path}; run pytest tests/render --regen-golden")
    fd, per_px = compare_images(read_png(path), img, threshold=THRESHOLD, max_fraction=MAX_FRACTION,
                                max_shift=MAX_CAPPED_MEAN / 255)  # as `mimika diff --max-shift 0.05/255`
    capped = fd.mean_shift * 255
    if not fd.passed:
        hp = write_png(tmp_path / f"diff.{frame:04d}.png", heatmap(per_px, threshold=THRESHOLD))
        write_png(tmp_path / f"got.{frame:04d}.png", img)
        pytest.fail(f"frame {frame}: {fd.fraction_over:.4%} of pixels over 2/255 (allowed 0.1 %), max "
                    f"{fd.max_abs * 255:.0f}/255, capped mean {capped:+.3f}/255 (allowed +-{MAX_CAPPED_MEAN}); heat map {hp}")


def test_golden_frames_show_motion():
    """The baselines themselves are not four copies of one picture (the jaw moves)."""
    imgs = [read_png(GOLDEN / f"jaw.{f:04d}.png").astype(int) for f in FRAMES]
    for a, b in zip(imgs, imgs[1:]):
        assert (np.abs(a - b).max(-1) > 8).mean() > 0.002
