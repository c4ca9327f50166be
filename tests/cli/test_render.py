"""``mimika render``: frames on disk, byte-identical reruns, EXR beside PNG, clear errors."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from mimika.cli import main
from mimika.engine import Rig
from mimika.io import read_layout, read_take, write_take
from mimika.render import DEFAULT_LIGHTS, Renderer, read_exr, read_png
from mimika.render.burnin import BurnIn

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "render"))
from scene import jaw_scene  # noqa: E402  (the test scene shared with tests/render)



@pytest.fixture(scope="module")
def rig_file(tmp_path_factory):
    rig, *_ = jaw_scene("Jaw")
    return rig.save(tmp_path_factory.mktemp("rig") / "head.npz")


@pytest.fixture(scope="module")
def head_take(tmp_path_factory):
    """The retargeted Jaw take in the rig's head space, as a C3D: what the rig is driven by."""
    *_, take = jaw_scene("Jaw")
    return write_take(take, tmp_path_factory.mktemp("take") / "Jaw_head.c3d")


def test_help_runs():
    with pytest.raises(SystemExit) as e:
        main(["render", "--help"])
    assert e.value.code == 0


def test_same_command_twice_gives_byte_identical_frames(tmp_path, rig_file, head_take, layout_path):
    take = str(head_take)
    outs = []
    for k in ("a", "b"):
        pat = tmp_path / k / "f.####.png"
        code = main(["render", take, "--rig", str(rig_file), "-o", str(pat), "--frames", "1:21x10",
                     "--size", "96x64", "--overlay", "markers", "--layout", str(layout_path), "--quiet", "--exr"])
        assert code == 0
        outs.append(sorted((tmp_path / k).glob("*.png")))
    assert [p.name for p in outs[0]] == ["f.0001.png", "f.0011.png", "f.0021.png"]
    for a, b in zip(*outs):
        assert a.read_bytes() == b.read_bytes()
    assert read_png(outs[0][0]).shape == (64, 96, 4)
    d = read_exr(outs[0][0].with_suffix(".exr"))
    assert d["RGBA"].shape == (64, 96, 4) and np.isfinite(d["Z"]).any()
    # frame 11 is what the Renderer draws for that frame's markers (same settings, in process)
    rig = Rig.load(rig_file)
    t = read_take(take)
    layout = read_layout(layout_path)
    r = Renderer(rig, width=96, height=64, overlays=("markers",), marker_groups=layout.groups)
    want = r.render(t.positions[10][rig.order_of(t.labels)])
    r.release()
    np.testing.assert_array_equal(read_png(outs[0][1]), want)
    # and the frames differ: the markers moved between them
    assert not np.array_equal(read_png(outs[0][0]), read_png(outs[0][2]))


def test_bad_frame_range_exits_2(tmp_path, rig_file, animface_dir, capsys):
    code = main(["render", str(animface_dir / "Jaw.c3d"), "--rig", str(rig_file), "-o", str(tmp_path / "f.####.png"),
                 "--frames", "5000:5001"])
    assert code == 2
    assert "frame range" in capsys.readouterr().err


def test_missing_rig_exits_2(tmp_path, animface_dir, capsys):
    code = main(["render", str(animface_dir / "Jaw.c3d"), "--rig", str(tmp_path / "none.npz"), "-o", str(tmp_path / "f.png")])
    assert code == 2
    assert "error" in capsys.readouterr().err


def test_the_summary_names_the_worst_folded_frame(tmp_path, rig_file, head_take, capsys):
    from mimika.engine import turned_faces

    assert main(["render", str(head_take), "--rig", str(rig_file), "-o", str(tmp_path / "f.####.png"),
                 "--frames", "1:41x20", "--size", "48x32", "--samples", "0"]) == 0
    out = capsys.readouterr().out
    rig, t = Rig.load(rig_file), read_take(head_take)
    want = turned_faces(rig, t.positions[[0, 20, 40]][:, rig.order_of(t.labels)], frame_numbers=[1, 21, 41])
    assert want.lines()[0] in out.splitlines()


