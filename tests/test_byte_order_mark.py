"""Text inputs saved by a Windows editor start with a UTF-8 byte-order mark: it is not content.
TOML and JSON parsers refuse it, so each reader of a layout, a fiducial file, a mesh sidecar, a
lights file and a job file decodes with ``utf-8-sig``."""

from __future__ import annotations

import shutil

import numpy as np

from mimika.io import read_fiducials, read_layout, read_mesh
from mimika.job.spec import load_job
from mimika.render.lights import DEFAULT_LIGHTS, read_lights

BOM = "\ufeff"


def _with_bom(src, dst):
    dst.write_text(BOM + src.read_text(encoding="utf-8"), encoding="utf-8")
    assert dst.read_bytes().startswith(b"\xef\xbb\xbf")
    return dst


def test_text_inputs_with_a_byte_order_mark_read_as_without(tmp_path, samples):
    lay = samples / "animface" / "animface41.layout.toml"
    assert read_layout(_with_bom(lay, tmp_path / "l.toml")) == read_layout(lay)
    head = samples / "lee-perry-smith-head" / "LeePerrySmith.glb"
    shutil.copy(head, tmp_path / "h.glb")
    _with_bom(head.with_name("LeePerrySmith.mimika.toml"), tmp_path / "h.mimika.toml")
    shutil.copy(head.with_name("Map-COL.jpg"), tmp_path / "Map-COL.jpg")
    mesh = read_mesh(tmp_path / "h.glb")
    np.testing.assert_allclose(mesh.vertices, read_mesh(head).vertices, rtol=0, atol=0)
    fid = samples / "lee-perry-smith-head" / "landmarks.json"
    a, b = read_fiducials(_with_bom(fid, tmp_path / "f.json"), mesh), read_fiducials(fid, mesh)
    assert a.names == b.names
    (tmp_path / "lights.toml").write_text(BOM + "[rim]\nradiance = [0, 0, 0]\n", encoding="utf-8")
    assert read_lights(tmp_path / "lights.toml")[2][1] == (0.0, 0.0, 0.0)
    assert read_lights(tmp_path / "lights.toml")[0] == DEFAULT_LIGHTS[0]
    (tmp_path / "job.toml").write_text(
        BOM + f'[job]\ntakes = ["{samples / "animface" / "Jaw.c3d"}"]\nlayout = "{lay}"\n'
        f'[[target]]\nmesh = "{head}"\n', encoding="utf-8")
    assert load_job(tmp_path / "job.toml").takes == ((samples / "animface" / "Jaw.c3d").resolve(),)
