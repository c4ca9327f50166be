"""Job files: the schema, its one-line errors (exit 2, nothing written) and output containment."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mimika.cli import main
from mimika.errors import JobError, OutputError
from mimika.io import read_layout, read_mesh, read_take, write_take
from mimika.job.spec import FrameRange, check_job_inputs, contained_path, jaw_markers, job_input_files, job_units, load_job
from mimika.job.unit import _common, _frames_settings, clean_take, unit_inputs, unit_keys
from mimika.render.lights import DEFAULT_LIGHTS


def _job(tmp_path: Path, samples: Path, extra: str = "", *, job_extra: str = "", target: str | None = None) -> Path:
    """A job file in tmp_path pointing at the real samples (absolute paths)."""
    a = samples / "animface"
    tgt = target if target is not None else (
        f'[[target]]\nname = "lps"\nmesh = "{samples / "lee-perry-smith-head" / "LeePerrySmith.glb"}"\n')
    text = (f'[job]\ntakes = ["{a / "Jaw.c3d"}", "{a / "Nose.c3d"}"]\nlayout = "{a / "animface41.layout.toml"}"\n'
            f'{job_extra}\n{tgt}\n{extra}\n')
    p = tmp_path / "job.toml"
    p.write_text(text)
    return p


def _run_error(capsys, tmp_path, job: Path) -> str:
    out = tmp_path / "out"
    rc = main(["run", str(job), "--output", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert not out.exists(), "a bad job file must not create the output folder"
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mimika run: error: "), err
    return lines[0]


def test_a_jaw_joint_in_the_usd(tmp_path, samples):
    """[output.usd] jaw: true takes the layout's jaw group, an array names the markers; it enters
    the USD's key alone (a job without it keeps its keys); a layout without a jaw group is refused."""
    def usd_keys(extra):
        u = job_units(load_job(_job(tmp_path, samples, "[output.usd]\n" + extra)))[0]
        return unit_keys(u, unit_inputs(u))

    job = load_job(_job(tmp_path, samples, "[output.usd]\njaw = true"))
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    assert job.usd.jaw is True and jaw_markers(True, layout) == ("Chin", "Chin_R1", "Chin_R2", "Chin_L1", "Chin_L2")
    named = load_job(_job(tmp_path, samples, "[output.usd]\njaw = ['Chin', 'Chin_L1', 'Chin_R1']"))
    assert jaw_markers(named.usd.jaw, layout) == ("Chin", "Chin_L1", "Chin_R1")
    plain, on, off = usd_keys(""), usd_keys("jaw = true"), usd_keys("jaw = false")
    assert [k for k in plain if plain[k] != on[k]] == ["usd"] and off == plain
    check_job_inputs(job)
    no_group = tmp_path / "nojaw.layout.toml"
    no_group.write_text((samples / "animface" / "animface41.layout.toml").read_text().replace('"jaw", ', "").replace('["jaw"]', "[]"))
    bad = _job(tmp_path, samples, "[output.usd]\njaw = true").read_text().replace(
        str(samples / "animface" / "animface41.layout.toml"), str(no_group))
    (tmp_path / "job.toml").write_text(bad)
    with pytest.raises(JobError, match=r"output.usd.jaw: expected three or more markers in the layout's 'jaw' group, got 0 "):
        check_job_inputs(load_job(tmp_path / "job.toml"))


def test_a_targets_jaw_pivot(tmp_path, samples):
    """[[target]] jaw_pivot = [x, y, z]: the jaw joint's pivot for that target's USD outputs; it
    enters the key of a USD with a jaw joint alone; without a jaw output, or not three numbers
    within 1e6 mm, it is refused in one line."""
    lps = f'[[target]]\nname = "lps"\nmesh = "{samples / "lee-perry-smith-head" / "LeePerrySmith.glb"}"\n'

    def keys(extra, target=""):
        u = job_units(load_job(_job(tmp_path, samples, extra, target=lps + target)))[0]
        return unit_keys(u, unit_inputs(u))

    job = load_job(_job(tmp_path, samples, "[output.usd]\njaw = true", target=lps + "jaw_pivot = [-5, 60.5, 10]"))
    assert job.targets[0].jaw_pivot == (-5.0, 60.5, 10.0)
    plain, given = keys("[output.usd]\njaw = true"), keys("[output.usd]\njaw = true", "jaw_pivot = [-5, 60.5, 10]")
    assert [k for k in plain if plain[k] != given[k]] == ["usd"]
    with pytest.raises(JobError) as e:
        load_job(_job(tmp_path, samples, "[output.usd]", target=lps + "jaw_pivot = [1, 2, 3]"))
    assert str(e.value) == ("target[0].jaw_pivot: places the jaw joint of [output.usd] jaw or [output.shapes_usd] jaw; "
                            "expected one of them, got neither")
    # [output.shapes_usd] jaw alone: a target without shapes writes no blend-shape USD, so its pivot is for nothing
    shapes = tmp_path / "lps.shapes.npz"
    mesh = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    np.savez(shapes, neutral=mesh.vertices, deltas=np.zeros((1,) + mesh.vertices.shape), names=np.array(["a"]))
    two = lps + "jaw_pivot = [1, 2, 3]\n" + lps.replace('name = "lps"', 'name = "lps2"') + f'shapes = "{shapes}"\n'
    with pytest.raises(JobError) as e:
        load_job(_job(tmp_path, samples, "[output.shapes_usd]\njaw = true", target=two))
    assert str(e.value) == ("target[0].jaw_pivot: places the jaw joint of [output.usd] jaw or [output.shapes_usd] jaw "
                            "(a blend-shape USD, which a target without shapes does not write); expected one of them, got neither")
    for bad in ("[1, 2]", "[1, 2, 1e7]", "[1, 2, nan]", '[1, 2, "3"]', "[1, true, 3]"):
        with pytest.raises(JobError, match=r"^target\[0\]\.jaw_pivot: expected \[x, y, z\], three finite numbers in mm "
                                           r"within 1e\+06 mm of the origin, got "):
            load_job(_job(tmp_path, samples, "[output.usd]\njaw = true", target=lps + f"jaw_pivot = {bad}"))
    with pytest.raises(JobError, match=r"^target\[0\]\.jaw_pivot: expected \[x, y, z\] in mm"):
        load_job(_job(tmp_path, samples, "[output.usd]\njaw = true", target=lps + "jaw_pivot = 3"))


def test_stage_units_of_the_usd_outputs(tmp_path, samples):
    """[output.usd] / [output.shapes_usd] stage_units: "mm" (the default), "cm" or "m"; a unit
    other than mm enters the key of that USD alone (restating mm changes nothing); others are
    refused in one line (the blend-shape USD's keys: test_job_solve)."""
    def keys(extra):
        u = job_units(load_job(_job(tmp_path, samples, extra)))[0]
        return unit_keys(u, unit_inputs(u))

    job = load_job(_job(tmp_path, samples, '[output.usd]\nstage_units = "cm"'))
    assert job.usd.stage_units == "cm" and job.shapes_usd_stage_units == "mm"
    assert load_job(_job(tmp_path, samples, "[output.usd]")).usd.stage_units == "mm"
    plain, cm, mm = keys("[output.usd]"), keys('[output.usd]\nstage_units = "cm"'), keys('[output.usd]\nstage_units = "mm"')
    assert [k for k in plain if plain[k] != cm[k]] == ["usd"] and mm == plain
    for table in ("usd", "shapes_usd"):
        for bad, got in (('"inch"', "got 'inch'"), ("0.01", "got a number 0.01"), ('"MM"', "got 'MM'")):
            with pytest.raises(JobError) as e:
                load_job(_job(tmp_path, samples, f"[output.{table}]\nstage_units = {bad}"))
            assert str(e.value) == f'output.{table}.stage_units: expected "mm", "cm" or "m", {got}'


