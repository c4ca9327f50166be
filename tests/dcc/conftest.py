"""The Blender tier: runs only under ``make test-dcc``, which sets ``MIMIKA_DCC_PYTHON``.

Blender (bpy 5.0.1) pins numpy < 2 and mimika needs numpy 2, so bpy lives in its own venv
(``.venv-dcc``) and runs as a subprocess (``blender_dump.py``) that imports a USD file and dumps
the evaluated mesh per frame; the comparison with Eq. 8 runs here, in mimika's venv.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "io"))  # the shared USD test scenes (tests/io/usd_scene.py)

DCC_PYTHON = os.environ.get("MIMIKA_DCC_PYTHON")


@pytest.fixture(autouse=True)
def _needs_blender():
    if not DCC_PYTHON:
        pytest.skip("the Blender tier runs under `make test-dcc` (MIMIKA_DCC_PYTHON unset)")
    if not Path(DCC_PYTHON).is_file():
        pytest.fail(f"MIMIKA_DCC_PYTHON must be Blender's venv python, got missing {DCC_PYTHON!r}")


@pytest.fixture
def blender(tmp_path):
    """``blender(usd_path, fps) -> (frames (F,), points (F, n, 3), rest (n, 3), info dict)``; the
    dict's ``bone_heads`` (F, B, 3) are the posed bones' heads (armature space), named by ``bones``,
    and its ``world`` (F, 4, 4) the mesh object's world matrix (Blender's world is in metres)."""

    def run(usd_path, fps):
        out = tmp_path / (Path(usd_path).stem + ".blender.npz")
        proc = subprocess.run(
            [DCC_PYTHON, str(HERE / "blender_dump.py"), str(usd_path), str(out), repr(float(fps))],
            capture_output=True, text=True, timeout=600,
        )
        if proc.returncode != 0:
            pytest.fail(f"Blender failed on {usd_path} (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
        with np.load(out, allow_pickle=False) as z:
            return z["frames"], z["points"], z["rest"], {**json.loads(str(z["info"][()])), "bone_heads": z["bone_heads"],
                                                                                "world": z["world"]}

    return run


@pytest.fixture
def run_import_script():
    """``run_import_script(script, out_npz, frame, how) -> (points (n, 3), rest (n, 3), info)``:
    Blender runs a mimika import script (``how``: ``"file"`` as ``blender --python``, ``"text"``
    as the Text Editor) and dumps the skinned mesh at ``frame`` (blender_script_run.py)."""

    def run(script, out, frame, how="file"):
        proc = subprocess.run([DCC_PYTHON, str(HERE / "blender_script_run.py"), str(script), str(out), str(int(frame)), how],
                              capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            pytest.fail(f"Blender failed on {script} (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
        with np.load(out, allow_pickle=False) as z:
            return z["points"], z["rest"], json.loads(str(z["info"][()]))

    return run
