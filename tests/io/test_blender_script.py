"""The Blender import script of a USD export (mimika.io.blender, export-usd --blender-script):
what it holds and what is refused. Blender running it is the Blender tier's
(tests/dcc/test_blender.py)."""

from __future__ import annotations

import ast

import pytest

from mimika.cli import main
from mimika.errors import ExportError
from mimika.io.blender import blender_script, write_blender_script

from usd_scene import take_files


def _constants(text: str) -> dict:
    """The script's top-level constants, read by Python's own parser."""
    out = {}
    for node in ast.parse(text).body:
        if isinstance(node, ast.Assign):
            for target in node.targets:
                names = [target] if isinstance(target, ast.Name) else list(getattr(target, "elts", []))
                values = [node.value] if isinstance(target, ast.Name) else list(getattr(node.value, "elts", []))
                for n, v in zip(names, values):
                    if isinstance(n, ast.Name) and isinstance(v, ast.Constant):
                        out[n.id] = v.value
    return out


def test_the_script_holds_the_rate_the_range_and_the_relative_path(tmp_path):
    usd = tmp_path / "usd" / "jaw.usdc"
    text = blender_script(tmp_path / "scripts" / "jaw.py", usd, rate=59.94, start=101, end=250)
    c = _constants(text)
    assert c["RATE"] == 59.94 and (c["FRAME_START"], c["FRAME_END"]) == (101, 250)
    assert c["USD"] == "../usd/jaw.usdc" and c["USD_ABSOLUTE"] == str(usd.resolve())
    assert "bpy.ops.wm.usd_import" in text and "import_skeletons=True" in text


def test_file_names_enter_the_script_as_string_literals_only(tmp_path):
    """A newline or a quote in a file name cannot become code: the script's statements are the
    template's, whatever the names."""
    evil = 'a\nprint("INJECTED")\n#'
    text = blender_script(tmp_path / f"{evil}.py", tmp_path / f"{evil}'q\".usdc", rate=60.0, start=1, end=3)
    plain = blender_script(tmp_path / "s.py", tmp_path / "a.usdc", rate=60.0, start=1, end=3)
    kinds = lambda t: [type(n).__name__ for n in ast.parse(t).body]  # noqa: E731
    assert kinds(text) == kinds(plain)
    assert _constants(text)["USD"] == f"{evil}'q\".usdc" and "INJECTED" not in "".join(
        ast.unparse(n) for n in ast.parse(text).body if not isinstance(n, ast.Assign))


@pytest.mark.parametrize("kw, match", [
    ({"rate": 0}, "rate must be a positive finite number"),
    ({"rate": float("nan")}, "rate must be a positive finite number"),
    ({"start": 10, "end": 5}, "start <= end"),
    ({"start": 1.5}, "whole frame numbers"),
])
def test_bad_values_are_refused(tmp_path, kw, match):
    args = {"rate": 60.0, "start": 1, "end": 10, **kw}
    with pytest.raises(ExportError, match=match):
        write_blender_script(tmp_path / "s.py", tmp_path / "a.usdc", **args)
    assert not (tmp_path / "s.py").exists()


def test_export_usd_writes_it_beside_the_usd_and_refuses_bad_names(tmp_path, capsys):
    rig, rig_path, still, _ = take_files(tmp_path, slice(0, 5))
    out, py = tmp_path / "o" / "still.usdc", tmp_path / "o" / "still_blender.py"
    assert main(["export-usd", str(still), "--rig", str(rig_path), "-o", str(out), "--blender-script", str(py)]) == 0
    assert f"wrote {py} (blender --python {py}: imports it at 60 fps)" in capsys.readouterr().out
    c = _constants(py.read_text())
    assert (c["USD"], c["RATE"], c["FRAME_START"], c["FRAME_END"]) == ("still.usdc", 60.0, 1, 5)
    for bad, needle in ((str(tmp_path / "o" / "s.txt"), "--blender-script must name a .py file"),
                        (str(still), "--blender-script must name a .py file"),
                        (str(tmp_path / "o" / "still.usdc"), "--blender-script must name a .py file")):
        assert main(["export-usd", str(still), "--rig", str(rig_path), "-o", str(tmp_path / "p.usdc"),
                     "--blender-script", bad]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1
    assert not (tmp_path / "p.usdc").exists()  # refused before any output