def test_minimal_job_defaults(tmp_path, samples):
    job = load_job(_job(tmp_path, samples))
    assert [t.name for t in job.takes] == ["Jaw.c3d", "Nose.c3d"]
    assert job.output == (tmp_path / "job-out").resolve()
    assert job.cleanup.max_gap == 0.25 and job.cleanup.stabilize and job.cleanup.lowpass is None
    assert job.frames is None and job.usd is None and job.report
    units = job_units(job)
    assert [u.name for u in units] == ["Jaw_lps", "Nose_lps"]


def test_full_job_parses(tmp_path, samples):
    extra = """
[cleanup]
max_gap = 0.5
stabilize = false
lowpass = 12
rate = 30

[gains]
mouth = 1.2
brows = 0.8

[output]
movie = true
take = { format = "csv" }
rig = "rigs/{unit}.npz"

[output.frames]
format = ["png", "exr"]
frames = "1:240x2"
size = [320, 240]
camera = "0,40,600:0,40,0:30"
overlay = ["markers"]

[output.usd]
path = "{unit}/{take}.usda"
max_influences = 4
"""
    job = load_job(_job(tmp_path, samples, extra))
    assert job.cleanup.lowpass == 12.0 and job.cleanup.rate == 30.0 and not job.cleanup.stabilize
    assert dict(job.gains) == {"mouth": 1.2, "brows": 0.8}
    assert job.frames.formats == ("png", "exr") and job.frames.size == (320, 240)
    assert job.frames.frames == FrameRange(1, 240, 2)
    assert job.usd.max_influences == 4 and job.usd.path.endswith(".usda")
    assert job.take_out.path.endswith(".csv")
    u = job_units(job)[0]
    assert u.path("rig") == "rigs/Jaw_lps.npz"
    assert u.path("usd") == "Jaw_lps/Jaw.usda"
    assert u.path("movie") == "Jaw_lps/Jaw.mp4"


def test_glob_takes_relative_to_job_file(tmp_path, samples):
    (tmp_path / "takes").mkdir()
    for name in ("Jaw.c3d", "Nose.c3d"):
        (tmp_path / "takes" / name).write_bytes((samples / "animface" / name).read_bytes())
    p = tmp_path / "job.toml"
    p.write_text(f'[job]\ntakes = "takes/*.c3d"\nlayout = "{samples / "animface" / "animface41.layout.toml"}"\n'
                 f'[[target]]\nmesh = "{samples / "lee-perry-smith-head" / "LeePerrySmith.glb"}"\n')
    job = load_job(p)
    assert [t.name for t in job.takes] == ["Jaw.c3d", "Nose.c3d"]
    assert job.targets[0].name == "LeePerrySmith"


@pytest.mark.parametrize(
    ("extra", "job_extra", "needle"),
    [
        ("[output]\nfoo = 1", "", "output.foo: unknown key"),
        ("", "colour = 'red'", "job.colour: unknown key"),
        ("[cleanup]\nmax_gap = 'long'", "", "cleanup.max_gap: expected an integer or a number, got a string"),
        ("[cleanup]\nstabilize = 1", "", "cleanup.stabilize: expected a boolean, got an integer"),
        ("[output.frames]\nsize = '96 by 96'", "", "output.frames.size: expected a size"),
        ("[output.frames]\nframes = '10:1'", "", "output.frames.frames: expected a frame range that does not run backwards"),
        ("[output.usd]\nformat = 'fbx'", "", "output.usd.format: expected one of usd, usda, usdc, usdz, got 'fbx'"),
        ("[output.usd]\nmax_influences = 9", "", "output.usd.max_influences: expected an integer 1..6, got 9"),
        ("[output.usd]\njaw = 'Chin'", "", "output.usd.jaw: expected true (the layout's jaw group) or an array of marker labels, got a string"),
        ("[output.usd]\njaw = ['Chin', 'Chin_L1']", "", "output.usd.jaw: expected true (the layout's jaw group) or an array of three or more distinct marker labels, got ['Chin', 'Chin_L1']"),
        ("[output.usd]\njaw = ['Chin', 'Chin', 'Chin_L1']", "", "output.usd.jaw: expected true (the layout's jaw group) or an array of three or more distinct"),
        ("[output.usd]\njaw = ['Chin', 'Chin_L1', 'Chim']", "", "output.usd.jaw: expected markers of the layout, got 'Chim'"),
        ("[output.usd]\njaw = true\npoint_cache = true", "", "output.usd.jaw: a jaw joint is a joint of the skeleton; point_cache = true has none"),
        ("[gains]\nmouth = 'loud'", "", "gains.mouth: expected an integer or a number, got a string"),
        ("", "neutral_frame = 1.5", "job.neutral_frame: expected a file frame number, or a table of them by take name (Jaw = 12), got a number"),
        ("", "strict = 'yes'", "job.strict: expected a boolean, got a string"),
        ("", "neutral_take = 'none.c3d'", "job.neutral_take: expected an existing file, got 'none.c3d'"),
        ('[output.frames]\nformat = "exr"\nburn_in = true', "", "output.frames.burn_in: draws on PNG frames"),
        ('[output.frames]\nburn_in = "{shot}"', "", "output.frames.burn_in: a burn-in template's fields must be {take}"),
        ("[output.frames]\nburn_in = 1", "", "output.frames.burn_in: expected true, false or a template"),
        ("[output]\nmovie = true", "", "output.movie: expected [output.frames] with PNG frames"),
        ("[cleanup]\nmax_gap = inf", "", "cleanup.max_gap: expected a finite number >= 0.0, got inf"),
        ("[cleanup]\nrate = 1e9", "", "cleanup.rate: rate must be at most 16x the take's 60 Hz (960 Hz), got 1000000000.0 (Jaw.c3d)"),
        ("[gains]\nnope = 2.0", "", "gains.nope: expected a group of the layout"),
        ("[gains]\nmouth = 1e300", "", "gains.mouth must be at most 100 (a factor on the group's motion), got 1e+300"),
        # frame numbers outside a take: refused when the job is read, before any unit works
        ("[output.frames]\nframes = '5000:6000'", "",
         "output.frames.frames: expected a range that meets the take's frames 1:1590 (Jaw.c3d), got 5000:6000x1"),
        ("", "neutral_frame = 99999", "job.neutral_frame: expected a frame number of Jaw.c3d in 1:1590, got 99999"),
        ("[cleanup]\nrate = 30\n[output.frames]\nframes = '900:1000'", "",  # 1590 frames at 60 Hz are 795 at 30 Hz
         "output.frames.frames: expected a range that meets the take's frames 1:795 (Jaw.c3d), got 900:1000x1"),
        ("[output.frames]\ncamera = '0,0,0:0,0,0:30'", "", "camera position and target must differ"),
        ("[output.frames]\npath = '{unit}/{take.####.png'", "", "output.frames.path: expected a path with balanced"),
        ('[output.usd]\nformat = "usda"\npath = "{unit}/x.usdc"', "",
         "output.usd.format: expected the suffix of output.usd.path ('{unit}/x.usdc') or no format, got 'usda'"),
        # mimika clean's --spike-frames, --fill, --order, --max-gap-frames as [cleanup] keys
        ("[cleanup]\nspike_frames = 4", "", "cleanup.spike_frames: sets the test of cleanup.despike; add despike = true"),
        ("[cleanup]\ndespike = true\nspike_frames = 0", "", "cleanup.spike_frames: expected an integer 1..30, got 0"),
        ("[cleanup]\ndespike = true\nspike_frames = 100000", "", "cleanup.spike_frames: expected an integer 1..30, got 100000"),
        ("[cleanup]\ndespike = true\nspike_frames = 2.5", "", "cleanup.spike_frames: expected an integer, got a number 2.5"),
        ('[cleanup]\nfill = "cubic"', "", "cleanup.fill: expected one of auto, neighbours, spline, got 'cubic'"),
        ("[cleanup]\nfill = 1", "", "cleanup.fill: expected one of auto, neighbours, spline, got an integer 1"),
        ("[cleanup]\norder = 2", "", "cleanup.order: sets the filter order of cleanup.lowpass; add lowpass = HZ"),
        ("[cleanup]\nlowpass = false\norder = 2", "", "cleanup.order: sets the filter order of cleanup.lowpass; add lowpass = HZ"),
        ("[cleanup]\nlowpass = 10\norder = 17", "", "cleanup.order: expected an integer 1..16, got 17"),
        ("[cleanup]\nlowpass = 10\norder = 0", "", "cleanup.order: expected an integer 1..16, got 0"),
        ("[cleanup]\nmax_gap_frames = -1", "", "cleanup.max_gap_frames: expected an integer >= 0, got -1"),
        ('[cleanup]\nmax_gap = 0\nfill = "spline"', "", "cleanup.fill: sets how gaps are filled, and the gap limit 0 fills none"),
        ("[cleanup]\nmax_gap_frames = true", "", "cleanup.max_gap_frames: expected an integer, got a boolean True"),
        ("[cleanup]\nmax_gap = 0.5\nmax_gap_frames = 10", "",
         "cleanup.max_gap_frames: expected either max_gap (seconds) or max_gap_frames (frames), got both"),
        ("[cleanup]\nfirst_frame = 1", "", "cleanup.first_frame: unknown key (a job keeps its takes' frame numbers, which its "
         "neutral_frame and frame ranges name): renumber the take first, mimika clean TAKE -o OUT --max-gap 0 --first-frame N"),
    ],
)
def test_bad_values_are_one_line_exit_2(capsys, tmp_path, samples, extra, job_extra, needle):
    line = _run_error(capsys, tmp_path, _job(tmp_path, samples, extra, job_extra=job_extra))
    assert needle in line


