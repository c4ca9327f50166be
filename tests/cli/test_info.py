"""``mimika info``: every sample take, the scanned head, a rig and example shapes, as a table and as JSON."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import trimesh
import pytest

from mimika.cli import main
from mimika.cli.info import take_summary
from mimika.engine import add_neck, build_rig
from mimika.engine.records import Take
from mimika.io import read_mesh, read_take, write_take

TAKES = {"Cheeks": 1499, "Eyebrows": 902, "Jaw": 1590, "Nose": 962}


def run_info(capsys, *args) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(["info", *map(str, args)])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("suffix", [".c3d", ".csv"])
@pytest.mark.parametrize("name", sorted(TAKES))
def test_info_on_every_sample(animface_dir, capsys, name, suffix):
    path = animface_dir / f"{name}{suffix}"
    code, out, err = run_info(capsys, path, "--json")
    assert code == 0 and err == ""
    info = json.loads(out)
    assert info["kind"] == "take" and info["frames"] == TAKES[name] and info["rate"] == 60.0
    assert info["first_frame"] == 1 and info["last_frame"] == TAKES[name]
    assert info["markers"] == 41 and len(info["labels"]) == 41 and info["missing_samples"] == 0
    np.testing.assert_allclose(info["duration"], (TAKES[name] - 1) / 60.0)
    pos = read_take(path).positions
    np.testing.assert_allclose(info["bbox_min"], pos.min(axis=(0, 1)))
    np.testing.assert_allclose(info["bbox_max"], pos.max(axis=(0, 1)))
    code, table, _ = run_info(capsys, path)
    assert code == 0
    assert f"{TAKES[name]} (1..{TAKES[name]})" in table and "60 Hz" in table
    assert all(lab in table for lab in info["labels"])
    assert "motive" not in info and "Motive export" not in table


def test_info_on_a_motive_export_says_what_it_left_out(animface_dir, tmp_path, capsys):
    from tests.io.test_motive import motive_export

    src = read_take(animface_dir / "Nose.c3d")
    motive_export(Take(src.labels, src.positions[:50], src.rate, first_frame=0), tmp_path / "nose_motive.csv")
    code, out, _ = run_info(capsys, tmp_path / "nose_motive.csv", "--json")
    info = json.loads(out)
    assert code == 0 and info["markers"] == 41 and info["first_frame"] == 0
    assert info["motive"]["left_out"] == ["1 rigid body", "3 rigid-body marker constraints", "2 unlabelled markers"]
    code, table, _ = run_info(capsys, tmp_path / "nose_motive.csv")
    assert ("Motive export    Format Version 1.23, take 'Face_001', captured 2026-12-15 09.41.56.863 AM, exported at "
            "60 Hz of 60 Hz captured, Meters length units, Global coordinates") in table
    assert ("left out         1 rigid body, 3 rigid-body marker constraints, 2 unlabelled markers (only labelled "
            "markers are read)") in table


def test_gap_counts(tmp_path, capsys, rng):
    pos = rng.normal(0, 10, (30, 3, 3))
    pos[0:4, 0] = np.nan  # a run of 4 at the start
    pos[10:12, 0] = np.nan  # and one of 2
    pos[29, 2] = np.nan  # one at the end
    take = Take(("a", "b", "c"), pos, 100.0, first_frame=7)
    s = take_summary(take)
    assert [(g["missing"], g["runs"], g["longest"]) for g in s["gaps"]] == [(6, 2, 4), (0, 0, 0), (1, 1, 1)]
    path = write_take(take, tmp_path / "g.c3d")
    code, out, _ = run_info(capsys, path, "--json")
    info = json.loads(out)
    assert code == 0 and info["gaps"] == s["gaps"] and info["first_frame"] == 7 and info["missing_samples"] == 7
    valid = pos[~np.isnan(pos[..., 0])]
    np.testing.assert_allclose(info["bbox_min"], valid.min(axis=0), rtol=1e-6)
    assert info["zero_samples"] == 0
    code, table, _ = run_info(capsys, path)
    assert "(0, 0, 0)" not in table


def test_samples_at_the_origin_are_counted_not_taken_for_gaps(tmp_path, capsys, rng):
    # the C3D manual makes (0, 0, 0) with a valid residual data; some exporters mean a gap
    pos = rng.normal(0, 10, (20, 2, 3))
    pos[3:6, 1] = 0.0
    pos[8, 0, 0] = 0.0  # one coordinate at 0 is an ordinary sample
    path = write_take(Take(("a", "b"), pos, 60.0), tmp_path / "z.c3d")
    code, out, _ = run_info(capsys, path, "--json")
    info = json.loads(out)
    assert code == 0 and info["zero_samples"] == 3 and info["missing_samples"] == 0
    code, table, _ = run_info(capsys, path)
    assert "samples at (0, 0, 0)  3 (kept as data; some exporters write gaps so)" in table


def test_info_on_the_scanned_head(head_path, capsys):
    code, out, err = run_info(capsys, head_path, "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["kind"] == "mesh"
    for key in ("vertices", "faces", "components", "boundary_loops", "non_manifold_edges", "bbox_min", "bbox_max", "units"):
        assert key in info
    # the welded scan as docs/meshes.md describes it (8,844 vertices, 17,684 faces, one closed
    # component), and its box as read_mesh gives it
    assert (info["vertices"], info["faces"], info["components"]) == (8844, 17684, 1)
    assert info["boundary_loops"] == 0 and info["non_manifold_edges"] == 0
    mesh = read_mesh(head_path)
    np.testing.assert_allclose(info["bbox_min"], mesh.bounds[0], atol=1e-6)
    np.testing.assert_allclose(info["bbox_max"], mesh.bounds[1], atol=1e-6)
    code, table, _ = run_info(capsys, head_path)
    assert code == 0 and f"{info['vertices']}" in table and "boundary loops" in table
    # where the units came from, and whether UVs and a texture were found
    assert info["units_from"] == "sidecar" and info["uvs"] and info["texture"]
    assert "x43 to mm, from the sidecar" in table and "uvs, texture        yes, yes" in table


def test_info_says_a_mesh_unit_was_guessed(tmp_path, head_path, capsys):
    cm = tmp_path / "head_cm.obj"
    m = read_mesh(head_path)
    m.apply_scale(0.1)
    m.export(cm)
    code, table, err = run_info(capsys, cm)
    assert code == 0, err
    assert "guessed from the size: a sidecar or --units says it" in table and "uvs, texture        no, no" in table


def test_info_says_a_mesh_was_turned_from_z_up(tmp_path, head_path, capsys):
    m = read_mesh(head_path)
    zup = tmp_path / "zup.ply"
    trimesh.Trimesh(m.vertices @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).T, m.faces, process=False).export(zup)
    (tmp_path / "zup.mimika.toml").write_text('units = "mm"\nup_axis = "Z"\n')
    code, table, err = run_info(capsys, zup)
    assert code == 0, err
    assert "up axis             Z in the file, read turned to +Y up (the sidecar's up_axis)" in table
    code, table, _ = run_info(capsys, head_path)
    assert "up axis" not in table  # a Y-up file (the default) gets no row


def test_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["info", "--help"])
    assert exc.value.code == 0
    assert "--json" in capsys.readouterr().out


def test_missing_file_is_one_line(tmp_path, capsys):
    code, out, err = run_info(capsys, tmp_path / "nope.c3d")
    assert code == 2 and out == "" and err.count("\n") == 1 and "nope.c3d" in err


def test_a_file_of_no_kind_info_reads_names_every_kind(tmp_path, capsys, samples):
    code, out, err = run_info(capsys, samples / "animface" / "animface41.layout.toml")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert "expected a take (.c3d .csv .trc, or such content), a mesh (.obj" in err and "got suffix '.toml'" in err
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(b"not a c3d file at all")
    code, _, err = run_info(capsys, bad)  # a damaged take keeps the reader's own message
    assert code == 2 and "expected a mesh" not in err and "bad.c3d" in err


def test_info_on_a_rig_and_on_example_shapes(tmp_path, capsys, example_deltas):
    """A rig file: its numbers are the rig's own (counts from its arrays, not its provenance
    text); a trained rig says how; example shapes: count, names, largest displacement."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))
    from _rigdata import ict_face, ict_markers

    from mimika.engine import ExampleShapes, build_rig, train_rig
    from mimika.io import write_shapes

    mesh, _, _ = ict_face()
    markers, _, layout = ict_markers()
    rig = build_rig(mesh, markers, layout)
    deltas = example_deltas(rig, 6, 3)
    shapes = ExampleShapes(neutral=rig.vertices, deltas=deltas, names=tuple(f"s{i}" for i in range(6)))
    trained = train_rig(rig, shapes)
    path = trained.save(tmp_path / "face.rig.npz")
    code, out, err = run_info(capsys, path, "--json")
    assert code == 0 and err == ""
    info = json.loads(out)
    assert info["kind"] == "rig" and info["labels"] == list(rig.labels) and info["markers"] == rig.n_markers
    assert (info["vertices"], info["faces"]) == (len(rig.vertices), len(rig.faces))
    assert (info["expressive"], info["band"], info["static"]) == (int(rig.expressive.sum()), int(rig.band.sum()), int(rig.static.sum()))
    assert info["expressive"] + info["band"] + info["static"] == len(rig.vertices)
    w = trained.weights[trained.expressive].astype(np.float64)
    assert info["negative_weights"] == int((w < -1e-6).sum()) and info["min_weight"] == pytest.approx(float(w.min()))
    assert info["training"]["shapes"] == 6 and info["parameters"]["method"] == "combined"
    code, table, _ = run_info(capsys, path)
    assert code == 0 and "trained on 6 example shapes" in table and f"{info['expressive']} expressive" in table
    sp = write_shapes(tmp_path / "facs.npz", shapes)
    code, out, _ = run_info(capsys, sp, "--json")
    info = json.loads(out)
    assert info["kind"] == "shapes" and info["shapes"] == 6 and info["names"] == [f"s{i}" for i in range(6)]
    np.testing.assert_allclose(info["max_displacement_mm"], np.linalg.norm(deltas, axis=-1).max(axis=1), rtol=1e-6)
    bad = tmp_path / "other.npz"
    np.savez(bad, x=np.zeros(3))
    code, _, err = run_info(capsys, bad)
    assert code == 2 and "expected a rig or example shapes (.npz), got neither" in err and err.count("\n") == 1


