"""``mimika rig`` end to end on the ICT face (written as an OBJ in mm) and the AnimFace layout."""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))
from _rigdata import ict_face, ict_markers  # noqa: E402
from _recipes import prepare_recipe  # noqa: E402

from mimika.cli import main  # noqa: E402
from mimika.engine import Rig  # noqa: E402
from mimika.io import format_layout  # noqa: E402


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("rig")
    mesh, _, _ = ict_face()
    markers, ids, layout = ict_markers()
    obj = d / "face.obj"
    mesh.export(obj)
    (d / "face.layout.toml").write_text(format_layout(layout))
    (d / "pos.csv").write_text("label,x,y,z\n" + "".join(f"{k},{float(p[0])!r},{float(p[1])!r},{float(p[2])!r}\n" for k, p in markers.items()))
    (d / "vid.csv").write_text("".join(f"{k},{i}\n" for k, i in zip(markers, ids)))
    return d


def _run(files, *extra):
    return main(["rig", str(files / "face.obj"), "--units", "mm", "--layout", str(files / "face.layout.toml"), *extra])


def test_help(capsys):
    with pytest.raises(SystemExit) as e:
        main(["rig", "--help"])
    assert e.value.code == 0 and "--export-colored" in capsys.readouterr().out


def test_positions_csv_gives_a_rig_and_a_summary(files, tmp_path, capsys):
    out = tmp_path / "face.rig.npz"
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(out)) == 0
    text = capsys.readouterr().out
    for word in ("expressive", "static", "triangles", "negative weights", "clamped", "seam"):
        assert word in text
    rig = Rig.load(out)
    assert rig.n_markers == 40 and rig.provenance["parameters"]["weights"] == "six"
    np.testing.assert_allclose(rig.weights[rig.expressive].astype(np.float64).sum(1), 1.0, atol=1e-6)
    np.testing.assert_allclose(rig.weights.astype(np.float64).sum(1) + rig.head_weight, 1.0, atol=1e-6)


def test_falloff_and_smooth_options_reach_the_rig(files, tmp_path, capsys):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(a), "--falloff", "0", "--smooth", "0") == 0
    assert "0 in the falloff band (0.0 mm)" in capsys.readouterr().out
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(b), "--quiet", "--falloff", "12.5", "--smooth", "3") == 0
    ra, rb = Rig.load(a), Rig.load(b)
    assert not ra.band.any() and rb.band.sum() > 100
    assert (rb.provenance["parameters"]["falloff"], rb.provenance["parameters"]["smooth_iterations"]) == (12.5, 3)
    np.testing.assert_array_equal(ra.static, ra.owner < 0)
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(tmp_path / "c.npz"), "--falloff", "-1") == 2
    assert "falloff must be a finite distance >= 0 mm" in capsys.readouterr().err
    # 1e300 built a rig whose whole head moved with the face's border
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(tmp_path / "c.npz"), "--falloff", "1e300") == 2
    err = capsys.readouterr().err
    assert "--falloff must be at most 1500 mm" in err and err.count("\n") == 1 and not (tmp_path / "c.npz").exists()


def test_vertex_csv_gives_the_same_rig(files, tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.NPZ"  # the suffix in any case, as for every output
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(a), "--quiet") == 0
    assert _run(files, "--markers", str(files / "vid.csv"), "-o", str(b), "--quiet") == 0
    ra, rb = Rig.load(a), Rig.load(b)
    np.testing.assert_allclose(ra.rest_markers, rb.rest_markers, atol=1e-5)
    np.testing.assert_array_equal(ra.triangles, rb.triangles)


def test_colored_export_dominant_and_heat_map(files, tmp_path, capsys):
    glb = tmp_path / "w.glb"
    out = tmp_path / "r.npz"
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(out), "--export-colored", str(glb)) == 0
    assert f"wrote {glb} (vertex colours: each vertex's dominant marker)" in capsys.readouterr().out
    rig = Rig.load(out)
    m = trimesh.load(glb, force="mesh", process=False)
    col = np.asarray(m.visual.vertex_colors)
    assert len(col) == rig.n_vertices
    grey = (col[:, :3] == 128).all(1)
    np.testing.assert_array_equal(grey, rig.static)
    assert len(np.unique(col[~rig.static][:, :3], axis=0)) >= rig.n_markers // 2
    heat = tmp_path / "h.glb"
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(out), "--export-colored", str(heat), "--marker", "Chin", "--quiet") == 0
    hc = np.asarray(trimesh.load(heat, force="mesh", process=False).visual.vertex_colors)
    k = rig.index("Chin")
    w = np.where(rig.influences == k, rig.weights, 0).sum(1)
    assert (hc[w > 0.9][:, 0] == 255).all() and (hc[w > 0.9][:, 1] < 40).all()  # red
    if (w < -0.05).any():
        assert (hc[w < -0.05][:, 2] == 255).all() and (hc[w < -0.05][:, 0] < 255).all()  # blue


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--markers", "MISSING.csv", "-o", "x.npz"], "No such file"),
        (["--markers", "pos.csv", "-o", "x.txt"], "must name a .npz"),
        (["--markers", "pos.csv", "-o", "x.npz", "--method", "graph", "--lam-fit", "0"], "--lam-fit must be a number > 0 and at most 1e+12, or inf"),
        (["--markers", "pos.csv", "-o", "x.npz", "--marker", "Chin"], "--marker needs --export-colored"),
        (["--markers", "bad.csv", "-o", "x.npz"], "expected rows label,x,y,z"),
        (["--markers", "pos.csv", "-o", "x.npz", "--export-colored", "w.glb", "--marker", "Nope"], "'Nope' is not in the rig"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(files, tmp_path, capsys, monkeypatch, extra, message):
    (tmp_path / "bad.csv").write_text("a,1,2\nb,3\n")
    monkeypatch.chdir(tmp_path)
    extra = [str(files / e) if e == "pos.csv" else e for e in extra]
    assert _run(files, *extra) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "x.npz").exists()