def test_a_neutral_take_is_checked_before_any_unit_and_enters_the_keys(capsys, tmp_path, samples):
    """job.neutral_take: one frame number of it (not a table by take), within its frames (resampled
    with cleanup.rate); a job without it keeps its keys, with it the rig and all keys change."""
    nose = samples / "animface" / "Nose.c3d"
    for extra, needle in (
            (f"neutral_take = '{nose}'\nneutral_frame = {{ Jaw = 3 }}",
             "job.neutral_frame: expected one frame number of job.neutral_take (every take's neutral is its frame), got a table"),
            (f"neutral_take = '{nose}'\nneutral_frame = 1500",
             "job.neutral_frame: expected a frame number of the neutral take Nose.c3d in 1:962, got 1500")):
        assert needle in _run_error(capsys, tmp_path, _job(tmp_path, samples, job_extra=extra))
    rated = _job(tmp_path, samples, "[cleanup]\nrate = 30", job_extra=f"neutral_take = '{nose}'\nneutral_frame = 500")
    assert "in 1:481, got 500" in _run_error(capsys, tmp_path, rated)  # 962 frames at 60 Hz are 481 at 30 Hz

    def keys(extra):
        unit = job_units(load_job(_job(tmp_path, samples, job_extra=extra)))[0]
        return unit_keys(unit, unit_inputs(unit))

    plain, shared = keys(""), keys(f"neutral_take = '{nose}'")
    assert set(plain) == set(shared) and all(plain[k] != shared[k] for k in plain)
    assert "neutral_take" not in unit_inputs(job_units(load_job(_job(tmp_path, samples)))[0])


def test_missing_files(capsys, tmp_path, samples):
    p = tmp_path / "job.toml"
    p.write_text('[job]\ntakes = ["nope/Missing.c3d"]\nlayout = "x.toml"\n[[target]]\nmesh = "m.glb"\n')
    line = _run_error(capsys, tmp_path, p)
    assert "job.takes[0]: expected an existing file, got 'nope/Missing.c3d'" in line
    p.write_text('[job]\ntakes = ["*.nothing"]\nlayout = "x.toml"\n[[target]]\nmesh = "m.glb"\n')
    assert "job.takes[0]: expected the glob '*.nothing' to match take files, got no match" in _run_error(capsys, tmp_path, p)
    job = _job(tmp_path, samples, target='[[target]]\nmesh = "head.glb"\n')
    assert "target[0].mesh: expected an existing file, got 'head.glb'" in _run_error(capsys, tmp_path, job)
    (tmp_path / "scans").mkdir()
    job = _job(tmp_path, samples, target='[[target]]\nmesh = "scans"\n')  # a folder: said as one, not "no file"
    assert f"target[0].mesh: expected an existing file, got 'scans', the folder {tmp_path / 'scans'}" in \
        _run_error(capsys, tmp_path, job)
    line = _run_error(capsys, tmp_path, tmp_path / "absent.toml")
    assert "expected a job file" in line and "absent.toml" in line


