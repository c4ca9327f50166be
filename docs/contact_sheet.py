"""Make docs/contact_sheet.png: the AnimFace Jaw take retargeted onto the scanned head.

    .venv/bin/python docs/contact_sheet.py [-o docs/contact_sheet.png]

The real pipeline, nothing from the tests: ``mimika.io.read_take`` (C3D), ``read_layout``,
``read_mesh`` (the scan in mm, UVs flipped by its sidecar), ``mimika.engine.retarget.retarget``
with the fiducial template (``mimika.io.load_fiducial_template``), then :class:`Renderer` with the
default camera, 12 frames spread over the take (the jaw's widest frame among them), each with its
head motion (``Retarget.head_transforms``). 4 x 3 tiles of 320 x 320, frame numbers written on.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from mimika.engine.retarget import retarget
from mimika.io import load_fiducial_template, read_layout, read_mesh, read_take
from mimika.render import Renderer, write_png

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"
TILE, COLS, ROWS = 320, 4, 3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("-o", "--output", default=str(ROOT / "docs" / "contact_sheet.png"))
    a = ap.parse_args()
    take = read_take(SAMPLES / "animface" / "Jaw.c3d")
    mesh = read_mesh(SAMPLES / "lee-perry-smith-head" / "LeePerrySmith.glb")
    rt = retarget(take, read_layout(SAMPLES / "animface" / "animface41.layout.toml"), mesh,
                  template=load_fiducial_template())
    rig = rt.rig
    pos = rt.take.positions[:, rig.order_of(rt.take.labels)]  # (F, m, 3) head space, rig order
    widest = int(np.nanargmin(np.nanmin(pos[:, :, 1], axis=1)))  # lowest marker: jaw at its widest
    frames = np.unique(np.r_[np.linspace(0, len(pos) - 1, COLS * ROWS - 1).round().astype(int), widest])
    r = Renderer(rig, mesh=mesh, width=TILE, height=TILE)
    sheet = Image.new("RGBA", (COLS * TILE, ROWS * TILE))
    for k, f in enumerate(frames):
        tile = Image.fromarray(r.render(pos[f], head_transform=rt.head_transforms[f]))
        ImageDraw.Draw(tile).text((8, 6), f"frame {take.first_frame + f}", fill=(235, 235, 235, 255))
        sheet.paste(tile, ((k % COLS) * TILE, (k // COLS) * TILE))
    r.release()
    print(write_png(a.output, np.asarray(sheet)))


if __name__ == "__main__":
    main()
