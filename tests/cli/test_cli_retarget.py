"""``mimika retarget``: a real take onto the real scan, outputs valid, bad input exit 2."""

from __future__ import annotations

import json
import re
import resource
import signal
import subprocess
import sys

import numpy as np
import pytest

from mimika.cli import main
from mimika.engine import Rig, apply_transforms, fill_gaps, stabilize, stabilize_report
from mimika.engine.records import Take
from mimika.engine.retarget import retarget
from mimika.errors import LayoutError, RetargetError
from mimika.io import load_fiducial_template, read_fiducials, read_layout, read_mesh, read_take, write_take


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, samples):
    out = tmp_path_factory.mktemp("retarget") / "out"
    args = [
        "retarget", str(samples / "animface" / "Nose.c3d"),
        "--layout", str(samples / "animface" / "animface41.layout.toml"),
        "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"),
        "--gain", "mouth=1.1", "-o", str(out),
    ]
    assert main(args) == 0
    return out


def test_outputs_are_valid(run_dir, samples, capsys):
    src = read_take(samples / "animface" / "Nose.c3d")
    a = read_take(run_dir / "Nose.c3d")
    b = read_take(run_dir / "Nose.csv")
    assert a.n_frames == src.n_frames and a.rate == src.rate and len(a.labels) == 41
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-3)
    head = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    rig = Rig.load(run_dir / "rig.npz", vertices=head.vertices, faces=head.faces, labels=a.labels)
    T = np.load(run_dir / "head_transforms.npy", allow_pickle=False)
    assert T.shape == (src.n_frames, 4, 4)
    np.testing.assert_allclose(T[:, :3, :3] @ T[:, :3, :3].transpose(0, 2, 1), np.broadcast_to(np.eye(3), (src.n_frames, 3, 3)), atol=1e-9)
    # the written take is the head-space markers moved by the head transforms
    summary = json.loads((run_dir / "retarget.json").read_text())
    assert summary["markers"] == 41 and summary["gains"] == {"mouth": 1.1}
    assert set(summary["outputs"]) >= {"c3d", "csv", "rig", "head_transforms", "fiducials"}
    # neutral frame markers lie on the target surface (rig rest markers = placed markers)
    head_space = np.einsum("ij,mj->mi", np.linalg.inv(T[0])[:3, :3], a.positions[0]) + np.linalg.inv(T[0])[:3, 3]
    np.testing.assert_allclose(head_space, rig.rest_markers[[rig.index(lab) for lab in a.labels]], atol=1e-3)
    # every frame: the engine's retarget of the gap-filled take, with its head motion applied
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    res = retarget(fill_gaps(src, layout, max_gap=0.25), layout, head, template=load_fiducial_template(),
                   gains={"mouth": 1.1}, build=False)
    assert res.take.labels == a.labels
    np.testing.assert_allclose(T, res.head_transforms, atol=1e-9)
    np.testing.assert_allclose(a.positions, res.world_positions(), atol=1e-3)  # C3D stores float32
    # the head moves in this take, so world and head space differ (up to 6.7 mm measured)
    assert np.nanmax(np.linalg.norm(a.positions - res.take.positions, axis=-1)) > 3.0