def test_a_bad_layout_and_an_output_onto_an_input_are_refused_before_anything_is_written(capsys, tmp_path, samples):
    bad = tmp_path / "bad.layout.toml"
    bad.write_text("[layout\nname=")
    p = _job(tmp_path, samples)
    p.write_text(p.read_text().replace(str(samples / "animface" / "animface41.layout.toml"), str(bad)))
    assert "job.layout: expected a marker layout, got" in _run_error(capsys, tmp_path, p)
    # a retargeted take written over the job's own input take
    take = tmp_path / "out" / "src.c3d"
    take.parent.mkdir()
    take.write_bytes((samples / "animface" / "Jaw.c3d").read_bytes())
    before = take.read_bytes()
    p.write_text(f'[job]\ntakes = ["{take}"]\nlayout = "{samples / "animface" / "animface41.layout.toml"}"\n'
                 f'[[target]]\nname = "lps"\nmesh = "{samples / "lee-perry-smith-head" / "LeePerrySmith.glb"}"\n'
                 '[output.take]\npath = "src.c3d"\n')
    rc = main(["run", str(p), "--output", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "output.take.path: expected an output path, got 'src.c3d', which is the input" in err
    assert err.count("\n") == 1 and take.read_bytes() == before
    assert sorted(x.name for x in (tmp_path / "out").iterdir()) == ["src.c3d"]  # nothing else written
    # an input inside a unit's folder (a previous run's fiducials.json, rewritten by the unit)
    fid = tmp_path / "out" / "Jaw_lps" / "fiducials.json"
    fid.parent.mkdir()
    fid.write_text((samples / "lee-perry-smith-head" / "landmarks.json").read_text())
    p.write_text(_job(tmp_path, samples).read_text().replace('mesh = "', f'fiducials = "{fid}"\nmesh = "'))
    rc = main(["run", str(p), "--output", str(tmp_path / "out"), "--quiet"])
    assert rc == 2 and "expected the job's inputs outside the unit folders it rewrites" in capsys.readouterr().err
    # an output folder that is a file
    rc = main(["run", str(_job(tmp_path, samples)), "--output", str(take), "--quiet"])
    assert rc == 2 and "the output folder must be a folder, got the file" in capsys.readouterr().err


def test_required_keys_and_bad_toml(capsys, tmp_path, samples):
    p = tmp_path / "job.toml"
    p.write_text("[job]\nname = 'x'\n")
    assert "job.takes: expected a path or glob, or an array of them, got nothing" in _run_error(capsys, tmp_path, p)
    p.write_text("[job\n")
    assert "expected a TOML job file, got invalid TOML" in _run_error(capsys, tmp_path, p)
    p.write_text("a = " + "[" * 100_000 + "]" * 100_000)
    assert "expected a TOML job file, got tables or arrays nested too deep to parse" in _run_error(capsys, tmp_path, p)
    job = _job(tmp_path, samples, target="")
    assert "target: expected one or more [[target]] tables, got nothing" in _run_error(capsys, tmp_path, job)


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        ('[output.usd]\npath = "../{unit}.usdc"', "output.usd.path: expected a path inside the output folder, got '../Jaw_lps.usdc'"),
        ('[output.usd]\npath = "/tmp/{unit}.usdc"', "output.usd.path: expected a relative path inside the output folder, got the absolute"),
        ('[output.frames]\npath = "{unit}/../../f.####.png"', "output.frames.path: expected a path inside the output folder"),
        ('[output]\nrig = "same.npz"', "output.rig: expected a distinct path per unit"),
    ],
)
def test_output_paths_cannot_escape(capsys, tmp_path, samples, extra, needle):
    assert needle in _run_error(capsys, tmp_path, _job(tmp_path, samples, extra))


