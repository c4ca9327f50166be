"""Bad output paths and damaged files, across commands: one line, exit 2, nothing written,
no input overwritten (found by a review that ran every command on such input)."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from mimika.cli import main
from mimika.engine import Rig
from mimika.io import read_take


def _one_line_exit_2(capsys, argv) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def retarget_out(tmp_path_factory, samples):
    out = tmp_path_factory.mktemp("bo") / "out"
    assert main(["retarget", str(samples / "animface" / "Nose.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                 "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"),
                 "--target-fiducials", str(samples / "lee-perry-smith-head" / "landmarks.json"), "-o", str(out)]) == 0
    return out


def test_an_output_under_a_file_is_one_line(capsys, tmp_path, samples, head_path, retarget_out):
    afile = tmp_path / "afile"
    afile.write_text("x")
    lay = str(samples / "animface" / "animface41.layout.toml")
    for argv in (
        ["rig", str(head_path), "--layout", lay, "--markers", str(retarget_out / "Nose.c3d"), "-o", str(afile / "r.npz")],
        ["clean", str(retarget_out / "Nose.c3d"), "-o", str(afile / "x.csv")],
        ["fiducials", str(head_path), "-o", str(afile / "f.json")],
    ):
        line = _one_line_exit_2(capsys, argv)
        assert "cannot make the folder of the output" in line and "is a file" in line
    assert afile.read_text() == "x"


def test_a_later_bad_output_leaves_no_earlier_one_written(capsys, tmp_path, samples, head_path, retarget_out):
    (tmp_path / "w.glb").mkdir()
    line = _one_line_exit_2(capsys, ["rig", str(head_path), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                                     "--markers", str(retarget_out / "Nose.c3d"), "-o", str(tmp_path / "a.npz"),
                                     "--export-colored", str(tmp_path / "w.glb")])
    assert "expected a file path for the output, got the directory" in line
    assert not (tmp_path / "a.npz").exists()
    (tmp_path / "rt" / "retarget.json").mkdir(parents=True)
    _one_line_exit_2(capsys, ["retarget", str(samples / "animface" / "Nose.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                              "--target", str(head_path), "-o", str(tmp_path / "rt")])
    assert sorted(p.name for p in (tmp_path / "rt").iterdir()) == ["retarget.json"]
    for preview in ("e.json", "e.jpg"):  # the preview is a PNG, so it never lands on -o or under another suffix
        line = _one_line_exit_2(capsys, ["fiducials", str(head_path), "-o", str(tmp_path / "e.json"), "--preview", str(tmp_path / preview)])
        assert "--preview must end in .png" in line and not (tmp_path / "e.json").exists() and not (tmp_path / preview).exists()


def test_damaged_files_are_one_line(capsys, tmp_path, head_path, retarget_out):
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes((retarget_out / "rig.npz").read_bytes()[:1000])
    line = _one_line_exit_2(capsys, ["export-usd", str(retarget_out / "Nose.c3d"), "--rig", str(trunc),
                                     "--head-transforms", str(retarget_out / "head_transforms.npy"), "-o", str(tmp_path / "x.usdc")])
    assert "not a mimika rig file, or a damaged one" in line
    assert "got an unreadable file" in _one_line_exit_2(capsys, ["fiducials", str(head_path), "-o", str(tmp_path / "f.json"),
                                                                 "--template-dir", str(trunc)])
    ok = tmp_path / "ok.npy"
    np.save(ok, np.zeros((1, 2, 3)))
    (tmp_path / "empty.npy").write_bytes(b"")
    np.save(tmp_path / "str.npy", np.array([["a"] * 3] * 2))
    assert "got a file that is neither" in _one_line_exit_2(capsys, ["diff", str(tmp_path / "empty.npy"), str(ok), "--geometry"])
    assert "expected a numeric point cache, got dtype <U1" in _one_line_exit_2(capsys, ["diff", str(tmp_path / "str.npy"), str(ok), "--geometry"])
    T = np.load(retarget_out / "head_transforms.npy", allow_pickle=False)
    np.save(tmp_path / "ht_str.npy", T.astype(str))
    Z = np.zeros_like(T)
    Z[:, 3, 3] = 1.0  # a proper bottom row, no rotation
    np.save(tmp_path / "ht_zero.npy", Z)
    base = ["export-usd", str(retarget_out / "Nose.c3d"), "--rig", str(retarget_out / "rig.npz"), "-o", str(tmp_path / "u.usdc")]
    assert "expected numeric head transforms" in _one_line_exit_2(capsys, base + ["--head-transforms", str(tmp_path / "ht_str.npy")])
    assert "a rotation part that is not orthonormal" in _one_line_exit_2(capsys, base + ["--head-transforms", str(tmp_path / "ht_zero.npy")])
    np.save(tmp_path / "ht_rows.npy", T.transpose(0, 2, 1))  # row-vector matrices (translation in row 3)
    assert "transposed?" in _one_line_exit_2(capsys, base + ["--head-transforms", str(tmp_path / "ht_rows.npy")])
    # mimika clean --transforms writes an .npz: said so, not its zip magic bytes
    np.savez(tmp_path / "ht.npz", transforms=T, residual=np.zeros(len(T)), frames=np.arange(len(T)))
    line = _one_line_exit_2(capsys, base + ["--head-transforms", str(tmp_path / "ht.npz")])
    assert "got a .npz archive (mimika clean --transforms writes one" in line and "PK" not in line, line
    assert not (tmp_path / "u.usdc").exists() and not (tmp_path / "x.usdc").exists()


def test_diff_never_writes_into_its_inputs(capsys, tmp_path):
    from mimika.render import write_png

    a, b = tmp_path / "a", tmp_path / "b"
    for d, v in ((a, 0), (b, 255)):
        write_png(d / "f.0001.png", np.full((8, 8, 4), v, dtype=np.uint8))
    before = {p: p.read_bytes() for p in (a / "f.0001.png", b / "f.0001.png")}
    assert "would overwrite the input" in _one_line_exit_2(capsys, ["diff", str(a), str(b), "--report", str(a / "f.0001.png")])
    assert "--heatmaps must be a folder of its own" in _one_line_exit_2(capsys, ["diff", str(a), str(b), "--heatmaps", str(a)])
    assert {p: p.read_bytes() for p in before} == before
    assert main(["diff", str(a), str(b), "--heatmaps", str(tmp_path / "h"), "--quiet"]) == 1  # they differ: the heat map is written
    assert (tmp_path / "h" / "diff.0001.png").is_file()
    # two files: the heat map diff.png must not land on an input either
    one = tmp_path / "c" / "diff.png"
    write_png(one, np.zeros((8, 8, 4), dtype=np.uint8))
    kept = one.read_bytes()
    assert "would overwrite the input" in _one_line_exit_2(capsys, ["diff", str(one), str(b / "f.0001.png"), "--heatmaps", str(one.parent)])
    # a one-frame folder against a file is compared as two files: its heat map is diff.png too
    assert "would overwrite the input" in _one_line_exit_2(capsys, ["diff", str(b), str(one), "--heatmaps", str(one.parent)])
    assert one.read_bytes() == kept


def test_argparse_errors_and_huge_rates_are_one_line(capsys, tmp_path, retarget_out):
    with pytest.raises(SystemExit) as exc:
        main(["render", str(retarget_out / "Nose.c3d"), "--rig", "r.npz", "-o", "f.png", "--size", "0x0"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "expected a size like 1280x720, got '0x0'" in err and "usage:" not in err
    line = _one_line_exit_2(capsys, ["clean", str(retarget_out / "Nose.c3d"), "-o", str(tmp_path / "c.csv"), "--rate", "1e9"])
    assert "rate must be at most 16x the take's 60 Hz (960 Hz)" in line and not (tmp_path / "c.csv").exists()
    line = _one_line_exit_2(capsys, ["clean", str(retarget_out / "Nose.c3d"), "-o", str(tmp_path / "c.csv"), "--rate", "1e-9"])
    assert "rate must keep at least two of the take's" in line and not (tmp_path / "c.csv").exists()
    # an unknown option is the subcommand's error, pointing at its --help (it was the top level's)
    with pytest.raises(SystemExit) as exc:
        main(["clean", str(retarget_out / "Nose.c3d"), "-o", str(tmp_path / "c.csv"), "--bogus", "3"])
    assert exc.value.code == 2
    assert capsys.readouterr().err == "mimika clean: error: unrecognized arguments: --bogus 3 (see mimika clean --help)\n"
    with pytest.raises(SystemExit):  # given to mimika itself: the top level's
        main(["--bogus", "clean", str(retarget_out / "Nose.c3d"), "-o", str(tmp_path / "c.csv")])
    assert capsys.readouterr().err == "mimika: error: unrecognized arguments: --bogus (see mimika --help)\n"
    assert not (tmp_path / "c.csv").exists()


def test_a_take_far_from_the_rig_is_said_not_refused(capsys, tmp_path, samples, retarget_out):
    """The raw capture-space take on a retargeted rig (metres away): a warning names the fix."""
    raw = samples / "animface" / "Nose.c3d"
    assert main(["export-usd", str(raw), "--rig", str(retarget_out / "rig.npz"), "-o", str(tmp_path / "x.usdc"),
                 "--frames", "1:3", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "mm (median) from the rig's rest markers" in err and "--head-transforms" in err
    assert main(["export-usd", str(retarget_out / "Nose.c3d"), "--rig", str(retarget_out / "rig.npz"), "--head-transforms",
                 str(retarget_out / "head_transforms.npy"), "-o", str(tmp_path / "y.usdc"), "--frames", "1:3", "--quiet"]) == 0
    assert "from the rig's rest markers" not in capsys.readouterr().err


def test_rig_vertex_ids_out_of_range_say_so(capsys, tmp_path, head_path, samples):
    f = tmp_path / "vid.csv"
    f.write_text("Chin,99999\nNoseTop,3\nNoseHead,5\n")
    line = _one_line_exit_2(capsys, ["rig", str(head_path), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                                     "--markers", str(f), "-o", str(tmp_path / "r.npz")])
    assert "vertex of 'Chin' must lie in 0..8843, got 99999" in line


def test_render_checks_every_frame_path_before_drawing_the_first(capsys, tmp_path, retarget_out):
    """A later frame's path that cannot be written (a directory there) stops the render before
    frame 1 is drawn: no frames left behind."""
    out = tmp_path / "frames"
    (out / "f.0003.png").mkdir(parents=True)
    line = _one_line_exit_2(capsys, ["render", str(retarget_out / "Nose.c3d"), "--rig", str(retarget_out / "rig.npz"),
                                     "-o", str(out / "f.####.png"), "--frames", "1:3", "--size", "32x32", "--quiet"])
    assert "expected a file path for the output, got the directory" in line and "f.0003.png" in line
    assert sorted(p.name for p in out.iterdir()) == ["f.0003.png"]


def test_options_that_would_be_ignored_are_refused(capsys, tmp_path, samples, retarget_out):
    """An option without the one it modifies did nothing and exited 0; now one line, exit 2,
    nothing written (as --transforms without --stabilize already was)."""
    from mimika.render import write_png

    take, rig = str(retarget_out / "Nose.c3d"), str(retarget_out / "rig.npz")
    (tmp_path / "in").mkdir()  # diff's inputs (two takes compare with --tolerance: frames and caches here)
    write_png(tmp_path / "in" / "f.0001.png", np.zeros((8, 8, 4), dtype=np.uint8))
    np.save(tmp_path / "in" / "p.npy", np.zeros((2, 3, 3)))
    png, cache = str(tmp_path / "in" / "f.0001.png"), str(tmp_path / "in" / "p.npy")
    cases = [
        (["clean", take, "-o", str(tmp_path / "c.csv"), "--neutral-frame", "5"], "add --stabilize"),
        (["clean", take, "-o", str(tmp_path / "c.csv"), "--order", "2"], "add --lowpass HZ"),
        (["clean", take, "-o", str(tmp_path / "c.trc")], "expected an output suffix among ['.c3d', '.csv'], got '.trc'"),
        (["render", take, "--rig", rig, "--frames", "1", "-o", str(tmp_path / "f.#.png"), "--neutral-frame", "5"], "add --stabilize"),
        (["export-usd", take, "--rig", rig, "-o", str(tmp_path / "a.usda"), "--neutral-frame", "5"], "add --stabilize"),
        (["export-usd", take, "--rig", rig, "-o", str(tmp_path / "a.usda"), "--layout", str(samples / "animface" / "animface41.layout.toml")],
         "--layout gives --stabilize its rigid markers; add --stabilize"),
        (["render", take, "--rig", rig, "--frames", "1", "-o", str(tmp_path / "f.#.exr"), "--exr"], "an .exr pattern writes EXRs already"),
        (["export-usd", take, "--rig", rig, "-o", str(tmp_path / "a.usda"), "--no-normals"], "add --point-cache"),
        (["diff", png, png, "--tolerance", "0.01"], "--tolerance is the point distance of --geometry"),
        (["diff", cache, cache, "--geometry", "--threshold", "0.01", "--ext", "png"], "--threshold, --ext compare images; --geometry"),
        (["diff", take, take, "--threshold", "0.01"], "--threshold compares images; two marker takes compare with --tolerance"),
        (["run", str(samples / "demo.toml"), "--list", "--junit", str(tmp_path / "j.xml")], "--list prints the units and runs none; drop --junit"),
        (["run", str(samples / "demo.toml"), "--list", "--force"], "drop --force"),
        (["run", str(samples / "demo.toml"), "--list", "--jobs", "2"], "drop --jobs"),
        (["clean", take, "-o", str(tmp_path / "c.csv"), "--max-gap", "0", "--fill", "spline"], "--max-gap 0 fills none; drop one"),
        (["clean", take, "-o", str(tmp_path / "c.csv"), "--max-gap-frames", "0", "--fill", "spline"], "fills none"),
        (["render", take, "--rig", rig, "--frames", "1", "-o", str(tmp_path / "f.#.png"), "--burn-in-text", "{take}"], "add --burn-in"),
    ]
    for argv, fix in cases:
        try:
            line = _one_line_exit_2(capsys, argv)
        except SystemExit as exc:  # clean reports through its argument parser: the same one line, exit 2
            assert exc.code == 2
            line = capsys.readouterr().err.strip()
            assert "\n" not in line
        assert fix in line, line
    assert list(tmp_path.iterdir()) == [tmp_path / "in"]


def test_damaged_rigs_and_odd_inputs_are_one_line_naming_the_file(capsys, tmp_path, head_path, retarget_out, samples):
    # a valid zip whose members are not .npy data
    garbage = tmp_path / "garbage.npz"
    with zipfile.ZipFile(garbage, "w") as z:
        for key in ("meta", "influences", "weights"):
            z.writestr(f"{key}.npy", b"garbage")
    take, ht = str(retarget_out / "Nose.c3d"), str(retarget_out / "head_transforms.npy")
    for args in (["info", str(garbage)],
                 ["export-usd", take, "--rig", str(garbage), "--head-transforms", ht, "-o", str(tmp_path / "g.usda")]):
        line = _one_line_exit_2(capsys, args)
        assert f"{garbage}: not a mimika rig file, or a damaged one" in line and "example shapes" not in line
    # a rig with a bad array: the message names the file, and info does not add the shapes reader's complaint
    with np.load(retarget_out / "rig.npz", allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
    members["weights"] = np.full_like(members["weights"], np.nan)
    nan = tmp_path / "nan.npz"
    np.savez(nan, **members)
    line = _one_line_exit_2(capsys, ["info", str(nan)])
    assert line.startswith(f"mimika info: error: {nan}: ") and "finite" in line and "example shapes" not in line
    assert Rig.load(retarget_out / "rig.npz").n_vertices > 0  # the intact rig still reads
    # a folder where a file belongs
    folder = tmp_path / "a_folder.toml"
    folder.mkdir()
    line = _one_line_exit_2(capsys, ["clean", take, "-o", str(tmp_path / "c.csv"), "--layout", str(folder)])
    assert f"{folder}: expected a file, got a directory" in line
    line = _one_line_exit_2(capsys, ["fiducials", str(head_path), "-o", str(tmp_path / "f.json"), "--template-dir", str(tmp_path)])
    assert "expected an ICT-FaceKit folder holding ict_expressions_53.npz, or a template .npz" in line
    assert not (tmp_path / "c.csv").exists() and not (tmp_path / "g.usda").exists() and not (tmp_path / "f.json").exists()


def test_an_uppercase_c3d_suffix_is_written_and_leaves_no_temporary(tmp_path, retarget_out, capsys):
    out = tmp_path / "z.C3D"
    assert main(["clean", str(retarget_out / "Nose.c3d"), "-o", str(out)]) == 0
    assert read_take(out).n_frames == read_take(retarget_out / "Nose.c3d").n_frames
    assert sorted(p.name for p in tmp_path.iterdir()) == ["z.C3D"]


def test_diff_of_a_truncated_exr_prints_one_line_and_nothing_on_stdout(tmp_path):
    from mimika.render.images import write_exr

    good = write_exr(tmp_path / "a" / "f.0001.exr", np.random.default_rng(0).random((32, 32, 4), dtype=np.float32))
    bad = tmp_path / "b" / "f.0001.exr"
    bad.parent.mkdir()
    bad.write_bytes(good.read_bytes()[:500])
    proc = subprocess.run([sys.executable, "-m", "mimika", "diff", str(good), str(bad)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and f"{bad}: expected a readable OpenEXR image" in proc.stderr


def test_read_exr_holds_back_openexrs_lines_and_gives_back_both_streams(tmp_path, capfd):
    from mimika.errors import RenderError
    from mimika.render.images import read_exr, write_exr

    good = write_exr(tmp_path / "a.exr", np.random.default_rng(0).random((32, 32, 4), dtype=np.float32))
    bad = tmp_path / "b.exr"
    bad.write_bytes(good.read_bytes()[:500])
    capfd.readouterr()
    with pytest.raises(RenderError, match=r"expected a readable OpenEXR image, got .* \(OpenEXR: .*EXR_ERR_BAD_CHUNK_LEADER"):
        read_exr(bad)
    os.write(1, b"out after\n")  # both descriptors are back where they were
    os.write(2, b"err after\n")
    got = capfd.readouterr()
    assert got.out == "out after\n" and got.err == "err after\n"
    assert read_exr(good)["RGBA"].shape == (32, 32, 4)


@pytest.mark.parametrize("command", ["fiducials", "render", "export-usd"])
def test_the_scans_sidecar_texture_is_an_input_no_output_may_overwrite(capsys, tmp_path, samples, retarget_out, command):
    """A sidecar ``texture`` is read with the mesh; outputs named like it (a preview, a frame, the
    USD's base-colour file) were written over it with exit 0 (found by a CLI fuzz)."""
    from PIL import Image

    src = samples / "lee-perry-smith-head"
    tex = {"fiducials": "prev.png", "render": "f.0001.png", "export-usd": "jaw_basecolor.png"}[command]
    d = tmp_path / "scan"
    d.mkdir()
    (d / "head.glb").write_bytes((src / "LeePerrySmith.glb").read_bytes())
    (d / "head.mimika.toml").write_text(f'scale = 43.0\ntexture = "{tex}"\nflip_v = true\n')
    Image.open(src / "Map-COL.jpg").resize((64, 64)).save(d / tex)
    before = (d / tex).read_bytes()
    rig, take = str(retarget_out / "rig.npz"), str(retarget_out / "Nose.c3d")
    argv = {
        "fiducials": ["fiducials", str(d / "head.glb"), "-o", str(d / "f.json"), "--preview", str(d / tex)],
        "render": ["render", take, "--rig", rig, "--mesh", str(d / "head.glb"), "--frames", "1:2", "--size", "32x32",
                   "-o", str(d / "f.####.png")],
        "export-usd": ["export-usd", take, "--rig", rig, "--head-transforms", str(retarget_out / "head_transforms.npy"),
                       "--mesh", str(d / "head.glb"), "--frames", "1:3", "-o", str(d / "jaw.usda")],
    }[command]
    line = _one_line_exit_2(capsys, argv)
    assert str(d / tex) in line, line
    assert (d / tex).read_bytes() == before
    assert sorted(p.name for p in d.iterdir()) == sorted(["head.glb", "head.mimika.toml", tex])


def test_sigterm_mid_write_leaves_no_temporary_and_exits_143(tmp_path, retarget_out):
    """A batch scheduler's kill (SIGTERM) while an output is being written: the temporary file
    beside it is removed, as for Ctrl-C (before, `.pc.XXXX.tmp.usdc` was left behind)."""
    import signal
    import time

    out = tmp_path / "pc.usdc"
    proc = subprocess.Popen([sys.executable, "-m", "mimika", "export-usd", str(retarget_out / "Nose.c3d"), "--rig",
                             str(retarget_out / "rig.npz"), "--head-transforms", str(retarget_out / "head_transforms.npy"),
                             "--point-cache", "-o", str(out)], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not any(".tmp." in p.name for p in tmp_path.iterdir()) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    if proc.poll() is not None:
        pytest.skip("the export finished before a temporary file was seen")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the export finished before the signal arrived")
    assert proc.returncode == 143 and err.strip().splitlines()[-1] == "mimika export-usd: terminated", err
    assert list(tmp_path.iterdir()) == []


def _under_file_size_limit(argv, limit: int):
    """Run ``mimika argv`` with the OS refusing to grow any file past ``limit`` bytes (EFBIG, as
    a full disk gives ENOSPC): a real failed write, not a mock."""
    import resource
    import signal

    def limit_size():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails instead of killing the process
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([sys.executable, "-m", "mimika", *argv], preexec_fn=limit_size, capture_output=True, text=True)


@pytest.mark.parametrize("suffix", [".usdc", ".usda", ".usdz"])
def test_a_usd_write_that_fails_on_disk_is_one_line_and_leaves_nothing(tmp_path, retarget_out, suffix):
    """A full disk gave a Tf.ErrorException traceback with up to 700 lines of USD's C++ errors."""
    out = tmp_path / f"pc{suffix}"
    r = _under_file_size_limit(["export-usd", str(retarget_out / "Nose.c3d"), "--rig", str(retarget_out / "rig.npz"),
                                "--head-transforms", str(retarget_out / "head_transforms.npy"), "--point-cache",
                                "--frames", "1:30", "-o", str(out)], 200_000)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "File too large" in lines[0] and str(out) in lines[0], r.stderr
    assert list(tmp_path.iterdir()) == []


def test_an_exr_write_that_fails_on_disk_is_one_line_and_leaves_no_temporary(tmp_path, retarget_out):
    """OpenEXR's RuntimeError (a traceback, naming the temporary) is one line naming the EXR."""
    r = _under_file_size_limit(["render", str(retarget_out / "Nose.c3d"), "--rig", str(retarget_out / "rig.npz"),
                                "--frames", "1:2", "--size", "256x256", "--exr", "-o", str(tmp_path / "f.####.png")], 150_000)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0] == f"mimika render: error: {tmp_path / 'f.0001.exr'}: OpenEXR could not write it (File too large)"
    assert [p.name for p in tmp_path.iterdir()] == ["f.0001.png"]  # the frame's PNG was written whole before


@pytest.mark.parametrize("suffix, said", [(".c3d", "the C3D could not be written whole (is the disk full?)"),
                                          (".csv", "File too large")])
def test_a_take_write_that_fails_on_disk_names_the_output_not_its_temporary(tmp_path, retarget_out, suffix, said):
    """ezc3d does not report a short write; its truncated temporary was then read back and
    reported as a corrupted C3D header under the temporary's name."""
    out = tmp_path / f"c{suffix}"
    r = _under_file_size_limit(["clean", str(retarget_out / "Nose.c3d"), "-o", str(out), "--quiet"], 100_000)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and said in lines[0] and str(out) in lines[0], r.stderr
    assert ".tmp" not in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_while_the_command_line_is_still_importing_is_quiet(samples):
    """Ctrl-C in the first second (numpy, scipy, USD, GL still importing) printed a 30-60 line
    KeyboardInterrupt traceback; it is one line and status 130 now, as later."""
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "mimika", "info", str(samples / "animface" / "Jaw.c3d")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the command finished before the signal arrived")
    # 130, or killed by the signal itself when it lands before Python's handler (the shell shows 130 for both)
    assert proc.returncode in (130, -signal.SIGINT) and "Traceback" not in err and len(err.strip().splitlines()) <= 1, err