def test_far_and_unused_markers_are_warned_about(files, tmp_path, capsys):
    """Markers snapped from more than 20 mm are named; so are markers in no marker triangle (the
    rig then silently lacks that part of the face)."""
    from mimika.engine import build_rig
    from mimika.io import read_layout

    markers, ids, layout = ict_markers()
    moved = dict(markers)
    for lab in ("Chin", "Nasion"):
        moved[lab] = moved[lab] + np.array([0.0, 0.0, 35.0])
    csv = tmp_path / "moved.csv"
    csv.write_text("".join(f"{k},{float(p[0])!r},{float(p[1])!r},{float(p[2])!r}\n" for k, p in moved.items()))
    assert _run(files, "--markers", str(csv), "-o", str(tmp_path / "a.npz"), "--quiet") == 0
    err = capsys.readouterr().err
    assert "2 markers are more than 20 mm from the surface" in err
    assert re.search(r"Nasion \(\d\d mm\), Chin \(\d\d mm\)$", err.strip())  # the moved ones, with their distances
    # a hand triangulation that leaves Chin out: Chin moves nothing, and the warning says so
    rig = build_rig(trimesh.load(files / "face.obj", process=False), markers, read_layout(files / "face.layout.toml"))
    chin = rig.index("Chin")
    keep = [tuple(rig.labels[k] for k in t) for t in rig.triangles if chin not in t]
    lay = read_layout(files / "face.layout.toml")
    (tmp_path / "hand.layout.toml").write_text(format_layout(dataclasses.replace(lay, triangles=tuple(keep))))
    assert main(["rig", str(files / "face.obj"), "--units", "mm", "--layout", str(tmp_path / "hand.layout.toml"),
                 "--markers", str(files / "pos.csv"), "-o", str(tmp_path / "b.npz"), "--quiet"]) == 0
    err = capsys.readouterr().err
    m = re.search(r"(\d+) of 40 markers are in no marker triangle and move nothing: ([^(]+) \(triangulation: layout", err)
    named = m.group(2).split(", ")
    in_kept = {lab for t in keep for lab in t}
    assert set(named) == set(rig.labels) - in_kept and "Chin" in named and int(m.group(1)) == len(named)
    assert "more than 20 mm" not in err


def test_never_overwrites_an_input(files, tmp_path, capsys):
    glb = tmp_path / "face.glb"
    ict_face()[0].export(glb)
    before = glb.read_bytes()
    args = ["rig", str(glb), "--units", "mm", "--layout", str(files / "face.layout.toml"), "--markers", str(files / "pos.csv")]
    assert main(args + ["-o", str(tmp_path / "r.npz"), "--export-colored", str(glb)]) == 2
    assert "would overwrite the input" in capsys.readouterr().err
    assert glb.read_bytes() == before and not (tmp_path / "r.npz").exists()


def test_train_shapes_fits_the_weights_and_reports_it(files, tmp_path, capsys):
    mesh, names, deltas = ict_face()
    np.savez(tmp_path / "facs.npz", neutral=mesh.vertices, deltas=deltas, names=np.array(names))
    plain, trained = tmp_path / "plain.npz", tmp_path / "trained.npz"
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(plain), "--quiet") == 0
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(trained), "--train-shapes", str(tmp_path / "facs.npz"),
                "--train-ridge", "0.3") == 0
    text = capsys.readouterr().out
    assert "trained on 53 example shapes (ridge 0.3)" in text
    a, b = Rig.load(plain), Rig.load(trained)
    t = b.provenance["training"]
    assert t["ridge"] == 0.3 and t["rms_after_mm"] < t["rms_before_mm"]
    assert np.abs(a.weights - b.weights).max() > 0.01
    np.testing.assert_array_equal(a.static, b.static)
    nn = tmp_path / "nn.npz"
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(nn), "--train-shapes", str(tmp_path / "facs.npz"),
                "--train-nonnegative") == 0
    assert "(ridge 0.1, non-negative)" in capsys.readouterr().out
    c = Rig.load(nn)
    assert c.weights[c.expressive].min() >= 0.0 and c.provenance["training"]["nonnegative"] is True