def test_job_output_key_cannot_escape_the_job_folder(capsys, tmp_path, samples):
    job = _job(tmp_path, samples, job_extra='output = "../elsewhere"')
    rc = main(["run", str(job), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "job.output: expected a path inside the job file's folder (--output writes elsewhere)" in err
    assert not (tmp_path.parent / "elsewhere").exists()


def test_symlink_escaping_the_output_folder(tmp_path, capsys, samples):
    out = tmp_path / "out"
    out.mkdir()
    outside = tmp_path / "outside"
    outside.mkdir()
    os.symlink(outside, out / "link")
    with pytest.raises(OutputError, match="through a symlink"):
        contained_path(out, "link/x.usdc", "output.usd.path")
    job = _job(tmp_path, samples, '[output.usd]\npath = "link/{unit}.usdc"')
    rc = main(["run", str(job), "--output", str(out), "--quiet"])
    assert rc == 2 and "through a symlink" in capsys.readouterr().err
    assert list(outside.iterdir()) == [] and sorted(p.name for p in out.iterdir()) == ["link"]
    # a symlink that stays inside is fine
    (out / "inner").mkdir()
    os.symlink(out / "inner", out / "ok")
    assert contained_path(out, "ok/x.usdc", "k") == out.resolve() / "ok" / "x.usdc"


def test_duplicate_take_names_and_targets(tmp_path, samples):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "Jaw.c3d").write_bytes((samples / "animface" / "Jaw.c3d").read_bytes())
    a = samples / "animface"
    mesh = samples / "lee-perry-smith-head" / "LeePerrySmith.glb"
    p = tmp_path / "job.toml"
    p.write_text(f'[job]\ntakes = ["a/Jaw.c3d", "{a / "Jaw.c3d"}"]\nlayout = "{a / "animface41.layout.toml"}"\n'
                 f'[[target]]\nmesh = "{mesh}"\n')
    with pytest.raises(JobError, match="job.takes: expected takes with distinct file names"):
        load_job(p)
    p.write_text(f'[job]\ntakes = ["a/Jaw.c3d"]\nlayout = "{a / "animface41.layout.toml"}"\n'
                 f'[[target]]\nmesh = "{mesh}"\n[[target]]\nmesh = "{mesh}"\n')
    with pytest.raises(JobError, match="target: expected unique target names, got 'LeePerrySmith' twice"):
        load_job(p)


@pytest.mark.parametrize(
    ("text", "first", "last", "want"),
    [("1:240x2", 1, 10, [1, 3, 5, 7, 9]), (":", 5, 8, [5, 6, 7, 8]), ("x3", 1, 7, [1, 4, 7]), ("42", 1, 100, [42]),
     ("90:", 1, 100, list(range(90, 101))), ("200:300", 1, 100, []),
     ("1,50,200", 1, 100, [1, 50]), ("95:,1:2", 1, 100, [1, 2, 95, 96, 97, 98, 99, 100])],
)
def test_frame_range_clips_to_the_take(text, first, last, want):
    assert FrameRange.parse(text).clip(first, last) == want


@pytest.mark.parametrize("text", ["", "a:b", "1:2x0", "5:1", "1-3"])
def test_frame_range_errors(text):
    with pytest.raises(ValueError, match="expected"):
        FrameRange.parse(text)


def test_train_shapes_and_ridge(capsys, tmp_path, samples):
    head = samples / "lee-perry-smith-head" / "LeePerrySmith.glb"
    (tmp_path / "facs.npz").write_bytes(b"checked when the unit runs")
    tgt = f'[[target]]\nname = "lps"\nmesh = "{head}"\ntrain_shapes = "facs.npz"\ntrain_ridge = 0.3\ntrain_nonnegative = true\n'
    t = load_job(_job(tmp_path, samples, target=tgt)).targets[0]
    assert t.train_shapes == (tmp_path / "facs.npz").resolve() and t.train_ridge == 0.3 and t.train_nonnegative
    plain = load_job(_job(tmp_path, samples)).targets[0]
    assert plain.train_shapes is None and plain.train_ridge == 0.1
    for bad, needle in (
        ('train_shapes = "none.npz"', "target[0].train_shapes: expected an existing file, got 'none.npz'"),
        ('train_shapes = "facs.npz"\ntrain_ridge = 0', "target[0].train_ridge: expected a finite number > 0, got 0.0"),
        ('train_shapes = "facs.npz"\ntrain_ridge = inf', "target[0].train_ridge: expected a finite number > 0, got inf"),
        # bounded as train_rig bounds it, before any unit (1e13 failed in every unit)
        ('train_shapes = "facs.npz"\ntrain_ridge = 1e13', "target[0].train_ridge must be a number >= 1e-12 and at most 1e+12"),
        ('train_shapes = "facs.npz"\ntrain_ridge = 1e-13', "target[0].train_ridge must be a number >= 1e-12"),
        ('train_shapes = "facs.npz"\ntrain_ridge = ' + "9" * 400, "target[0].train_ridge: expected a finite number > 0, got inf"),
        ("train_ridge = 0.5", "target[0].train_ridge: expected train_shapes beside it"),
        ("train_nonnegative = true", "target[0].train_nonnegative: expected train_shapes beside it"),
        ('train_shapes = "facs.npz"\ntrain_nonnegative = 1', "target[0].train_nonnegative: expected a boolean, got an integer"),
        ("train_shapes = 3", "target[0].train_shapes: expected an example-shapes .npz path"),
        ('train_shapes = "facs.npz"\npreprocess = true', "target[0].train_shapes: expected preprocess = false beside it"),
    ):
        job = _job(tmp_path, samples, target=f'[[target]]\nname = "lps"\nmesh = "{head}"\n{bad}\n')
        assert needle in _run_error(capsys, tmp_path, job)


def test_training_enters_the_keys_only_when_used(tmp_path, samples):
    """A job without train_shapes keeps the keys it had before training existed (no needless redo);
    with it, the ridge is part of every output's key."""
    head = samples / "lee-perry-smith-head" / "LeePerrySmith.glb"
    (tmp_path / "facs.npz").write_bytes(b"x")
    plain = job_units(load_job(_job(tmp_path, samples)))[0]
    assert "train_ridge" not in _common(plain, {})["target"]
    keys = {}
    for r in (0.1, 0.2):
        tgt = f'[[target]]\nname = "lps"\nmesh = "{head}"\ntrain_shapes = "facs.npz"\ntrain_ridge = {r}\n'
        keys[r] = unit_keys(job_units(load_job(_job(tmp_path, samples, target=tgt)))[0], {})
    assert keys[0.1]["rig"] != keys[0.2]["rig"] and keys[0.1]["rig"] != unit_keys(plain, {})["rig"]


def test_a_target_in_the_wrong_units_is_refused_before_any_unit(capsys, tmp_path, samples):
    head = samples / "lee-perry-smith-head" / "LeePerrySmith.glb"
    job = _job(tmp_path, samples, target=f'[[target]]\nname = "lps"\nmesh = "{head}"\nunits = "mm"\n')
    line = _run_error(capsys, tmp_path, job)
    assert "target[0].mesh: " in line and "got 8.55 mm (read as mm): check target[0].units or target[0].scale" in line


def test_a_lowpass_above_a_takes_nyquist_rate_is_refused_before_any_unit(capsys, tmp_path, samples):
    line = _run_error(capsys, tmp_path, _job(tmp_path, samples, "[cleanup]\nlowpass = 100.0\n"))
    assert "cleanup.lowpass: cutoff must lie in (0, 30) Hz (half the take's 60 Hz rate), got 100.0 (Jaw.c3d)" in line


def test_a_c3d_take_output_its_frames_cannot_fit_is_refused_before_any_unit(capsys, tmp_path, samples):
    # Motive numbers frames from 0, which a C3D header cannot hold
    src = read_take(samples / "animface" / "Jaw.c3d")
    zero = tmp_path / "zero.csv"
    write_take(src.replace(positions=src.positions[:30], residuals=None, first_frame=0), zero)
    job = _job(tmp_path, samples, "[output]\ntake = true\n")
    job.write_text(job.read_text().replace(str(samples / "animface" / "Jaw.c3d"), str(zero)))
    line = _run_error(capsys, tmp_path, job)
    assert "output.take.path: C3D frame numbers must lie in 1..65535, got 0..29" in line and "(zero.csv)" in line
    assert line.endswith('(zero.csv): [output] take = { format = "csv" }')
    # that advice works
    job.write_text(job.read_text().replace("take = true", 'take = { format = "csv" }'))
    check_job_inputs(load_job(job))


# ----------------------------------------------------------------------------- [output.frames] lights
def test_lights_inline_or_from_a_file_and_light_scale(tmp_path, samples):
    """``lights`` is a table of key/fill/rim or a lights file (relative to the job file), the same
    lights either way; what it leaves out keeps the default; ``light_scale`` multiplies the radiances."""
    want = (((-0.5, 0.6, 1.0), (1.0, 0.95, 0.9)), DEFAULT_LIGHTS[1], (DEFAULT_LIGHTS[2][0], (0.0, 0.0, 0.0)))
    inline = load_job(_job(tmp_path, samples, "[output.frames]\n[output.frames.lights.key]\ndirection = [-0.5, 0.6, 1]\n"
                           "radiance = [1.0, 0.95, 0.9]\n[output.frames.lights.rim]\nradiance = [0, 0, 0]\n"))
    assert inline.frames.lights == want and inline.frames.lights_file is None
    (tmp_path / "lights").mkdir()
    (tmp_path / "lights" / "studio.toml").write_text("[key]\ndirection = [-0.5, 0.6, 1]\nradiance = [1.0, 0.95, 0.9]\n"
                                                     "[rim]\nradiance = [0, 0, 0]\n")
    filed = load_job(_job(tmp_path, samples, '[output.frames]\nlights = "lights/studio.toml"\nlight_scale = 2'))
    assert filed.frames.lights_file == (tmp_path / "lights" / "studio.toml").resolve()
    for (d, r), (wd, wr) in zip(filed.frames.lights, want):
        assert d == wd
        assert_allclose(r, 2 * np.asarray(wr))
    assert load_job(_job(tmp_path, samples, "[output.frames]")).frames.lights == DEFAULT_LIGHTS


def test_lights_enter_the_frames_keys_only(tmp_path, samples):
    """New lights redo the frames, the movie and the contact sheet, not the rig, take or USD; lights
    that restate the defaults (or none) keep the keys a job had before lights were settable."""
    def keys(extra):
        return unit_keys(job_units(load_job(_job(tmp_path, samples, "[output.frames]\n" + extra)))[0], {})

    plain = keys("")
    (tmp_path / "same.json").write_text(json.dumps({n: {"direction": list(d), "radiance": list(r)}
                                                    for n, (d, r) in zip(("key", "fill", "rim"), DEFAULT_LIGHTS)}))
    assert keys('lights = "same.json"') == plain and keys("light_scale = 1.0") == plain
    assert keys("[output.frames.lights.fill]") == plain
    brighter = keys("[output.frames.lights.key]\nradiance = [3, 3, 3]")
    scaled = keys("light_scale = 1.5")
    for k in ("frame", "movie", "plot"):
        assert len({plain[k], brighter[k], scaled[k]}) == 3, k
    for k in ("common", "rig", "take", "usd"):
        assert plain[k] == brighter[k] == scaled[k], k


def test_a_burn_in_enters_the_frames_keys_only(tmp_path, samples):
    """A burn-in redoes the frames, the movie and the contact sheet; another template redoes them
    again; the rig, take and USD keep theirs. burn_in = false is no burn-in."""
    def keys(extra):
        return unit_keys(job_units(load_job(_job(tmp_path, samples, "[output.frames]\n" + extra)))[0], {})

    plain, default, other = keys(""), keys("burn_in = true"), keys('burn_in = "{take} {frame:05d}"')
    assert keys("burn_in = false") == plain
    for k in ("frame", "movie", "plot"):
        assert len({plain[k], default[k], other[k]}) == 3, k
    for k in ("common", "rig", "take", "usd"):
        assert plain[k] == default[k] == other[k], k


FONT = Path("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf")  # Debian's fonts-dejavu-core


@pytest.mark.skipif(not FONT.is_file(), reason=f"no {FONT} on this machine")
def test_a_burn_in_font_enters_the_frames_keys_by_its_content(tmp_path, samples):
    """burn_in_font redoes the frames, the movie and the contact sheet, and no other output; the
    same font under another name keeps the keys (its content is hashed, not its path); it is an
    input (no output may overwrite it), and it needs burn_in and a font file."""
    def keys(extra):
        return unit_keys(job_units(load_job(_job(tmp_path, samples, "[output.frames]\nburn_in = true\n" + extra)))[0], {})

    copy = tmp_path / "house.ttf"
    copy.write_bytes(FONT.read_bytes())
    default, font, same = keys(""), keys(f'burn_in_font = "{FONT}"'), keys('burn_in_font = "house.ttf"')
    assert font == same
    assert [k for k in default if default[k] != font[k]] == ["frame", "movie", "plot"]
    job = load_job(_job(tmp_path, samples, '[output.frames]\nburn_in = true\nburn_in_font = "house.ttf"'))
    assert job.frames.burn_in_font == copy.resolve() and copy.resolve() in job_input_files(job)
    (tmp_path / "notes.ttf").write_text("not a font")
    for extra, needle in (('burn_in_font = "house.ttf"', "output.frames.burn_in_font: the font of burn_in; add burn_in"),
                          ('burn_in = true\nburn_in_font = "none.ttf"', "output.frames.burn_in_font: expected an existing file"),
                          ('burn_in = true\nburn_in_font = "notes.ttf"', "output.frames.burn_in_font: a burn-in font must be a "
                                                                          "TrueType or OpenType font file"),
                          ('burn_in = true\nburn_in_font = 3', "output.frames.burn_in_font: expected a font file path")):
        with pytest.raises(JobError) as exc:
            load_job(_job(tmp_path, samples, "[output.frames]\n" + extra))
        assert needle in str(exc.value) and "\n" not in str(exc.value), exc.value


def test_default_lights_hash_the_frames_settings_of_a_job_from_before_lights(tmp_path, samples):
    """The frames' keys of a job without lights hash exactly the [output.frames] fields there were
    before lights (so a finished job is not redone): lights_file never, lights only when set."""
    from mimika.job.spec import canonical_hash

    before = ("path", "formats", "frames", "size", "camera", "overlay", "samples", "texture")  # FramesSpec at 1c53a94
    for extra in ("", "light_scale = 1.0"):
        unit = job_units(load_job(_job(tmp_path, samples, "[output.frames]\n" + extra)))[0]
        fr = {k: v for k, v in dataclasses.asdict(unit.job.frames).items() if k in before}  # as asdict hashed it
        fr["frames"] = {k: v for k, v in fr["frames"].items() if k in ("start", "stop", "step")}  # FrameRange then
        c = _common(unit, {})
        keys = unit_keys(unit, {})
        assert keys["frame"] == canonical_hash([c, "frame", {k: v for k, v in fr.items() if k not in ("frames", "path")}])
        assert keys["movie"] == canonical_hash([c, "movie", fr]) and keys["plot"] == canonical_hash([c, "plot", fr])


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        ("[output.frames.lights.key]\ndirection = [0, 0, 0]", "output.frames.lights.key.direction: expected 3 finite "
         "numbers, not all zero (towards the light, view space), got [0, 0, 0]"),
        ("[output.frames.lights.rim]\nradiance = [1, -1, 1]",
         "output.frames.lights.rim.radiance: expected 3 finite numbers >= 0 (linear), got [1, -1, 1]"),
        ("[output.frames.lights.spot]\n[output.frames.lights.back]",
         "output.frames.lights.spot, back: unknown keys (expected key, fill, rim)"),
        ("[output.frames.lights.key]\ncolor = [1, 1, 1]",
         "output.frames.lights.key.color: unknown key (expected direction, radiance)"),
        ("[output.frames]\nlights = 3", "output.frames.lights: expected a lights file path (.toml or .json) or a table "
         "of key, fill, rim lights, got an integer 3"),
        ('[output.frames]\nlights = "nope.toml"', "output.frames.lights: expected an existing file, got 'nope.toml'"),
        ('[output.frames]\nlights = "bad.toml"', "output.frames.lights: "),
        ("[output.frames]\nlight_scale = 0", "output.frames.light_scale: expected a finite number > 0, got 0.0"),
        ("[output.frames]\nlight_scale = 1e308\n[output.frames.lights.key]\nradiance = [2, 2, 2]",
         "output.frames.light_scale: light scale 1e+308 makes the key radiance infinite"),
        ("[output.frames]\nlight_scale = 1e300", "output.frames.light_scale: light scale 1e+300 makes the key radiance "
         "1.55e+300, expected a radiance of at most 1e+06"),
        ("[output.frames.lights.fill]\nradiance = [1e30, 1, 1]",
         "output.frames.lights.fill.radiance: expected a radiance of at most 1e+06 (linear; the default key's is 1.55)"),
    ],
)
def test_bad_lights_are_one_line_exit_2(capsys, tmp_path, samples, extra, needle):
    (tmp_path / "bad.toml").write_text("[key]\nradiance = [1, 1]\n")
    line = _run_error(capsys, tmp_path, _job(tmp_path, samples, extra))
    assert needle in line, line
    if "bad.toml" in extra:
        assert "bad.toml: key.radiance: expected 3 finite numbers >= 0 (linear), got [1, 1]" in line