def test_bad_input_is_one_line_and_exit_2(tmp_path, samples, capsys):
    base = ["retarget", str(samples / "animface" / "Nose.c3d"), "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")]
    lay = str(samples / "animface" / "animface41.layout.toml")
    assert main(base + ["--layout", str(tmp_path / "missing.toml"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing.toml" in err and "Traceback" not in err
    assert main(base + ["--layout", lay, "--neutral-frame", "99999", "-o", str(tmp_path / "o")]) == 2
    assert "--neutral-frame must be a frame of the take (1..962)" in capsys.readouterr().err
    assert main(base + ["--layout", lay, "--gain", "nope=2", "-o", str(tmp_path / "o")]) == 2
    assert "layout has groups" in capsys.readouterr().err
    assert main(base + ["--layout", lay, "--gain", "mouth=1e30", "-o", str(tmp_path / "o")]) == 2  # a take 1e31 mm across
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "gain for group 'mouth' must be at most 100 (a factor on the group's motion), got 1e+30" in err
    assert not (tmp_path / "o").exists()
    with pytest.raises(SystemExit) as exc:
        main(base + ["--layout", lay, "--gain", "mouth", "-o", str(tmp_path / "o")])
    assert exc.value.code == 2


def test_a_target_that_is_not_a_face_is_refused(tmp_path, samples, capsys):
    """A sphere: the fiducial detector still returns points, but the warp through them folds
    space at some markers; refused, nothing written (it used to write a 42-vertex rig)."""
    import trimesh

    sphere = tmp_path / "sphere.obj"
    trimesh.creation.icosphere(subdivisions=4, radius=100.0).export(sphere)
    out = tmp_path / "o"
    rc = main(["retarget", str(samples / "animface" / "Jaw.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
               "--target", str(sphere), "--units", "mm", "-o", str(out)])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]  # after the detector's sanity warnings
    assert "the fiducial warp must keep space oriented at every marker, got it folded" in err and "is the target a face" in err
    assert not out.exists()


def test_a_take_lacking_layout_markers_is_warned_about(tmp_path, samples):
    take = read_take(samples / "animface" / "Nose.c3d")
    renamed = take.replace(labels=tuple(("X_" + lab if lab.startswith("Chin") else lab) for lab in take.labels))
    head = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    with pytest.warns(Warning, match=r"the take lacks 5 of the layout's 41 markers, which the target rig will not have: "
                                     r"Chin, .* \(the take has labels the layout does not know: X_Chin"):
        res = retarget(fill_gaps(renamed, layout, max_gap=0.25), layout, head, template=load_fiducial_template())
    assert len(res.rig.labels) == 36 and "Chin" not in res.rig.labels
    with pytest.raises(LayoutError, match=r"the take lacks layout markers \['Chin', .*\]$"):
        retarget(renamed, layout, head, template=load_fiducial_template(), strict=True)


def test_take_markers_the_layout_does_not_name_are_said(tmp_path, samples):
    """A layout without one of the take's markers: it was left out of the rig with no word (only
    'retargeted 40 markers'); now a warning names it (the new-user trial's note)."""
    take = read_take(samples / "animface" / "Nose.c3d")
    take = take.replace(positions=take.positions[:20], residuals=take.residuals[:20])
    head = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    short = tmp_path / "short.layout.toml"
    short.write_text("\n".join(ln for ln in (samples / "animface" / "animface41.layout.toml").read_text().splitlines()
                               if not ln.startswith("Mouth_DownL ")) + "\n")
    smaller = read_layout(short)
    assert len(smaller.labels) == len(layout.labels) - 1
    with pytest.warns(Warning, match=r"^the take's markers that the layout does not name are left out of the rig and "
                                     r"the retargeted take: Mouth_DownL \(add them to the layout to keep them\)$"):
        res = retarget(fill_gaps(take, smaller, max_gap=0.25), smaller, head, template=load_fiducial_template())
    assert "Mouth_DownL" not in res.rig.labels and len(res.rig.labels) == 40


def test_strict_refuses_a_take_lacking_layout_markers(tmp_path, samples, capsys):
    """Without --strict the rig is built without the marker (said in the summary and retarget.json);
    with it, one line naming the label and its case twin, exit 2, nothing written."""
    take = read_take(samples / "animface" / "Nose.c3d")
    relabelled = tmp_path / "Relabelled.csv"
    write_take(take.replace(labels=tuple("CHIN" if lab == "Chin" else lab for lab in take.labels),
                            positions=take.positions[:30], residuals=take.residuals[:30]), relabelled)
    args = ["retarget", str(relabelled), "--layout", str(samples / "animface" / "animface41.layout.toml"),
            "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"),
            "--target-fiducials", str(samples / "lee-perry-smith-head" / "landmarks.json")]
    strict = tmp_path / "strict"
    assert main(args + ["--strict", "-o", str(strict)]) == 2
    err = capsys.readouterr().err
    assert err == ("mimika retarget: error: --strict: the take lacks layout markers ['Chin']; the take has 'CHIN' for 'Chin' "
                   "(labels must match exactly, case too)\n"), err
    assert not strict.exists()
    loose = tmp_path / "loose"
    assert main(args + ["-o", str(loose)]) == 0
    cap = capsys.readouterr()
    assert cap.err.startswith("mimika retarget: warning: the take lacks 1 of the layout's 41 markers") and cap.err.count("\n") == 1
    assert "retargeted 40 markers x 30 frames (neutral frame 1); the layout's Chin not in the take, so not in the rig" in cap.out
    summary = json.loads((loose / "retarget.json").read_text())
    assert summary["absent_markers"] == ["Chin"] and summary["markers"] == 40
    assert "Chin" not in Rig.load(loose / "rig.npz").labels


def test_help():
    with pytest.raises(SystemExit) as exc:
        main(["retarget", "--help"])
    assert exc.value.code == 0


def test_export_usd_of_a_retarget_run_is_exact(run_dir, tmp_path):
    """export-usd --head-transforms: UsdSkel's own skinning = Eq. 8 in head space + head motion."""
    from mimika.engine import apply_transforms, deform
    from mimika.io.usd import skinned_points, validate_usd

    out = tmp_path / "nose.usdc"
    args = ["export-usd", str(run_dir / "Nose.c3d"), "--rig", str(run_dir / "rig.npz"),
            "--head-transforms", str(run_dir / "head_transforms.npy"), "--frames", "1:301x100", "-o", str(out), "--quiet"]
    assert main(args) == 0
    assert validate_usd(out) == []
    take = read_take(run_dir / "Nose.c3d")
    rig = Rig.load(run_dir / "rig.npz")
    T = np.load(run_dir / "head_transforms.npy", allow_pickle=False)
    rows = np.array([0, 100, 200, 300])
    pos = take.positions[rows][:, rig.order_of(take.labels)]
    head = apply_transforms(pos, np.linalg.inv(T[rows]))
    want = apply_transforms(deform(rig, head), T[rows])
    _, got = skinned_points(out)
    np.testing.assert_allclose(got, want, atol=1e-3)


def test_markers_missing_after_gap_filling_take_their_neighbours_displacement(run_dir, tmp_path, capsys):
    """METHOD §10: never a zero displacement, never a refused export; an empty frame is exit 2."""
    from mimika.engine import apply_transforms, deform
    from mimika.engine.missing import fill_missing_displacements
    from mimika.io import write_take
    from mimika.io.usd import skinned_points

    take = read_take(run_dir / "Nose.c3d")
    pos = take.positions.copy()
    j = take.labels.index("Mouth_Down")
    pos[:200, j] = np.nan  # a long gap: 3.3 s, far beyond any max_gap
    holed = tmp_path / "holed.c3d"
    write_take(take.replace(positions=pos, residuals=None, source=None), holed)
    out = tmp_path / "holed.usdc"
    args = ["export-usd", str(holed), "--rig", str(run_dir / "rig.npz"),
            "--head-transforms", str(run_dir / "head_transforms.npy"), "--frames", "1:101x50", "-o", str(out)]
    assert main(args) == 0
    # on stderr, as render says it; counted over the frames written (the take has 200)
    assert "mimika export-usd: note: 3 missing marker samples in 3 of the 3 frames written" in capsys.readouterr().err
    rig = Rig.load(run_dir / "rig.npz")
    T = np.load(run_dir / "head_transforms.npy", allow_pickle=False)
    rows = np.array([0, 50, 100])
    head = apply_transforms(pos[rows][:, rig.order_of(take.labels)], np.linalg.inv(T[rows]))
    filled, rep = fill_missing_displacements(rig, head)
    assert rep.n_filled == 3 and np.isfinite(filled).all()
    k = rig.index("Mouth_Down")
    assert not np.allclose(filled[:, k], rig.rest_markers[k])  # not a zero displacement
    _, got = skinned_points(out)
    np.testing.assert_allclose(got, apply_transforms(deform(rig, filled), T[rows]), atol=1e-3)
    pos[10] = np.nan  # a frame with no visible marker at all
    write_take(take.replace(positions=pos, residuals=None, source=None), holed)
    args[args.index("--frames") + 1] = "1:21x10"
    assert main(args[:-1] + [str(tmp_path / "empty.usdc")]) == 2
    assert "file frame 11 has no visible marker" in capsys.readouterr().err


def test_train_shapes_fits_the_target_rig(run_dir, samples, tmp_path, capsys, example_deltas):
    """--train-shapes: the target rig is fitted to example shapes of the target scan."""
    base = Rig.load(run_dir / "rig.npz")
    v = base.vertices
    deltas = example_deltas(base, 8, seed=11)
    np.savez(tmp_path / "facs.npz", neutral=v, deltas=deltas)
    out = tmp_path / "out"
    args = ["retarget", str(samples / "animface" / "Nose.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
            "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"), "--gain", "mouth=1.1", "-o", str(out),
            "--train-shapes", str(tmp_path / "facs.npz"), "--train-ridge", "0.2"]
    capsys.readouterr()
    assert main(args) == 0
    assert "target rig trained on 8 example shapes (ridge 0.2)" in capsys.readouterr().out
    rig = Rig.load(out / "rig.npz")
    t = rig.provenance["training"]
    assert t["shapes"] == 8 and t["rms_after_mm"] < t["rms_before_mm"]
    np.testing.assert_array_equal(rig.owner, base.owner)
    assert np.abs(rig.weights - base.weights)[rig.expressive].max() > 1e-3
    np.savez(tmp_path / "short.npz", neutral=v[:-1], deltas=deltas[:, :-1])
    assert main(args[:-4] + ["--train-shapes", str(tmp_path / "short.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"the rig mesh's {len(v)} vertices" in err[0]


def test_a_head_with_separate_shells_needs_preprocess_and_says_so(tmp_path, samples, capsys):
    """The ICT head's eyes are separate pieces: without --preprocess the rig's marker edges cross
    them (named by label, with the fix); with it the retarget succeeds, and render / export-usd
    read the mesh the same way with --preprocess (and say so when it is missing)."""
    from mimika.io.usd import validate_usd

    base = ["retarget", str(samples / "animface" / "Nose.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
            "--target", str(samples / "ict-facekit" / "obj" / "generic_neutral_mesh.obj")]
    assert main(base + ["-o", str(tmp_path / "raw")]) == 2
    err = capsys.readouterr().err
    assert re.search(r"markers '\w+' and '\w+' \(mesh vertices \d+ and \d+\) are joined by a marker edge but lie on different "
                     r"connected pieces", err) and "--preprocess" in err
    assert not (tmp_path / "raw").exists()
    out = tmp_path / "pre"
    assert main(base + ["-o", str(out), "--preprocess"]) == 0
    rig = Rig.load(out / "rig.npz")
    pre = read_mesh(samples / "ict-facekit" / "obj" / "generic_neutral_mesh.obj", preprocess=True)
    np.testing.assert_array_equal(rig.vertices, pre.vertices)
    assert rig.provenance["counts"]["expressive"] > 3000
    mesh = str(samples / "ict-facekit" / "obj" / "generic_neutral_mesh.obj")
    capsys.readouterr()
    render = ["render", str(out / "Nose.c3d"), "--rig", str(out / "rig.npz"), "--mesh", mesh, "--frames", "1", "--size", "64x64",
              "-o", str(tmp_path / "f.####.png"), "--quiet"]
    assert main(render) == 2 and "--preprocess, --units or --scale as the rig was built with" in capsys.readouterr().err
    assert main(render + ["--preprocess"]) == 0 and (tmp_path / "f.0001.png").is_file()
    usd = ["export-usd", str(out / "Nose.c3d"), "--rig", str(out / "rig.npz"), "--head-transforms", str(out / "head_transforms.npy"),
           "--mesh", mesh, "--frames", "1:3", "-o", str(tmp_path / "n.usda"), "--quiet"]
    assert main(usd) == 2 and "--preprocess, --units or --scale as the rig was built with" in capsys.readouterr().err
    assert main(usd + ["--preprocess"]) == 0 and validate_usd(tmp_path / "n.usda") == []
    assert main(base + ["-o", str(tmp_path / "t"), "--preprocess", "--train-shapes", str(tmp_path / "n.usda")]) == 2
    assert "--preprocess renumbers the scan's vertices" in capsys.readouterr().err


def test_render_and_export_read_the_mesh_with_the_rigs_units(tmp_path, samples, capsys):
    """A rig built from a mesh read with --units cm --preprocess: render and export-usd must read
    --mesh the same way (preprocessing depends on the scale), and say so when they do not."""
    import shutil

    src = samples / "ict-facekit" / "obj"
    for f in src.glob("generic_neutral_mesh.*"):  # without the sidecar, which gives the units
        if not f.name.endswith(".mimika.toml"):
            shutil.copy(f, tmp_path / f.name)
    obj = tmp_path / "generic_neutral_mesh.obj"
    out = tmp_path / "rt"
    assert main(["retarget", str(samples / "animface" / "Nose.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                 "--target", str(obj), "--units", "cm", "--preprocess", "-o", str(out)]) == 0
    usd = ["export-usd", str(out / "Nose.c3d"), "--rig", str(out / "rig.npz"), "--head-transforms", str(out / "head_transforms.npy"),
           "--mesh", str(obj), "--preprocess", "--frames", "1:2", "-o", str(tmp_path / "n.usda"), "--quiet"]
    capsys.readouterr()
    assert main(usd) == 2 and "--units or --scale as the rig was built with" in capsys.readouterr().err
    assert main(usd + ["--units", "cm"]) == 0
    render = ["render", str(out / "Nose.c3d"), "--rig", str(out / "rig.npz"), "--mesh", str(obj), "--preprocess", "--units", "cm",
              "--frames", "1", "--size", "32x32", "-o", str(tmp_path / "f.####.png"), "--quiet"]
    assert main(render) == 0 and (tmp_path / "f.0001.png").is_file()
    assert main(["render", str(out / "Nose.c3d"), "--rig", str(out / "rig.npz"), "--units", "cm", "--frames", "1",
                 "-o", str(tmp_path / "g.####.png")]) == 2
    assert "apply to --mesh; give --mesh" in capsys.readouterr().err


def test_rig_and_retarget_refuse_a_mesh_in_the_wrong_units(tmp_path, samples, capsys):
    head = str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    lay = str(samples / "animface" / "animface41.layout.toml")
    assert main(["retarget", str(samples / "animface" / "Nose.c3d"), "--layout", lay, "--target", head, "--units", "mm",
                 "-o", str(tmp_path / "o")]) == 2
    assert "expected a target scan of a face or head, 60-1500 mm across, got 8.55 mm" in capsys.readouterr().err
    csv = tmp_path / "m.csv"
    csv.write_text("Chin,0,0,0\nNoseTip,1,0,0\nForeHead_M,0,1,0\n")
    assert main(["rig", head, "--scale", "1000", "--layout", lay, "--markers", str(csv), "-o", str(tmp_path / "r.npz")]) == 2
    assert "expected a mesh of a face or head, 60-1500 mm across, got 8.55e+03 mm" in capsys.readouterr().err
    assert not (tmp_path / "o").exists() and not (tmp_path / "r.npz").exists()


def test_render_with_a_retarget_runs_head_transforms_draws_its_exact_head_motion(run_dir, tmp_path):
    """render --head-transforms: the capture-space take goes into head space by T^-1 and is drawn
    with T, exactly as export-usd carries it (a re-stabilisation would be up to 1.6 mm off)."""
    from mimika.engine import apply_transforms
    from mimika.render import Renderer, read_png

    take = read_take(run_dir / "Nose.c3d")
    rig = Rig.load(run_dir / "rig.npz")
    T = np.load(run_dir / "head_transforms.npy", allow_pickle=False)
    pat = tmp_path / "f.####.png"
    assert main(["render", str(run_dir / "Nose.c3d"), "--rig", str(run_dir / "rig.npz"), "--head-transforms",
                 str(run_dir / "head_transforms.npy"), "--frames", "1:201x100", "--size", "96x64", "-o", str(pat), "--quiet"]) == 0
    with Renderer(rig, width=96, height=64) as r:
        for row in (0, 100, 200):
            head = apply_transforms(take.positions[row][rig.order_of(take.labels)], np.linalg.inv(T[row]))
            np.testing.assert_array_equal(read_png(tmp_path / f"f.{row + 1:04d}.png"), r.render(head, head_transform=T[row]))
    bad = ["render", str(run_dir / "Nose.c3d"), "--rig", str(run_dir / "rig.npz"), "--head-transforms", str(run_dir / "rig.npz"),
           "--frames", "1", "-o", str(tmp_path / "g.####.png")]
    assert main(bad) == 2 and not list(tmp_path.glob("g.*"))


def test_a_take_numbered_from_0_gets_csv_only(tmp_path, samples, capsys):
    # Motive numbers frames from 0, which a C3D header cannot hold: the run writes the CSV
    src = read_take(samples / "animface" / "Nose.c3d")
    zero = tmp_path / "zero.csv"
    write_take(src.replace(positions=src.positions[:40], residuals=None, first_frame=0), zero)
    out = tmp_path / "out"
    args = ["retarget", str(zero), "--layout", str(samples / "animface" / "animface41.layout.toml"),
            "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"), "-o", str(out)]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert f"not writing {out / 'zero.c3d'}: C3D frame numbers must lie in 1..65535, got 0..39" in err
    assert not (out / "zero.c3d").exists()
    assert read_take(out / "zero.csv").first_frame == 0
    assert "c3d" not in json.loads((out / "retarget.json").read_text())["outputs"]


def test_an_earlier_runs_c3d_is_removed_when_this_run_writes_only_csv(tmp_path, samples, capsys):
    src = read_take(samples / "animface" / "Nose.c3d")
    zero = tmp_path / "zero.csv"
    write_take(src.replace(positions=src.positions[:30], residuals=None, first_frame=0), zero)
    out = tmp_path / "out"
    out.mkdir()
    (out / "zero.c3d").write_bytes(b"an earlier run's take")
    args = ["retarget", str(zero), "--layout", str(samples / "animface" / "animface41.layout.toml"),
            "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"), "-o", str(out)]
    assert main(args) == 0
    assert "removed the one an earlier run wrote" in capsys.readouterr().err
    assert not (out / "zero.c3d").exists() and (out / "zero.csv").is_file()


def test_the_retargeted_c3d_keeps_the_source_analog_channels_and_events(tmp_path, samples, capsys):
    """An audio or sync channel and the take's events stay with the retargeted markers."""
    import ezc3d

    src = tmp_path / "Nose_av.c3d"
    take = read_take(samples / "animface" / "Nose.c3d")
    c = ezc3d.c3d(str(samples / "animface" / "Nose.c3d"))
    c["parameters"]["ANALOG"]["RATE"]["value"] = [take.rate * 2]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ["audio"]
    audio = np.sin(np.arange(take.n_frames * 2) / 7.0)[None]
    c["data"]["analogs"] = audio[None]
    c.add_parameter("EVENT", "USED", [1])
    c.add_parameter("EVENT", "LABELS", ["Sneer"])
    c.add_parameter("EVENT", "TIMES", np.array([[0.0], [2.5]]))
    c.write(str(src))
    out = tmp_path / "out"
    assert main(["retarget", str(src), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                 "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"), "-o", str(out)]) == 0
    assert "carried over from the source C3D: 1 analog channel at 120 Hz, 1 event" in capsys.readouterr().out
    from mimika.io.c3d import read_c3d_extras

    got = read_c3d_extras(out / "Nose_av.c3d")
    np.testing.assert_allclose(got.analogs, audio, atol=1e-6)
    assert got.analog_labels == ("audio",) and got.events["LABELS"] == ["Sneer"]


def test_quiet_writes_the_same_outputs_and_prints_nothing(run_dir, samples, tmp_path, capsys):
    out = tmp_path / "q"
    assert main(["retarget", str(samples / "animface" / "Nose.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                 "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"), "--gain", "mouth=1.1",
                 "-o", str(out), "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    for name in ("Nose.c3d", "Nose.csv", "head_transforms.npy"):
        assert (out / name).read_bytes() == (run_dir / name).read_bytes()


def test_a_neutral_frame_with_gap_filled_markers_is_warned_about_and_recorded(samples, tmp_path, capsys):
    """A gap over frames 1-5 of one marker moved the neutral pose 0.8 mm and changed the rig
    (3 mm at the open jaw) without a word; retarget now says so and prints its gap filling."""
    t = read_take(samples / "animface" / "Nose.c3d")
    pos = t.positions.copy()
    pos[:5, t.labels.index("Leye_Up")] = np.nan
    gappy = write_take(t.replace(positions=pos, residuals=None), tmp_path / "gappy.c3d")
    out = tmp_path / "rt"
    assert main(["retarget", str(gappy), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                 "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"), "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert "warning: the neutral frame 1 has gap-filled markers ['Leye_Up']" in cap.err
    assert "gaps: filled 1 gaps (5 samples" in cap.out
    assert json.loads((out / "retarget.json").read_text())["gaps"] == {"filled": 1, "filled_samples": 5,
                                                                       "neutral_frame_filled": ["Leye_Up"]}


def test_a_take_with_label_swaps_is_warned_about_not_mended(samples, tmp_path, capsys):
    t = read_take(samples / "animface" / "Nose.c3d")
    pos = t.positions.copy()
    a, b = t.index("Mouth_Lend"), t.index("Mouth_Rend")
    pos[200:260, [a, b]] = pos[200:260, [b, a]]
    swapped = write_take(t.replace(positions=pos), tmp_path / "swapped.c3d")
    out = tmp_path / "rt"
    assert main(["retarget", str(swapped), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                 "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"), "-o", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert ("mimika retarget: warning: the take has label swaps: 1 (Mouth_Lend <-> Mouth_Rend frames 201-260); the skin "
            "follows the wrong markers there (mend them first with mimika clean --fix-swaps)") in err
    np.testing.assert_array_equal(read_take(out / "swapped.c3d").missing, t.missing)  # retargeted, swaps and all


def test_a_folder_holding_another_takes_retarget_is_refused_before_the_work(run_dir, samples, tmp_path, capsys):
    """Retargeting Jaw into the folder of Nose's retarget would replace rig.npz and
    head_transforms.npy under Nose.c3d, which export-usd would then pair with the wrong rig."""
    from mimika.cli.retarget import check_no_other_take

    out = tmp_path / "out"
    out.mkdir()
    (out / "retarget.json").write_text((run_dir / "retarget.json").read_text())  # Nose's summary
    before = sorted(p.name for p in out.iterdir())
    args = ["retarget", str(samples / "animface" / "Jaw.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
            "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"), "-o", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "holds the retarget of Nose.c3d" in err and f"-o {out / 'Jaw'}" in err and err.count("\n") == 1
    assert sorted(p.name for p in out.iterdir()) == before
    # a rerun of the same take (from anywhere), a folder of no summary or a damaged one: fine
    check_no_other_take(out, "elsewhere/Nose.c3d")
    check_no_other_take(tmp_path / "empty", "Jaw.c3d")
    (out / "retarget.json").write_text("{not json")
    check_no_other_take(out, "Jaw.c3d")


def test_retarget_takes_mimika_rigs_build_options(samples, tmp_path, capsys):
    """--weights linear (a target rig with no negative weight, for DCCs that clamp them) and the
    regularisers, checked before any work, as mimika rig checks them."""
    base = ["retarget", str(samples / "animface" / "Nose.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
            "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")]
    assert main(base + ["-o", str(tmp_path / "lin"), "--weights", "linear", "--smooth", "2", "--quiet"]) == 0
    rig = Rig.load(tmp_path / "lin" / "rig.npz")
    assert rig.provenance["parameters"]["weights"] == "linear" and rig.provenance["parameters"]["smooth_iterations"] == 2
    assert rig.provenance["counts"]["negative_weights"] == 0 and rig.weights.min() >= -1e-6
    for flag, value, said in (("--lam-fit", "0", "--lam-fit must be a number > 0"),
                              ("--lam-affine", "1e13", "--lam-affine must be a number > 0 and at most 1e+12"),
                              ("--falloff", "-2", "--falloff must be a finite distance >= 0 mm"),
                              ("--smooth", "5000", "--smooth must be an integer in 0..1000")):
        assert main(base + ["-o", str(tmp_path / "bad"), flag, value]) == 2
        err = capsys.readouterr().err
        assert said in err and err.count("\n") == 1
        assert not (tmp_path / "bad").exists()


def _first(take, n):
    return take.clip(last=take.first_frame + n - 1)


def test_a_neutral_take_gives_every_take_one_rig_and_one_head_space(samples):
    """retarget(neutral_take=N): the rig is built from N's neutral frame, so two takes get the same
    rig, bit for bit, and their head space is N's (its rigid markers there): stabilising against
    that reference is stabilising against N's frame. With the take itself as N, the result is the
    default's (to rounding)."""
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    head = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    fid = read_fiducials(samples / "lee-perry-smith-head" / "landmarks.json", head)
    takes = {n: _first(fill_gaps(read_take(samples / "animface" / f"{n}.c3d"), layout), 60) for n in ("Jaw", "Nose", "Cheeks")}
    rom = takes["Nose"]
    jaw = retarget(takes["Jaw"], layout, head, target_fiducials=fid, neutral_take=rom, neutral_frame=10)
    cheeks = retarget(takes["Cheeks"], layout, head, target_fiducials=fid, neutral_take=rom, neutral_frame=10)
    for k in ("rest_markers", "triangles", "influences", "weights", "static", "band"):
        np.testing.assert_array_equal(getattr(jaw.rig, k), getattr(cheeks.rig, k), err_msg=k)
    own = retarget(takes["Jaw"], layout, head, target_fiducials=fid)
    assert np.abs(own.rig.rest_markers - jaw.rig.rest_markers).max() > 0.5  # Jaw's own first frame is another pose
    # head space: the take's frames carried by the transforms fitted to N's rigid markers at row 10
    ref = rom.select(layout.rigid)[10]
    direct, T, rep = stabilize_report(takes["Jaw"], layout, reference=ref)
    np.testing.assert_allclose(jaw.source.positions, direct.select(jaw.source.labels), atol=1e-9)
    np.testing.assert_array_equal(jaw.stabilization.residual, rep.residual)  # the result carries its stabilisation
    np.testing.assert_array_equal(own.stabilization.residual, stabilize_report(takes["Jaw"], layout)[2].residual)
    both = Take(rom.labels, np.concatenate([rom.positions[10:11], takes["Jaw"].select(rom.labels)]), rom.rate)
    _, T_cat = stabilize(both, layout, neutral_frame=0)  # the same as N's frame prepended as the neutral
    np.testing.assert_allclose(T, T_cat[1:], atol=1e-9)
    np.testing.assert_allclose(jaw.placement.points, cheeks.placement.points, atol=0)
    assert jaw.report["neutral_frame"] == rom.first_frame + 10 and jaw.report["neutral_take"] == rom.source
    same = retarget(rom, layout, head, target_fiducials=fid, neutral_take=rom, neutral_frame=10)
    default = retarget(rom, layout, head, target_fiducials=fid, neutral_frame=10)
    np.testing.assert_allclose(same.take.positions, default.take.positions, atol=1e-6)
    np.testing.assert_allclose(same.head_transforms, default.head_transforms, atol=1e-9)


def test_a_neutral_take_that_cannot_serve_is_refused(samples):
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    head = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    fid = read_fiducials(samples / "lee-perry-smith-head" / "landmarks.json", head)
    jaw = _first(fill_gaps(read_take(samples / "animface" / "Jaw.c3d"), layout), 30)
    rom = _first(fill_gaps(read_take(samples / "animface" / "Nose.c3d"), layout), 30)
    lacking = rom.replace(labels=tuple("CHIN" if lab == "Chin" else lab for lab in rom.labels))
    with pytest.raises(RetargetError, match=r"the neutral take must have every layout marker the take has, got it "
                                             r"without Chin; the neutral take has 'CHIN' for 'Chin'"):
        retarget(jaw, layout, head, target_fiducials=fid, neutral_take=lacking)
    pos = rom.positions.copy()
    pos[3, rom.index("Chin")] = np.nan
    with pytest.raises(RetargetError, match=r"the neutral frame must have every marker; missing \['Chin'\] .* of the neutral take"):
        retarget(jaw, layout, head, target_fiducials=fid, neutral_take=rom.replace(positions=pos), neutral_frame=3)
    with pytest.raises(RetargetError, match=r"neutral frame index must be in \[0, 30\), got 30 \(a row of the neutral take\)"):
        retarget(jaw, layout, head, target_fiducials=fid, neutral_take=rom, neutral_frame=30)
    with pytest.raises(RetargetError, match="neutral_take must be a Take"):
        retarget(jaw, layout, head, target_fiducials=fid, neutral_take=rom.positions)


def test_cli_neutral_take_shares_the_rig_between_takes(tmp_path, samples, capsys):
    """--neutral-take: two takes' rig.npz files are the same bytes; the summary says whose neutral."""
    a = samples / "animface"
    src = {n: _first(read_take(a / f"{n}.c3d"), 40) for n in ("Jaw", "Cheeks")}
    common = ["--layout", str(a / "animface41.layout.toml"), "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"),
              "--target-fiducials", str(samples / "lee-perry-smith-head" / "landmarks.json"),
              "--neutral-take", str(a / "Nose.c3d"), "--neutral-frame", "11", "--quiet"]
    for n, t in src.items():
        write_take(t, tmp_path / f"{n}.c3d")
        assert main(["retarget", str(tmp_path / f"{n}.c3d"), *common, "-o", str(tmp_path / n)]) == 0
    assert (tmp_path / "Jaw" / "rig.npz").read_bytes() == (tmp_path / "Cheeks" / "rig.npz").read_bytes()
    summary = json.loads((tmp_path / "Jaw" / "retarget.json").read_text())
    assert summary["neutral_frame"] == 11 and summary["inputs"]["neutral_take"] == str(a / "Nose.c3d")
    assert main(["retarget", str(tmp_path / "Jaw.c3d"), *common[:-3], "--neutral-frame", "5000", "-o", str(tmp_path / "x")]) == 2
    assert "--neutral-frame must be a frame of the neutral take (1..962), got 5000" in capsys.readouterr().err


def test_a_retarget_that_fails_while_writing_leaves_the_folder_as_it_was(tmp_path, samples):
    """The outputs are renamed into place only once every one is written. A rerun with another
    gain whose rig.npz cannot be written (a real EFBIG: the process may write no file over 100 kB,
    RLIMIT_FSIZE; the rig is 300 kB, the take files under 50 kB) exits 2 and leaves the earlier
    run's files, byte for byte: its take files are not replaced by this run's beside the old rig."""
    a = samples / "animface"
    take = write_take(_first(read_take(a / "Nose.c3d"), 40), tmp_path / "Nose.c3d")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mimika", "retarget", str(take), "--layout", str(a / "animface41.layout.toml"),
           "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"),
           "--target-fiducials", str(samples / "lee-perry-smith-head" / "landmarks.json"), "-o", str(out), "--quiet"]
    assert subprocess.run(cmd, capture_output=True, timeout=300).returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert (out / "rig.npz").stat().st_size > 100_000 > (out / "Nose.csv").stat().st_size

    def limited():  # in the child: no file over 100 kB, and EFBIG instead of SIGXFSZ
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))

    proc = subprocess.run(cmd + ["--gain", "mouth=1.3"], capture_output=True, text=True, timeout=300, preexec_fn=limited)
    assert proc.returncode == 2 and proc.stderr.startswith("mimika retarget: error: File too large"), proc.stderr
    assert proc.stderr.count("\n") == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing replaced, no temporary left
    proc = subprocess.run(cmd + ["--gain", "mouth=1.3"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and (out / "Nose.csv").read_bytes() != before["Nose.csv"]


def test_neck_band_keeps_the_bust_upright_through_export_and_render(tmp_path, samples, capsys):
    """retarget --neck-band: the rig carries the blend (summary line, mimika info), export-usd
    writes the body joint and USD's skinning is the posed mesh, render draws it; a band that
    reaches the face is one line, exit 2, before any output."""
    from mimika.engine import deform, pose
    from mimika.io.usd import read_skel, skinned_points

    out = tmp_path / "out"
    base = ["retarget", str(samples / "animface" / "Jaw.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
            "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")]
    assert main([*base, "-o", str(out), "--neck-band", "-30", "-75"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"target rig neck blend: \d+ vertices from -30 to -75 mm \(\+Y\), \d+ on the body; pivot", text)
    rig = Rig.load(out / "rig.npz")
    assert rig.has_neck and rig.provenance["parameters"]["neck"] == [-30.0, -75.0]
    assert main(["info", str(out / "rig.npz")]) == 0
    assert re.search(r"neck blend\s+\d+ vertices from -30 to -75 mm", capsys.readouterr().out)
    usd = tmp_path / "jaw.usdc"
    assert main(["export-usd", str(out / "Jaw.c3d"), "--rig", str(out / "rig.npz"), "--head-transforms",
                 str(out / "head_transforms.npy"), "--frames", "1:401x200", "-o", str(usd), "--quiet"]) == 0
    assert read_skel(usd).joints[:2] == ("body", "body/head")
    take = read_take(out / "Jaw.c3d")
    T = np.load(out / "head_transforms.npy", allow_pickle=False)
    rows = np.array([0, 200, 400])
    head = apply_transforms(take.positions[rows][:, rig.order_of(take.labels)], np.linalg.inv(T[rows]))
    _, got = skinned_points(usd)
    np.testing.assert_allclose(got, pose(rig, deform(rig, head), T[rows]), rtol=0, atol=1e-3)
    assert main(["render", str(out / "Jaw.c3d"), "--rig", str(out / "rig.npz"), "--head-transforms", str(out / "head_transforms.npy"),
                 "--frames", "401", "--size", "48x48", "-o", str(tmp_path / "f.####.png"), "--quiet"]) == 0
    assert (tmp_path / "f.0401.png").exists()
    auto = tmp_path / "auto"
    assert main([*base, "-o", str(auto), "--neck-band-auto", "--quiet"]) == 0
    assert Rig.load(auto / "rig.npz").provenance["parameters"]["neck_auto"] is True
    # the option takes two values, not the take after them
    before = tmp_path / "before"
    assert main(["retarget", "--neck-band", "-30", "-75", *base[1:], "-o", str(before), "--quiet"]) == 0
    assert Rig.load(before / "rig.npz").provenance["parameters"]["neck"] == [-30.0, -75.0]
    for band, needle in ((["-20", "-75"], "the neck band's top (-20 mm) must lie below the vertices the markers move"),
                         (["-75", "-30"], "--neck-band must be (top, bottom) with top above bottom")):
        bad = tmp_path / f"bad{band[0]}"
        assert main([*base, "-o", str(bad), "--neck-band", *band]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1
        assert not bad.exists() or not any(bad.iterdir())
    for words, needle in ((["-30"], "--neck-band: expected 2 arguments"),
                          (["auto", "-30"], "--neck-band: invalid float value: 'auto'"),
                          (["-30", "-75", "--neck-band-auto"], "--neck-band-auto: not allowed with argument --neck-band")):
        with pytest.raises(SystemExit) as e:  # argparse's own refusals: one line, exit 2
            main([*base, "-o", str(tmp_path / "bad"), "--neck-band", *words])
        err = capsys.readouterr().err
        assert e.value.code == 2 and needle in err and err.count("\n") == 1


def test_summary_counts_the_negative_weights_of_the_band_too(tmp_path, samples, capsys):
    """The rig line counts every negative weight the rig holds, as `mimika rig`, `mimika info` and
    a USD export do: it gave the expressive rows' count alone (236 on the Jaw take, whose rig and
    USD hold 249)."""
    out = tmp_path / "out"
    capsys.readouterr()
    assert main(["retarget", str(samples / "animface" / "Jaw.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                 "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"), "-o", str(out)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("target rig: "))
    m = re.search(r"six weights \(Eq\. 7\), (\d+) negative in expressive vertices, (\d+) in the falloff band$", line)
    assert m, line
    rig = Rig.load(out / "rig.npz")
    expressive, band = (int((rig.weights[rows] < -1e-6).sum()) for rows in (rig.expressive, rig.band))
    assert (int(m[1]), int(m[2])) == (expressive, band) and band > 0
    assert expressive + band == int((rig.weights < -1e-6).sum())  # static rows are all zeros