def test_train_shapes_of_another_mesh_or_bad_ridge_exit_2(files, tmp_path, capsys):
    mesh, names, deltas = ict_face()
    np.savez(tmp_path / "other.npz", neutral=mesh.vertices + [0.0, 0.0, 2.0], deltas=deltas[:3])
    out = tmp_path / "r.npz"
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(out), "--train-shapes", str(tmp_path / "other.npz")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "must be the rig mesh" in err[0] and "2 mm apart" in err[0]
    assert not out.exists()
    with pytest.raises(SystemExit) as e:
        _run(files, "--markers", str(files / "pos.csv"), "-o", str(out), "--train-shapes", str(tmp_path / "other.npz"),
             "--train-ridge", "0")
    assert e.value.code == 2 and "expected a positive number" in capsys.readouterr().err
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(out), "--train-shapes", str(tmp_path / "nope.npz")) == 2
    assert "nope.npz" in capsys.readouterr().err
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(out), "--train-ridge", "0.5") == 2
    assert "--train-ridge needs --train-shapes, got --train-ridge 0.5 alone" in capsys.readouterr().err
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(out), "--train-nonnegative") == 2
    assert "--train-nonnegative needs --train-shapes" in capsys.readouterr().err
    assert not out.exists()


def test_the_ict_training_recipe_in_rig_md_runs_as_written(tmp_path, monkeypatch, capsys):
    """docs/rig.md's 'Try it on the bundled ICT face': the Python block and the command, as they
    are in the doc, from the repository root's paths."""
    (argv,) = prepare_recipe("rig.md", "ict-training-recipe", tmp_path, monkeypatch)
    capsys.readouterr()
    assert main(argv[1:]) == 0
    out = capsys.readouterr().out
    assert re.search(r"trained on 53 example shapes \(ridge 0\.1\): RMS 0\.826 -> 0\.664 mm on the examples", out), out
    assert Rig.load(tmp_path / "ict.rig.npz").provenance["training"]["shapes"] == 53


def test_preprocess_keeps_vertex_id_markers_on_the_mesh_as_read(tmp_path, samples):
    """label,vertex ids refer to the mesh as read; --preprocess renumbers its vertices, so the ids
    are looked up before it and the markers land where they were (not on other vertices)."""
    from mimika.io import read_mesh

    obj = samples / "ict-facekit" / "obj" / "generic_neutral_mesh.obj"
    ids = samples / "ict-facekit" / "ict41.markers.csv"
    lay = samples / "animface" / "animface41.layout.toml"
    assert main(["rig", str(obj), "--preprocess", "--layout", str(lay), "--markers", str(ids), "-o", str(tmp_path / "p.npz"), "--quiet"]) == 0
    rig = Rig.load(tmp_path / "p.npz")
    raw = read_mesh(obj)
    want = {r.split(",")[0]: raw.vertices[int(r.split(",")[1])] for r in ids.read_text().split() if r and not r.startswith("label")}
    got = rig.rest_markers[[rig.index(lab) for lab in want]]
    d = np.linalg.norm(got - np.array(list(want.values())), axis=1)
    # where they were: most exactly; a few whose vertex preprocessing removed (at the eyelids) snap a few mm
    assert np.median(d) < 1e-6 and d.max() < 5.0 and (d < 1e-6).sum() >= 30
    assert rig.n_vertices == len(read_mesh(obj, preprocess=True).vertices) < len(raw.vertices)


def test_six_weight_regularisers_with_linear_weights_are_refused(files, capsys):
    """--lam-fit/--lam-affine regularise the six weights; --weights linear ignores them, so
    giving one with it is a mistake said in one line (it was accepted and did nothing)."""
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(files / "l.npz"), "--weights", "linear",
                "--lam-fit", "2", "--lam-affine", "5") == 2
    err = capsys.readouterr().err
    assert "--lam-fit, --lam-affine regularise the six weights; --weights linear does not use them" in err
    assert err.count("\n") == 1 and not (files / "l.npz").exists()


def test_neck_band_reaches_the_rig_and_its_summary(files, tmp_path, capsys):
    out = tmp_path / "neck.npz"
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(out), "--neck-band", "-136", "-160") == 0
    assert re.search(r"  neck blend: \d+ vertices from -136 to -160 mm \(\+Y\), \d+ on the body; pivot \(", capsys.readouterr().out)
    rig = Rig.load(out)
    assert rig.has_neck and rig.provenance["parameters"]["neck"] == [-136.0, -160.0]
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(tmp_path / "x.npz"), "--neck-band", "-100", "-160") == 2
    err = capsys.readouterr().err
    assert "must lie below the vertices the markers move" in err and err.count("\n") == 1
    assert not (tmp_path / "x.npz").exists()
    assert _run(files, "--markers", str(files / "pos.csv"), "-o", str(tmp_path / "x.npz"), "--neck-band", "-136", "-160000") == 2
    err = capsys.readouterr().err
    assert "within 10000 mm of the origin, got top -136 and bottom -160000" in err and err.count("\n") == 1