def test_a_lights_file_in_a_unit_folder_is_refused_before_anything_is_written(capsys, tmp_path, samples):
    """The lights file is one of the job's inputs: none may lie where a unit rewrites its files."""
    lights = tmp_path / "out" / "Jaw_lps" / "lights.toml"
    lights.parent.mkdir(parents=True)
    lights.write_text("[key]\nradiance = [2, 2, 2]\n")
    rc = main(["run", str(_job(tmp_path, samples, f'[output.frames]\nlights = "{lights}"')), "--output",
               str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and f"expected the job's inputs outside the unit folders it rewrites, got {str(lights)!r} in Jaw_lps/" in err
    assert sorted(p.name for p in (tmp_path / "out").rglob("*")) == ["Jaw_lps", "lights.toml"]


def test_a_targets_rig_table_sets_build_rig_options_checked_before_any_unit(capsys, tmp_path, samples):
    """[target.rig]: mimika rig's options (weights linear for DCCs that clamp negative weights,
    falloff, smoothing, ...) per target; bad ones are one line before anything runs; a job
    without the table keeps its keys, and a change enters the rig's key."""
    head = samples / "lee-perry-smith-head" / "LeePerrySmith.glb"

    def target(rig: str) -> str:
        return f'[[target]]\nname = "lps"\nmesh = "{head}"\n[target.rig]\n{rig}\n'

    t = load_job(_job(tmp_path, samples, target=target('weights = "linear"\nsmooth = 0\nfalloff = 12'))).targets[0]
    assert t.rig == (("weights", "linear"), ("falloff", 12.0), ("smooth_iterations", 0))
    t = load_job(_job(tmp_path, samples, target=target("lam_fit = 2\nlam_affine = inf"))).targets[0]
    assert t.rig == (("lam_fit", 2.0), ("lam_affine", float("inf")))
    t = load_job(_job(tmp_path, samples, target=target("neck_band = [-30, -75.5]"))).targets[0]
    assert t.rig == (("neck", (-30.0, -75.5)),)
    t = load_job(_job(tmp_path, samples, target=target('neck_band = "auto"'))).targets[0]
    assert t.rig == (("neck", "auto"),)
    plain = job_units(load_job(_job(tmp_path, samples)))[0]
    assert plain.target.rig == () and "rig" not in _common(plain, {})["target"]
    linear = job_units(load_job(_job(tmp_path, samples, target=target('weights = "linear"'))))[0]
    assert unit_keys(linear, {})["rig"] != unit_keys(plain, {})["rig"]
    # a table that restates the defaults builds the same rig: the job keeps its keys
    same = job_units(load_job(_job(tmp_path, samples, target=target('weights = "six"\nmethod = "combined"\nsmooth = 5\n'
                                                                    "lam_fit = 1\nlam_affine = 3.0"))))[0]
    assert same.target.rig == () and unit_keys(same, {}) == unit_keys(plain, {})
    for bad, needle in (
        ('weights = "lin"', "target[0].rig.weights must be one of ['six', 'linear'], got 'lin'"),
        ('method = 3', "target[0].rig.method must be one of ['combined', 'geometric', 'graph'], got 3"),
        ("lam_fit = 0", "target[0].rig.lam_fit must be a number > 0 and at most 1e+12, or inf"),
        ("lam_affine = 1e13", "target[0].rig.lam_affine must be a number > 0 and at most 1e+12"),
        ("falloff = -1", "target[0].rig.falloff must be a finite distance >= 0 mm, got -1"),
        ("falloff = 1e300", "target[0].rig.falloff must be at most 1500 mm (as wide as the largest head mimika reads"),
        ("smooth = 2.5", "target[0].rig.smooth must be an integer in 0..1000, got 2.5"),
        ("smooth = 1001", "target[0].rig.smooth must be an integer in 0..1000, got 1001"),
        ("neck_band = [-75, -30]", "target[0].rig.neck_band must be (top, bottom) with top above bottom"),
        ("neck_band = -30", "target[0].rig.neck_band must be (top, bottom): two finite heights in mm"),
        ('neck_band = ["a", 1]', "target[0].rig.neck_band must be (top, bottom): two finite heights in mm"),
        ("neck_band = [-100, -1e61]", "target[0].rig.neck_band must be (top, bottom) within 10000 mm of the origin"),
        ("neck_band = [-30, -75]\n[output.usd]\nmax_influences = 1",
         "output.usd.max_influences: expected 2 or more with target[0].rig.neck_band"),
        ("smooth_iterations = 3", "target[0].rig.smooth_iterations: unknown key (expected one of method, weights,"),
        ("spam = 1\neggs = 2", "target[0].rig.eggs, spam: unknown keys (expected one of method, weights,"),
        # linear weights ignore the six weights' regularisers: giving one is a mistake, said
        ('weights = "linear"\nlam_fit = 2', "target[0].rig.lam_fit: regularise the six weights; weights = 'linear' does not use them"),
    ):
        assert needle in _run_error(capsys, tmp_path, _job(tmp_path, samples, target=target(bad)))
    bad_type = f'[[target]]\nname = "lps"\nmesh = "{head}"\nrig = "linear"\n'
    assert "target[0].rig: expected a table of rig options" in _run_error(capsys, tmp_path, _job(tmp_path, samples, target=bad_type))


def test_neutral_frame_per_take(capsys, tmp_path, samples):
    """job.neutral_frame as a table by take name: each take its own neutral pose (the others
    their first frame); an unknown name, a non-integer or a frame outside that take is one
    line before any unit; one take's change enters only its units' keys."""
    job = load_job(_job(tmp_path, samples, job_extra="neutral_frame = { Jaw = 12 }"))
    jaw, nose = job.takes
    assert job.neutral_frame_of(jaw) == 12 and job.neutral_frame_of(nose) is None
    same = load_job(_job(tmp_path, samples, job_extra="neutral_frame = 7"))
    assert same.neutral_frame_of(jaw) == same.neutral_frame_of(nose) == 7

    def keys(extra):
        return {u.name: unit_keys(u, {})["rig"] for u in job_units(load_job(_job(tmp_path, samples, job_extra=extra)))}

    a, b = keys("neutral_frame = { Jaw = 12 }"), keys("neutral_frame = { Jaw = 13 }")
    assert a["Jaw_lps"] != b["Jaw_lps"] and a["Nose_lps"] == b["Nose_lps"] == keys("")["Nose_lps"]
    assert keys("neutral_frame = 12")["Jaw_lps"] == a["Jaw_lps"]  # the same frame either way: the same rig
    for extra, needle in (
        ("neutral_frame = { Cheeks = 3 }", "job.neutral_frame.Cheeks: expected the name of one of the job's takes (Jaw, Nose), got 'Cheeks'"),
        ('neutral_frame = { Jaw = "12" }', "job.neutral_frame.Jaw: expected a file frame number (an integer), got a string"),
        ("neutral_frame = { Nose = 99999 }", "job.neutral_frame.Nose: expected a frame number of Nose.c3d in 1:"),
        ('neutral_frame = "first"', "job.neutral_frame: expected a file frame number, or a table of them by take name"),
    ):
        assert needle in _run_error(capsys, tmp_path, _job(tmp_path, samples, job_extra=extra))


def test_a_frame_list_in_a_job(tmp_path, samples):
    """output.frames.frames may list frames; a plain range keeps the keys it had before lists."""
    job = load_job(_job(tmp_path, samples, '[output.frames]\nframes = "1,442,801"\n'))
    assert job.frames.frames.resolve(1, 1590) == [1, 442, 801]
    u_list = job_units(job)[0]
    u_plain = job_units(load_job(_job(tmp_path, samples, '[output.frames]\nframes = "1:240x2"\n')))[0]
    assert "rest" not in _frames_settings(u_plain.job.frames)["frames"]
    assert _frames_settings(u_list.job.frames)["frames"]["rest"]



def test_cleanup_swaps_parse_and_enter_the_keys_only_when_on(capsys, tmp_path, samples):
    """``cleanup.swaps`` (default false) and ``swap_tolerance``; a job that does not mend swaps
    keeps the keys it had before swaps existed."""
    plain = job_units(load_job(_job(tmp_path, samples)))[0]
    assert not plain.job.cleanup.swaps
    assert "swaps" not in _common(plain, {})["cleanup"] and "swap_tolerance" not in _common(plain, {})["cleanup"]
    on = job_units(load_job(_job(tmp_path, samples, "[cleanup]\nswaps = true\n")))[0]
    assert on.job.cleanup.swaps and on.job.cleanup.swap_tolerance == 3.0
    wide = job_units(load_job(_job(tmp_path, samples, "[cleanup]\nswaps = true\nswap_tolerance = 5\n")))[0]
    keys = [unit_keys(u, {})["rig"] for u in (plain, on, wide)]
    assert len(set(keys)) == 3
    for extra, needle in (("[cleanup]\nswap_tolerance = 5\n", "cleanup.swap_tolerance: sets the test of cleanup.swaps; "
                                                              "add swaps = true"),
                          ("[cleanup]\nswaps = true\nswap_tolerance = 0\n", "cleanup.swap_tolerance: expected a finite number > 0"),
                          ("[cleanup]\nswaps = 1\n", "cleanup.swaps: expected a boolean")):
        assert needle in _run_error(capsys, tmp_path, _job(tmp_path, samples, extra))


def test_cleanup_despike_parses_and_enters_the_keys_only_when_on(capsys, tmp_path, samples):
    plain = job_units(load_job(_job(tmp_path, samples)))[0]
    assert not plain.job.cleanup.despike and "despike" not in _common(plain, {})["cleanup"]
    on = job_units(load_job(_job(tmp_path, samples, "[cleanup]\ndespike = true\nspike_threshold = 8\n")))[0]
    assert on.job.cleanup.despike and on.job.cleanup.spike_threshold == 8.0
    assert unit_keys(on, {})["rig"] != unit_keys(plain, {})["rig"]
    for extra, needle in (("[cleanup]\nspike_threshold = 5\n", "cleanup.spike_threshold: sets the test of cleanup.despike"),
                          ("[cleanup]\ndespike = true\nspike_threshold = -1\n", "cleanup.spike_threshold: expected a finite number > 0"),
                          ("[cleanup]\ndespike = \"yes\"\n", "cleanup.despike: expected a boolean")):
        assert needle in _run_error(capsys, tmp_path, _job(tmp_path, samples, extra))


def test_the_demo_job_file_is_valid(samples, tmp_path):
    """`make demo` runs samples/demo.toml: it must stay a valid job (one unit, Jaw onto the scan,
    every 4th frame with the burn-in, no movie, a jaw joint in the USD), whatever the schema gains."""
    job = load_job(samples / "demo.toml", output=tmp_path / "demo-out")
    assert [u.name for u in job_units(job)] == ["Jaw_lps"]
    assert job.frames.frames.step == 4 and job.frames.burn_in is not None and job.movie is None
    assert job.usd.jaw is True
    check_job_inputs(job)


# ----------------------------------------------------------------------------- [cleanup]: mimika clean's options
@pytest.mark.parametrize(("base", "key", "base_argv", "key_argv"), [
    ("", 'fill = "spline"', [], ["--fill", "spline"]),
    ("lowpass = 10", "order = 2", ["--lowpass", "10"], ["--order", "2"]),
    ("despike = true", "spike_frames = 5", ["--despike"], ["--spike-frames", "5"]),
    ("", "max_gap_frames = 10", [], ["--max-gap-frames", "10"]),
])
def test_each_cleanup_key_cleans_the_take_as_the_mimika_clean_option_does(tmp_path, samples, gappy_take, base, key,
                                                                           base_argv, key_argv):
    """The unit's clean-up (clean_take, of the spec the job file gives) writes the bytes mimika
    clean writes, with the key and the option as without them; and the key changes the take."""
    layout = samples / "animface" / "animface41.layout.toml"
    take, lay = read_take(gappy_take), read_layout(layout)

    def job_bytes(text: str) -> bytes:
        spec = load_job(_job(tmp_path, samples, f"[cleanup]\n{text}\n")).cleanup
        return write_take(clean_take(take, lay, spec).take, tmp_path / "job.csv").read_bytes()

    def cli_bytes(argv: list[str]) -> bytes:
        assert main(["clean", str(gappy_take), "-o", str(tmp_path / "cli.csv"), "--layout", str(layout), "--quiet", *argv]) == 0
        return (tmp_path / "cli.csv").read_bytes()

    with_key = job_bytes(f"{base}\n{key}")
    assert with_key == cli_bytes(base_argv + key_argv)
    assert job_bytes(base) == cli_bytes(base_argv) != with_key


def test_spike_frames_removes_a_spike_as_long_and_max_gap_frames_fills_the_gaps_up_to_it(tmp_path, samples, gappy_take):
    """The take's 5-frame spike on Chin_L1 (rows 60-64): the default 3 frames leave it, 5 remove
    exactly it. Its gaps of 8, 12 and 20 frames: max_gap_frames = N fills those up to N frames."""
    take, lay = read_take(gappy_take), read_layout(samples / "animface" / "animface41.layout.toml")

    def cleaned(text: str):
        return clean_take(take, lay, load_job(_job(tmp_path, samples, f"[cleanup]\n{text}\n")).cleanup)

    c = take.index("Chin_L1")
    assert not cleaned("despike = true").gappy.missing[:, c].any()
    five = cleaned("despike = true\nspike_frames = 5")
    assert np.flatnonzero(five.gappy.missing[:, c]).tolist() == [60, 61, 62, 63, 64]
    assert "spikes: removed 1 spikes (5 samples, now gaps), threshold 5 mm, up to 5 frames" in five.lines
    assert not five.filled.missing[:, c].any()  # and the gap fill restores it
    for n, filled in ((7, []), (8, [8]), (11, [8]), (12, [8, 12]), (20, [8, 12, 20])):
        out = cleaned(f"max_gap_frames = {n}")
        assert sorted(g.length for g in out.gaps.filled) == filled, n
        assert sorted(g.length for g in out.gaps.unfilled) == [k for k in (8, 12, 20) if k > n], n
        assert int(out.take.missing.sum()) == sum(k for k in (8, 12, 20) if k > n)


def test_the_later_cleanup_keys_enter_the_keys_only_off_their_defaults(tmp_path, samples):
    """spike_frames, max_gap_frames, fill and order: restating a default keeps the keys of the job
    without it (a job from before them keeps its keys); any other value changes them."""
    def key(text: str) -> str:
        return unit_keys(job_units(load_job(_job(tmp_path, samples, f"[cleanup]\n{text}\n")))[0], {})["rig"]

    assert key("") == key('fill = "auto"')
    assert key("lowpass = 10") == key("lowpass = 10\norder = 4")
    assert key("despike = true") == key("despike = true\nspike_frames = 3")
    texts = ("", 'fill = "spline"', 'fill = "neighbours"', "max_gap_frames = 15", "lowpass = 10", "lowpass = 10\norder = 2",
             "despike = true", "despike = true\nspike_frames = 5")
    assert len({key(t) for t in texts}) == len(texts)
    plain = job_units(load_job(_job(tmp_path, samples)))[0]
    assert sorted(_common(plain, {})["cleanup"]) == ["lowpass", "max_gap", "rate", "stabilize"]