def test_a_reader_that_closes_the_pipe_early_is_not_an_error(samples):
    """`mimika info take | head -1`: the closed pipe ends the command quietly (no 'Broken pipe'
    error line), as for any unix tool."""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "mimika", "info", str(samples / "animface" / "Jaw.c3d")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # before the command has written anything (it takes a second to start)
    err = p.stderr.read().decode()
    assert p.wait() == 141 and err == ""  # 128 + SIGPIPE, as the shell reports a unix tool's closed pipe


def test_a_broken_pipe_that_is_not_stdout_is_an_error(tmp_path):
    """Only a closed stdout ends quietly; a broken pipe elsewhere (a child program's) is one line, exit 2."""
    import subprocess
    import sys

    code = ("import sys, mimika.cli.info as info, mimika.cli as cli\n"
            "def run(args):\n    raise BrokenPipeError(32, 'Broken pipe')\n"
            "info.run = run\nsys.exit(cli.main(['info', 'x.c3d']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr == "mimika info: error: Broken pipe (a pipe to another program closed)\n"


def test_info_lists_the_label_swaps_clean_would_mend(tmp_path, animface_dir, capsys):
    take = read_take(animface_dir / "Nose.c3d")
    code, table, _ = run_info(capsys, animface_dir / "Nose.c3d")
    assert code == 0 and "label swaps      none found" in table
    pos = np.array(take.positions)
    a, b = take.index("Chin_L1"), take.index("Chin_R1")
    pos[100:160, [a, b]] = pos[100:160, [b, a]]
    path = write_take(take.replace(positions=pos), tmp_path / "swapped.c3d")
    code, out, _ = run_info(capsys, path, "--json")
    assert code == 0 and json.loads(out)["label_swaps"] == [{"labels": ["Chin_R1", "Chin_L1"], "start": 101, "length": 60}]
    code, table, _ = run_info(capsys, path)
    assert "label swaps      1 (Chin_R1 <-> Chin_L1 frames 101-160); mimika clean --fix-swaps mends them" in table


def test_info_lists_the_spikes_clean_would_remove(tmp_path, animface_dir, capsys):
    take = read_take(animface_dir / "Nose.c3d")
    code, table, _ = run_info(capsys, animface_dir / "Nose.c3d")
    assert code == 0 and "spikes           none found" in table
    pos = np.array(take.positions)
    pos[300, take.index("Chin")] += [0.0, 0.0, 15.0]
    path = write_take(take.replace(positions=pos), tmp_path / "spiky.c3d")
    code, out, _ = run_info(capsys, path, "--json")
    (s,) = json.loads(out)["spikes"]
    assert (s["label"], s["start"], s["length"]) == ("Chin", 301, 1) and abs(s["distance"] - 15.0) < 0.5
    code, table, _ = run_info(capsys, path)
    assert "spikes           1 (Chin frames 301-301 (15.0 mm)); mimika clean --despike removes them" in table


@pytest.mark.parametrize("provenance", [
    {"parameters": [1]},  # not a table
    {"parameters": {"neck": "auto"}},  # a band that is not two numbers
    {"training": "yes"},  # not a table
    {"training": {"shapes": 6}},  # a table without the numbers
    {"training": {"shapes": 6, "ridge": 0.1, "rms_before_mm": "x", "rms_after_mm": 1.0}},
    {"counts": [1]},  # not a table (the neck line reads its neck_head_parts)
    {"counts": {"neck_head_parts": "two"}},
])
def test_info_on_a_rig_whose_provenance_was_edited(tmp_path, capsys, provenance):
    """The provenance of a rig file is text for people: one edited or damaged by hand is printed
    as it reads, never a traceback (the rig's arrays, which Eq. 8 uses, are checked on load)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))
    from _rigdata import ict_face, ict_markers

    mesh, _, _ = ict_face()
    markers, _, layout = ict_markers()
    rig = add_neck(build_rig(mesh, markers, layout), "auto")
    prov = {**rig.provenance.copy(), **provenance}
    path = dataclasses.replace(rig, provenance=prov).save(tmp_path / "edited.rig.npz")
    code, table, err = run_info(capsys, path)
    assert code == 0 and err == "" and "neck blend" in table
    assert ("training          trained, but its record is not readable" in table) == ("training" in provenance)
    code, out, err = run_info(capsys, path, "--json")
    assert code == 0 and err == "" and json.loads(out)["kind"] == "rig"
