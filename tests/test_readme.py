"""The README's Python snippet runs as written (from a folder where `samples/` is the repository's)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mimika.io.usd import skinned_points, validate_usd

ROOT = Path(__file__).resolve().parents[1]


def test_readme_python_snippet_runs_and_its_usd_is_its_points(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    start = text.index("```python\nfrom mimika.io import read_take")
    code = text[start + len("```python\n"): text.index("```", start + 10)]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "samples").symlink_to(ROOT / "samples")
    ns: dict = {}
    exec(compile(code, "README.md", "exec"), ns)
    assert validate_usd(tmp_path / "jaw.usdc") == []
    _, P = skinned_points(tmp_path / "jaw.usdc", time_codes=[1.0, 442.0])
    np.testing.assert_allclose(P, ns["points"][[0, 441]], atol=1e-3)  # the snippet's Eq. 8 is what the file skins