@pytest.mark.parametrize("command", ["render", "export-usd"])
def test_the_missing_marker_note_counts_the_frames_written(tmp_path, rig_file, head_take, capsys, command):
    """A gap over file frames 30..39 in one marker and 50..51 in another: of the frames written
    (1, 11, ..., 51), 31 and 51 hold one missing sample each; the note counts those two, not the
    take's 12."""
    t = read_take(head_take)
    pos = t.positions.copy()
    pos[29:39, 3] = np.nan
    pos[49:51, 7] = np.nan
    gappy = write_take(t.replace(positions=pos), tmp_path / "gappy.c3d")
    out = tmp_path / ("f.####.png" if command == "render" else "f.usda")
    extra = ["--size", "32x32", "--samples", "0"] if command == "render" else []
    assert main([command, str(gappy), "--rig", str(rig_file), "-o", str(out), "--frames", "1:51x10", *extra]) == 0
    err = capsys.readouterr().err
    assert f"mimika {command}: note: 2 missing marker samples in 2 of the 6 frames written took" in err, err


def test_a_retarget_output_rendered_without_its_head_transforms_gets_a_note(tmp_path, rig_file, head_take, capsys):
    """A retarget run's take is in capture space; rendered without --head-transforms its head
    motion moves the skin. The head_transforms.npy beside it is named in a note."""
    take = tmp_path / head_take.name
    take.write_bytes(head_take.read_bytes())
    np.save(tmp_path / "head_transforms.npy", np.tile(np.eye(4), (1590, 1, 1)))
    args = ["render", str(take), "--rig", str(rig_file), "--frames", "1", "--size", "16x16", "--samples", "0",
            "-o", str(tmp_path / "f.####.png")]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert f"add --head-transforms {tmp_path / 'head_transforms.npy'}" in err and err.strip().splitlines()[-1].startswith("mimika render: note:")
    assert main(args + ["--quiet"]) == 0 and capsys.readouterr().err == ""
    assert main(args + ["--head-transforms", str(tmp_path / "head_transforms.npy")]) == 0
    assert "add --head-transforms" not in capsys.readouterr().err


# ----------------------------------------------------------------------------- --lights, --light-scale
_DEFAULTS_TOML = "".join(f"[{n}]\ndirection = {list(d)}\nradiance = {list(r)}\n"
                         for n, (d, r) in zip(("key", "fill", "rim"), DEFAULT_LIGHTS))


def _render_11(tmp_path, rig_file, head_take, name, *extra):
    """File frame 11 of the head-space Jaw take at 80x60, as mimika render writes it."""
    pat = tmp_path / name / "f.####.png"
    assert main(["render", str(head_take), "--rig", str(rig_file), "-o", str(pat), "--frames", "11", "--size", "80x60",
                 "--quiet", *extra]) == 0
    return read_png(tmp_path / name / "f.0011.png")


def _renderer_11(rig_file, head_take, lights):
    rig, t = Rig.load(rig_file), read_take(head_take)
    with Renderer(rig, width=80, height=60, lights=lights) as r:
        return r.render(t.positions[10][rig.order_of(t.labels)])


def test_a_lights_file_restating_the_defaults_draws_the_default_frame(tmp_path, rig_file, head_take):
    toml = tmp_path / "defaults.toml"
    toml.write_text(_DEFAULTS_TOML)
    default = _render_11(tmp_path, rig_file, head_take, "plain")
    np.testing.assert_array_equal(_render_11(tmp_path, rig_file, head_take, "toml", "--lights", str(toml)), default)
    js = tmp_path / "empty.json"
    js.write_text("{}")  # nothing set: every light keeps its default
    np.testing.assert_array_equal(_render_11(tmp_path, rig_file, head_take, "json", "--lights", str(js)), default)


def test_a_brighter_key_from_the_lights_file_brightens_the_face_and_is_the_renderers(tmp_path, rig_file, head_take):
    key2 = 2 * np.asarray(DEFAULT_LIGHTS[0][1])
    toml = tmp_path / "key2.toml"
    toml.write_text(f"[key]\nradiance = {key2.tolist()}\n")
    default = _render_11(tmp_path, rig_file, head_take, "plain").astype(int)
    got = _render_11(tmp_path, rig_file, head_take, "key2", "--lights", str(toml))
    lights = ((DEFAULT_LIGHTS[0][0], tuple(key2)), *DEFAULT_LIGHTS[1:])
    np.testing.assert_array_equal(got, _renderer_11(rig_file, head_take, lights))
    d = got.astype(int)[..., :3] - default[..., :3]
    assert d.min() >= 0  # no pixel darker; the background the same
    assert (d.max(-1) >= 10).mean() > 0.2, "the key lights a good part of the picture"
    np.testing.assert_array_equal(d[0, 0], 0)


def test_light_scale_multiplies_every_lights_radiance(tmp_path, rig_file, head_take):
    toml = tmp_path / "rim_off.toml"
    toml.write_text("[rim]\nradiance = [0, 0, 0]\n")
    got = _render_11(tmp_path, rig_file, head_take, "s", "--lights", str(toml), "--light-scale", "0.5")
    want = tuple((d, tuple(0.5 * x for x in r)) for d, r in ((*DEFAULT_LIGHTS[:2], (DEFAULT_LIGHTS[2][0], (0, 0, 0)))))
    np.testing.assert_array_equal(got, _renderer_11(rig_file, head_take, want))
    assert (got.astype(int)[..., :3] <= _render_11(tmp_path, rig_file, head_take, "plain").astype(int)[..., :3]).all()


@pytest.mark.parametrize(
    ("text", "extra", "needle"),
    [
        ("[key]\ndirection = [0, 0, 0]\n", (), "lights.toml: key.direction: expected 3 finite numbers, not all zero "
         "(towards the light, view space), got [0, 0, 0]"),
        ("[spot]\nradiance = [1, 1, 1]\n[back]\n", (), "lights.toml: spot, back: unknown keys (expected key, fill, rim)"),
        ("[fill]\nradiance = [1, 1]\n", (), "lights.toml: fill.radiance: expected 3 finite numbers >= 0 (linear), got [1, 1]"),
        ("[key\n", (), "lights.toml: expected a TOML lights file, got invalid TOML"),
        ("", ("--light-scale", "0"), "argument --light-scale: expected a positive number, got '0'"),
        ("", ("--light-scale", "1e300"), "light scale 1e+300 makes the key radiance 1.55e+300, expected a radiance of at "
         "most 1e+06"),  # it rendered NaN (black) pixels
        ("[rim]\nradiance = [1, 1e300, 1]\n", (), "lights.toml: rim.radiance: expected a radiance of at most 1e+06"),
    ],
)
def test_a_bad_lights_file_or_scale_is_one_line_exit_2(tmp_path, rig_file, head_take, capsys, text, extra, needle):
    toml = tmp_path / "lights.toml"
    toml.write_text(text)
    try:
        code = main(["render", str(head_take), "--rig", str(rig_file), "-o", str(tmp_path / "f.####.png"), "--frames", "1",
                     "--size", "16x16", "--lights", str(toml), *extra])
    except SystemExit as e:  # an argument that does not parse: argparse's exit, one line (docs: CONVENTIONS.md)
        code = e.code
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mimika render: error: ") and needle in lines[0], err
    assert not list(tmp_path.glob("f.*.png"))


def test_the_lights_file_is_an_input_no_output_may_overwrite(tmp_path, rig_file, head_take, capsys):
    toml = tmp_path / "lights.toml"
    toml.write_text(_DEFAULTS_TOML)
    code = main(["render", str(head_take), "--rig", str(rig_file), "-o", str(tmp_path / "f.####.png"), "--frames", "1",
                 "--size", "16x16", "--lights", str(toml), "--preview", str(toml)])
    err = capsys.readouterr().err
    assert code == 2 and f"would overwrite the input {str(toml)!r}" in err, err
    assert toml.read_text() == _DEFAULTS_TOML and not list(tmp_path.glob("f.*.png"))
    missing = tmp_path / "none.toml"
    code = main(["render", str(head_take), "--rig", str(rig_file), "-o", str(tmp_path / "f.####.png"), "--frames", "1",
                 "--lights", str(missing)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "none.toml" in err, err


def test_the_cli_recipe_for_golden_frames_matches_the_projects_goldens(tmp_path, samples, capsys):
    """docs/render.md's CI recipe: the README's retarget, then one render of the four golden
    frames as a frame list (256x256, CPU skinning), diffed against tests/render/golden with the
    golden tests' bounds: exit 0. The frames come through a float32 C3D, so they may differ from
    the in-process goldens by a rounding step, well inside the bounds."""
    golden = Path(__file__).resolve().parents[1] / "render" / "golden"
    head = samples / "lee-perry-smith-head" / "LeePerrySmith.glb"
    out = tmp_path / "out"
    assert main(["retarget", str(samples / "animface" / "Jaw.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
                 "--target", str(head), "-o", str(out), "--quiet"]) == 0
    assert main(["render", str(out / "Jaw.c3d"), "--rig", str(out / "rig.npz"), "--mesh", str(head),
                 "--head-transforms", str(out / "head_transforms.npy"), "--frames", "1,442,801,1211", "--size", "256x256",
                 "--skinning", "cpu", "-o", str(out / "golden" / "jaw.####.png"), "--quiet"]) == 0
    assert sorted(p.name for p in (out / "golden").iterdir()) == sorted(p.name for p in golden.iterdir())
    capsys.readouterr()
    assert main(["diff", str(golden), str(out / "golden"), "--max-shift", "0.05/255"]) == 0
    assert capsys.readouterr().out.startswith("PASS: 4/4 frames")


def test_preview_is_an_h264_movie_of_the_frames(tmp_path, rig_file, head_take, read_mp4, capsys):
    """--preview encodes the PNG frames just written, in order, at the take's rate; an odd width is
    padded by one black column. The take is every 100th frame of the Jaw take, so that each frame's
    jaw differs from the next. H.264 is lossy: the decoded frames are within 3 levels (of 255) of
    the PNGs on average and 16 at the 99th percentile (measured 1.7 and 11), and each is nearest
    its own PNG where the frames differ (the pixels whose colour varies over the take)."""
    t = read_take(head_take)
    jumps = write_take(t.replace(positions=t.positions[::100][:12], residuals=t.residuals[::100][:12]), tmp_path / "jumps.c3d")
    movie = tmp_path / "out" / "jaw.mp4"
    assert main(["render", str(jumps), "--rig", str(rig_file), "-o", str(tmp_path / "out" / "f.####.png"),
                 "--size", "127x96", "--samples", "0", "--preview", str(movie)]) == 0
    assert f"preview {movie}: 12 frames at 60 fps" in capsys.readouterr().out
    got = read_mp4(movie).astype(int)
    assert got.shape == (12, 96, 128, 3)
    want = np.stack([read_png(tmp_path / "out" / f"f.{fr:04d}.png")[..., :3] for fr in range(1, 13)]).astype(int)
    diff = np.abs(got[:, :, :127] - want)
    assert diff.mean() < 3 and np.percentile(diff, 99) < 16, (diff.mean(), np.percentile(diff, 99))
    assert got[:, :, 127].max() < 24  # the padding column is black (H.264 bleeds a little into it)
    moving = want.std(axis=0).max(axis=-1) > 8
    assert moving.sum() > 200
    nearest = np.abs(got[:, None, :, :127][:, :, moving] - want[None][:, :, moving]).mean(axis=(2, 3)).argmin(axis=1)
    np.testing.assert_array_equal(nearest, np.arange(12))
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".")]  # no temporary left


def test_preview_holds_the_frames_asked_for_in_a_folder_with_percent_and_spaces(tmp_path, rig_file, head_take, read_mp4):
    """--frames 1:3 --preview over a folder holding frames 4 and 5 of an earlier render: the movie
    is the 3 frames asked for, not every frame on disk after the first (ffmpeg reads a sequence
    until a number is missing). A folder named '100% take [v2]' is a name, not an ffmpeg pattern."""
    out = tmp_path / "100% take [v2]"
    base = ["render", str(head_take), "--rig", str(rig_file), "-o", str(out / "f.####.png"), "--size", "16x16",
            "--samples", "0", "--quiet"]
    assert main(base + ["--frames", "1:5"]) == 0
    assert main(base + ["--frames", "1:3", "--preview", str(out / "jaw.mp4")]) == 0
    got = read_mp4(out / "jaw.mp4")
    assert got.shape[0] == 3, got.shape
    assert main(base + ["--frames", "2:3", "--preview", str(out / "jaw23.mp4")]) == 0
    assert read_mp4(out / "jaw23.mp4").shape[0] == 2


@pytest.mark.parametrize(("args", "needle"), [
    (["--preview", "jaw.mov"], "--preview is an MP4 movie (.mp4), got"),
    (["--preview", "jaw.mp4", "--frames", "1:21x10"], "--preview needs consecutive frames (one range, step 1), got --frames 1:21x10"),
    (["--preview", "jaw.mp4", "--frames", "1,3"], "--preview needs consecutive frames"),
    (["--preview", "jaw.mp4", "--exr-pattern"], "--preview encodes the PNG frames, got an .exr pattern"),
])
def test_a_preview_that_cannot_be_made_is_refused_before_any_frame(tmp_path, rig_file, head_take, capsys, args, needle):
    out = tmp_path / ("f.####.exr" if "--exr-pattern" in args else "f.####.png")
    args = [str(tmp_path / a) if a.startswith("jaw.") else a for a in args if a != "--exr-pattern"]
    if "--frames" not in args:
        args += ["--frames", "1:3"]
    code = main(["render", str(head_take), "--rig", str(rig_file), "-o", str(out), "--size", "16x16", *args])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and needle in err, err
    assert list(tmp_path.iterdir()) == []


def test_without_ffmpeg_a_preview_is_refused_and_a_failing_one_is_an_error(tmp_path, rig_file, head_take, capsys,
                                                                           monkeypatch, read_mp4):
    """No ffmpeg anywhere (an empty PATH, imageio-ffmpeg pointed at no file): refused before the
    first frame; an ffmpeg on PATH without libx264 (as some distributions build it) counts as
    none. An ffmpeg that lists libx264 and then fails (a script that exits 1): the frames stay,
    exit 2 says so."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    monkeypatch.setenv("PATH", str(bin_dir))
    monkeypatch.setenv("IMAGEIO_FFMPEG_EXE", str(tmp_path / "no-ffmpeg"))
    base = ["render", str(head_take), "--rig", str(rig_file), "--frames", "1:3", "--size", "16x16", "--quiet",
            "--preview", str(tmp_path / "out" / "jaw.mp4")]
    assert main(base + ["-o", str(tmp_path / "out" / "f.####.png")]) == 2
    err = capsys.readouterr().err
    missing = "mimika render: error: --preview: no ffmpeg with the libx264 encoder is on PATH, nor is imageio-ffmpeg installed"
    assert err.startswith(missing) and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()
    fake = bin_dir / "ffmpeg"
    fake.write_text("#!/bin/sh\necho ' V....D libopenh264  OpenH264 H.264'\n")  # lists encoders, but no libx264
    fake.chmod(0o755)
    assert main(base + ["-o", str(tmp_path / "out" / "f.####.png")]) == 2
    assert capsys.readouterr().err.startswith(missing) and not (tmp_path / "out").exists()
    fake.write_text("#!/bin/sh\nif [ \"$2\" = -encoders ]; then echo ' V....D libx264  libx264 H.264'; exit 0; fi\n"
                    "echo 'Unknown encoder libx264' >&2\nexit 1\n")
    assert main(base + ["-o", str(tmp_path / "out" / "f.####.png")]) == 2
    err = capsys.readouterr().err
    assert err == ("mimika render: error: the 3 frames are written, the --preview is not: ffmpeg failed with status 1: "
                   "Unknown encoder libx264\n"), err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["f.0001.png", "f.0002.png", "f.0003.png"]
    # an ffmpeg on PATH without libx264, and imageio-ffmpeg installed: its binary makes the movie
    fake.write_text("#!/bin/sh\necho ' V....D libopenh264  OpenH264 H.264'\n")
    monkeypatch.delenv("IMAGEIO_FFMPEG_EXE")
    assert main(base + ["-o", str(tmp_path / "ok" / "f.####.png")]) == 0
    assert read_mp4(tmp_path / "out" / "jaw.mp4").shape == (3, 16, 16, 3)


def test_burn_in_draws_take_frame_and_time_on_the_png_frames_only(tmp_path, rig_file, head_take, capsys):
    """--burn-in: each PNG is the plain frame with BurnIn's text for its take, frame and time; the
    EXR beside it stays clean; reruns are byte-identical; bad requests refused before any frame."""
    take = str(head_take)
    base = ["render", take, "--rig", str(rig_file), "--frames", "441:442", "--size", "160x120", "--samples", "0", "--quiet"]
    assert main(base + ["-o", str(tmp_path / "plain" / "f.####.png"), "--exr"]) == 0
    tmpl = "{take} {frame:05d} {time:.2f}s"
    for k in ("a", "b"):
        assert main(base + ["-o", str(tmp_path / k / "f.####.png"), "--exr", "--burn-in", "--burn-in-text", tmpl]) == 0
    for fr in (441, 442):
        name = f"f.{fr:04d}"
        plain, burnt = read_png(tmp_path / "plain" / f"{name}.png"), read_png(tmp_path / "a" / f"{name}.png")
        want = BurnIn(tmpl).draw(plain, f"Jaw_head {fr:05d} {(fr - 1) / 60:.2f}s")
        np.testing.assert_array_equal(burnt, want)
        assert (tmp_path / "a" / f"{name}.png").read_bytes() == (tmp_path / "b" / f"{name}.png").read_bytes()
        assert (tmp_path / "a" / f"{name}.exr").read_bytes() == (tmp_path / "plain" / f"{name}.exr").read_bytes()
    font = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"
    if Path(font).is_file():  # --burn-in-font: the same text drawn with that font
        assert main(base + ["-o", str(tmp_path / "f" / "f.####.png"), "--burn-in", "--burn-in-text", tmpl,
                            "--burn-in-font", font]) == 0
        plain, burnt = read_png(tmp_path / "plain" / "f.0442.png"), read_png(tmp_path / "f" / "f.0442.png")
        np.testing.assert_array_equal(burnt, BurnIn(tmpl, font=font).draw(plain, f"Jaw_head 00442 {441 / 60:.2f}s"))
        assert (burnt != read_png(tmp_path / "a" / "f.0442.png")).any()
    capsys.readouterr()
    for extra, needle in ((["--burn-in-text", "{take}"], "--burn-in-text is the text of --burn-in; add --burn-in"),
                          (["--burn-in-font", "f.ttf"], "--burn-in-font is the font of --burn-in; add --burn-in"),
                          (["--burn-in", "--burn-in-font", str(tmp_path / "none.ttf")], "which does not exist"),
                          (["--burn-in", "--burn-in-text", "{shot}"], "got {shot}"),
                          (["--burn-in", "--burn-in-text", "{frame:20000000d}"], "a line of at most 4096 characters"),
                          (["--burn-in", "-o", str(tmp_path / "x" / "f.####.exr")], "--burn-in draws on PNG frames")):
        out = [] if "-o" in extra else ["-o", str(tmp_path / "x" / "f.####.png")]
        assert main(base + out + extra) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "x").exists()
