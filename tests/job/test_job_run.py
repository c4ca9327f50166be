"""``mimika run`` end to end on the real samples: two takes onto the scanned head, every output
checked with its own reader, resume after deletions and a SIGKILL, failure isolation."""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from numpy.testing import assert_allclose
from PIL import Image

from mimika.engine.jaw import fit_jaw
from mimika.engine.rig import Rig
from mimika.io import read_take, write_take
from mimika.io.c3d import read_c3d
from mimika.io.usd import read_skel, skinned_points, usd_summary, validate_usd
from mimika.job.manifest import TEMP_FILE
from mimika.render.burnin import BurnIn
from mimika.render.images import read_png
from mimika.render.lights import DEFAULT_LIGHTS

pytestmark = [pytest.mark.gl, pytest.mark.slow]


def _write_job(tmp_path: Path, samples: Path, *, takes=("Jaw", "Nose"), frames="1:3", size="96x96", extra="",
               target_extra="") -> Path:
    a = samples / "animface"
    take_list = ", ".join(f'"{a / (t + ".c3d")}"' for t in takes)
    p = tmp_path / "job.toml"
    p.write_text(f"""
[job]
name = "small"
takes = [{take_list}]
layout = "{a / 'animface41.layout.toml'}"

[[target]]
name = "lps"
mesh = "{samples / 'lee-perry-smith-head' / 'LeePerrySmith.glb'}"
fiducials = "{samples / 'lee-perry-smith-head' / 'landmarks.json'}"
{target_extra}

[output.frames]
frames = "{frames}"
size = "{size}"
samples = 0

[output.usd]
format = "usda"

[output]
take = true
rig = true
{extra}
""")
    return p


def _hashes(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _temporaries(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if TEMP_FILE.match(p.name)]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory, samples_dir):
    tmp = tmp_path_factory.mktemp("job")
    job = _write_job(tmp, samples_dir)
    out = tmp / "out"
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--jobs", "2"],
                          capture_output=True, text=True, timeout=300)
    return job, out, proc


@pytest.fixture(scope="module")
def samples_dir():
    return Path(__file__).resolve().parents[2] / "samples"


def test_small_job_outputs_are_valid(small_run):
    job, out, proc = small_run
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"^Jaw_lps: ok, \d+ outputs? written", proc.stdout, re.M)
    assert re.search(r"^Nose_lps: ok, \d+ outputs? written", proc.stdout, re.M)
    for unit, take in (("Jaw_lps", "Jaw"), ("Nose_lps", "Nose")):
        u = out / unit
        pngs = sorted((u / "frames").glob("*.png"))
        assert [p.name for p in pngs] == [f"{take}.{i:04d}.png" for i in (1, 2, 3)]
        for p in pngs:
            with Image.open(p) as im:
                im.load()
                assert im.size == (96, 96) and im.mode == "RGBA"
        usd = u / f"{unit}.usda"
        assert validate_usd(usd) == []
        skel = read_skel(usd)
        back = read_c3d(u / f"{unit}.retargeted.c3d")
        rig = Rig.load(u / "lps.rig.npz")
        assert set(back.labels) == set(rig.labels) and np.isfinite(back.positions).all()
        # the USD animates the retargeted take: marker joints' translations are its head-space positions
        assert skel.marker_labels == rig.labels and len(skel.time_codes) == back.n_frames
        assert skel.rate == back.rate and skel.meters_per_unit == pytest.approx(0.001)
        cols = [back.labels.index(lab) for lab in rig.labels]
        assert_allclose(skel.translations[:, 1:], back.positions[:, cols], atol=1e-3)
        man = json.loads((u / "manifest.json").read_text())
        assert man["complete"] is True
        for rel, e in man["outputs"].items():
            p = out / rel
            assert p.is_file(), rel
            assert p.stat().st_size == e["size"]
            assert hashlib.sha256(p.read_bytes()).hexdigest() == e["sha256"]
        for plot in ("gaps", "stabilization", "trajectories", "fiducials", "weights", "contact_sheet"):
            with Image.open(u / "report" / f"{plot}.png") as im:
                assert im.format == "PNG" and im.size[0] > 200
    assert _temporaries(out) == []


def test_small_job_retargets_as_the_engine_does(small_run, samples_dir):
    """The Jaw unit's rig and retargeted take are the engine's: gap filling with the default
    limit, then retarget through the given fiducials (not only valid files: the right ones)."""
    from mimika.engine import fill_gaps
    from mimika.engine.retarget import retarget
    from mimika.io import read_fiducials, read_layout, read_mesh, read_take

    _, out, proc = small_run
    assert proc.returncode == 0, proc.stderr
    a = samples_dir / "animface"
    layout = read_layout(a / "animface41.layout.toml")
    mesh = read_mesh(samples_dir / "lee-perry-smith-head" / "LeePerrySmith.glb")
    fid = read_fiducials(samples_dir / "lee-perry-smith-head" / "landmarks.json", mesh)
    res = retarget(fill_gaps(read_take(a / "Jaw.c3d"), layout), layout, mesh, target_fiducials=fid)
    rig = Rig.load(out / "Jaw_lps" / "lps.rig.npz")
    assert rig.labels == res.rig.labels
    assert_allclose(rig.rest_markers, res.rig.rest_markers, atol=1e-9)
    np.testing.assert_array_equal(rig.influences, res.rig.influences)
    np.testing.assert_array_equal(rig.weights, res.rig.weights)
    back = read_c3d(out / "Jaw_lps" / "Jaw_lps.retargeted.c3d")
    assert back.labels == res.take.labels
    assert_allclose(back.positions, res.take.positions, atol=1e-3)  # head space (stabilize = true), float32


def test_report_links_every_output(small_run):
    _, out, proc = small_run
    md = (out / "report.md").read_text()
    # the folds QC line (docs/rig.md, Known limits), from the unit's manifest summary
    fo = json.loads((out / "Jaw_lps" / "manifest.json").read_text())["summary"]["folds"]
    assert fo["frames"] > 0 and 0 <= fo["frames_over"] <= fo["frames"] and fo["worst_mm2"] >= fo["median_mm2"]
    assert f"worst frame {fo['worst_frame']} (" in md
    page = (out / "report.html").read_text()
    links = re.findall(r"\]\(([^)]+)\)", md)
    srcs = re.findall(r'(?:src|href)="([^"]+)"', page)
    assert links and srcs
    for rel in links + srcs:
        assert (out / rel).is_file(), rel
    for unit in ("Jaw_lps", "Nose_lps"):
        man = json.loads((out / unit / "manifest.json").read_text())
        for rel, e in man["outputs"].items():
            if e["kind"] in ("plot",):
                assert rel in links and rel in srcs
            elif e["kind"] != "frame":
                assert rel in links, rel
        assert f"## {unit}" in md
    assert "2 unit(s); 2 done, 0 failed" in md
    # numbers read as numbers, not Python reprs of the summary's dicts and lists
    assert re.search(r"Jacobian scale \d\.\d+\.\.\d\.\d+; gains ", md) and "closest-point fallbacks: " in md
    assert "{'" not in md and "[]" not in md


def test_rerun_is_up_to_date_and_redoes_only_what_is_stale(small_run, tmp_path):
    job, out, _ = small_run
    before = _hashes(out)
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and p.name != "report.md" and p.name != "report.html"}
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "Jaw_lps: up to date" in proc.stdout and "Nose_lps: up to date" in proc.stdout
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert _hashes(out) == before
    # delete a frame, corrupt the USD: exactly those are redone, byte-identical
    (out / "Jaw_lps" / "frames" / "Jaw.0002.png").unlink()
    usd = out / "Jaw_lps" / "Jaw_lps.usda"
    usd.write_text(usd.read_text().replace("Skeleton", "Skeletom", 1))
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "Nose_lps: up to date" in proc.stdout
    m = re.search(r"^Jaw_lps: ok, (\d+) outputs? written, (\d+) kept", proc.stdout, re.M)
    assert m, proc.stdout
    # frame 2, the USD with its base-colour texture, and the contact sheet (it shows frame 2)
    assert int(m.group(1)) == 4
    assert _hashes(out) == before


def test_force_redoes_every_output_byte_identically(small_run):
    """--force: every unit is redone although its manifest says it is fresh, every output file
    is written again (new mtimes), and the outputs are byte-identical (determinism)."""
    job, out, _ = small_run
    before = _hashes(out)
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--force"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "up to date" not in proc.stdout
    for unit in ("Jaw_lps", "Nose_lps"):
        m = re.search(rf"^{unit}: ok, (\d+) outputs? written", proc.stdout, re.M)
        assert m, proc.stdout
        man = json.loads((out / unit / "manifest.json").read_text())
        assert int(m.group(1)) == len(man["outputs"])
        for rel in man["outputs"]:
            assert (out / rel).stat().st_mtime_ns != mtimes[out / rel], rel
    assert _hashes(out) == before


def test_unit_failure_is_isolated(tmp_path, samples_dir):
    bad = tmp_path / "Broken.c3d"
    bad.write_bytes(b"not a c3d file at all" * 20)
    job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="1:2")
    text = job.read_text().replace("takes = [", f'takes = ["{bad}", ', 1)
    job.write_text(text)
    out = tmp_path / "out"
    junit = tmp_path / "units.xml"
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--jobs", "2",
                           "--junit", str(junit)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    fail = [ln for ln in proc.stderr.splitlines() if ln.startswith("mimika run: unit Broken_lps failed: ")]
    assert len(fail) == 1 and "Broken.c3d" in fail[0]
    # --junit: a test case per unit, the failed one a failure with the line stderr has
    suite = ET.parse(junit).getroot().find("testsuite")
    assert (suite.get("name"), suite.get("tests"), suite.get("failures")) == ("mimika run small", "2", "1")
    cases = {c.get("name"): c for c in suite.findall("testcase")}
    assert sorted(cases) == ["Broken_lps", "Jaw_lps"] and cases["Jaw_lps"].find("failure") is None
    assert cases["Broken_lps"].find("failure").get("message") == fail[0].removeprefix("mimika run: unit Broken_lps failed: ")
    written = re.search(r"Jaw_lps: ok, (\d+) outputs? written", proc.stdout).group(1)
    assert cases["Jaw_lps"].find("system-out").text == f"{written} output{'' if written == '1' else 's'} written, 0 kept"
    assert float(cases["Jaw_lps"].get("time")) > 0
    assert "mimika run: 1 of 2 units failed" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert "Jaw_lps: ok" in proc.stdout
    assert (out / "Jaw_lps" / "frames" / "Jaw.0002.png").is_file()
    md = (out / "report.md").read_text()
    assert "Broken_lps" in md and "failed" in md


def test_a_retarget_warning_is_a_unit_note_and_strict_fails_the_unit(tmp_path, samples_dir):
    """A take that lacks a layout marker retargets with a warning; in a job it came out of the worker
    as Python's warning format (the source file, line and code: 'unit.py:324: MimikaWarning: ...
    res = retarget(...'). It is the unit's note, on its line and in the report. With
    ``job.strict`` the same unit, done and up to date, is checked again and fails, naming the label."""
    a = samples_dir / "animface"
    rows = (a / "Nose.csv").read_text().splitlines()[:40]
    rows[0] = rows[0].replace(",Chin_X,Chin_Y,Chin_Z", ",CHIN_X,CHIN_Y,CHIN_Z")
    (tmp_path / "Relabelled.csv").write_text("\n".join(rows) + "\n")
    job = _write_job(tmp_path, samples_dir, takes=("Nose",), frames="1:1")
    job.write_text(job.read_text().replace(f'"{a / "Nose.c3d"}"', f'"{tmp_path / "Relabelled.csv"}"'))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--jobs", "1"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "MimikaWarning" not in proc.stderr and "unit.py" not in proc.stderr, proc.stderr
    note = [ln for ln in proc.stdout.splitlines() if ln.startswith("Relabelled_lps: note: retarget: the take lacks")]
    assert len(note) == 1 and "CHIN" in note[0], proc.stdout
    assert "the take lacks 1 of the layout's 41 markers" in (out / "report.md").read_text()

    job.write_text(job.read_text().replace('name = "small"', 'name = "small"\nstrict = true', 1))
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--jobs", "1"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    fail = [ln for ln in proc.stderr.splitlines() if ln.startswith("mimika run: unit Relabelled_lps failed: ")]
    assert len(fail) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "job.strict: the take lacks layout markers ['Chin']; the take has 'CHIN' for 'Chin'" in fail[0]


def test_the_movie_is_the_units_frames_and_a_rerun_keeps_it(tmp_path, samples_dir, read_mp4):
    """[output] movie = true: an H.264 MP4 of the unit's PNG frames (decoded within the lossy
    codec's few levels of each PNG: mean under 3 of 255, measured about 1.5); a rerun keeps it
    byte for byte, and a frame range with a step gets a note and no movie, not a failure."""
    job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="1:6", size="64x48", extra="movie = true")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--jobs", "1"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    movie = out / "Jaw_lps" / "Jaw.mp4"
    got = read_mp4(movie).astype(int)
    want = np.stack([np.asarray(Image.open(out / "Jaw_lps" / "frames" / f"Jaw.{fr:04d}.png").convert("RGB"))
                     for fr in range(1, 7)]).astype(int)
    assert got.shape == (6, 48, 64, 3)
    assert np.abs(got - want).mean() < 3
    before = movie.read_bytes()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and movie.read_bytes() == before, proc.stderr
    job.write_text(job.read_text().replace('frames = "1:6"', 'frames = "1:6x2"'))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "Jaw_lps: note: movie: an MP4 preview needs consecutive frames" in proc.stdout, proc.stdout
    assert not movie.exists()


def test_burn_in_redoes_the_png_frames_with_the_text_and_keeps_the_rest(tmp_path, samples_dir):
    """[output.frames] burn_in: a rerun redoes the PNG frames only (their key holds the template),
    each the plain frame with BurnIn's text for its take, frame and time; a job without it keeps
    the keys it had (tests/job/test_job_spec.py)."""
    job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="441:442", size="128x96")
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--jobs", "1"]
    assert subprocess.run(cmd, capture_output=True, text=True, timeout=300).returncode == 0
    frames = out / "Jaw_lps" / "frames"
    plain = {fr: read_png(frames / f"Jaw.{fr:04d}.png") for fr in (441, 442)}
    rig_bytes = (out / "Jaw_lps" / "lps.rig.npz").read_bytes()
    job.write_text(job.read_text().replace('samples = 0', 'samples = 0\nburn_in = "{take} {frame} {rate:g} Hz"', 1))
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "kept" in proc.stdout, proc.stdout
    for fr, img in plain.items():
        want = BurnIn("{take} {frame} {rate:g} Hz").draw(img, f"Jaw {fr} 60 Hz")
        np.testing.assert_array_equal(read_png(frames / f"Jaw.{fr:04d}.png"), want)
    assert (out / "Jaw_lps" / "lps.rig.npz").read_bytes() == rig_bytes
    font = Path("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf")
    if font.is_file():  # burn_in_font: the frames again, drawn with that font
        job.write_text(job.read_text().replace("Hz\"", f'Hz"\nburn_in_font = "{font}"', 1))
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0 and re.search(r"^Jaw_lps: ok, 3 outputs written", proc.stdout, re.M), proc.stdout  # the frames and the contact sheet
        for fr, img in plain.items():
            want = BurnIn("{take} {frame} {rate:g} Hz", font=font).draw(img, f"Jaw {fr} 60 Hz")
            np.testing.assert_array_equal(read_png(frames / f"Jaw.{fr:04d}.png"), want)
        assert (out / "Jaw_lps" / "lps.rig.npz").read_bytes() == rig_bytes


def test_a_neutral_take_gives_every_unit_of_a_target_the_same_rig(tmp_path, samples_dir):
    """job.neutral_take: the Jaw and Cheeks units' rigs are one rig, byte for byte, and it is the
    one mimika retarget --neutral-take builds from the same frame (the same rig arrays)."""
    a = samples_dir / "animface"
    job = _write_job(tmp_path, samples_dir, takes=("Jaw", "Cheeks"), frames="1:1")
    job.write_text(job.read_text().replace('name = "small"', f'name = "small"\nneutral_take = "{a / "Nose.c3d"}"\n'
                                           'neutral_frame = 11', 1))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--jobs", "2"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    jaw, cheeks = (out / f"{t}_lps" / "lps.rig.npz" for t in ("Jaw", "Cheeks"))
    assert jaw.read_bytes() == cheeks.read_bytes()
    cli = tmp_path / "cli"
    proc = subprocess.run([sys.executable, "-m", "mimika", "retarget", str(a / "Cheeks.c3d"), "--layout",
                           str(a / "animface41.layout.toml"), "--target", str(samples_dir / "lee-perry-smith-head" / "LeePerrySmith.glb"),
                           "--target-fiducials", str(samples_dir / "lee-perry-smith-head" / "landmarks.json"),
                           "--neutral-take", str(a / "Nose.c3d"), "--neutral-frame", "11", "-o", str(cli), "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    mine, theirs = Rig.load(jaw), Rig.load(cli / "rig.npz")
    for k in ("rest_markers", "influences", "weights", "static"):
        np.testing.assert_array_equal(getattr(mine, k), getattr(theirs, k), err_msg=k)


def test_sigkill_mid_unit_then_resume_is_byte_identical(tmp_path, samples_dir):
    """Kill a run (the whole process group) after its first frames, rerun: every output equals
    an uninterrupted run's, and no temporary file is left."""
    job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="1:60", size="128x128")
    ref, out = tmp_path / "ref", tmp_path / "killed"
    cmd = [sys.executable, "-m", "mimika", "run", str(job), "--jobs", "1", "--quiet"]
    subprocess.run(cmd + ["--output", str(ref)], check=True, timeout=300, capture_output=True)
    proc = subprocess.Popen(cmd + ["--output", str(out)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    frames = out / "Jaw_lps" / "frames"
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 120:
            if frames.is_dir() and len(list(frames.glob("Jaw.*.png"))) >= 3:
                break
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(30)
    n_done = len(list(frames.glob("Jaw.*.png")))
    assert 3 <= n_done < 60, f"the kill should land mid-unit, {n_done} frames were written"
    assert not json.loads((out / "Jaw_lps" / "manifest.json").read_text())["complete"]
    # what a killed writer leaves behind: a temporary beside a frame and in the unit folder
    (frames / ".Jaw.0007.k1ll3d.tmp.png").write_bytes(b"\x89PNG half")
    (out / "Jaw_lps" / ".Jaw_lps.zz9.tmp.usda").write_text("#usda 1.0\n(")
    proc = subprocess.run(cmd[:-1] + ["--output", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    # the two planted ones, plus any the killed writer itself left mid-write
    m = re.search(r"removed (\d+) temporary file\(s\)", proc.stdout)
    assert m and int(m.group(1)) >= 2, proc.stdout
    assert re.search(r"Jaw_lps: ok, \d+ outputs? written, \d+ kept", proc.stdout), proc.stdout
    assert _temporaries(out) == []
    assert _hashes(out) == _hashes(ref)


def test_sigterm_mid_unit_stops_the_workers_at_once(tmp_path, samples_dir):
    """SIGTERM to `mimika run` (a scheduler's kill): exit 143 within a second or two, and the unit
    worker is gone: nothing is written after the exit. The runner only killed its workers on
    Ctrl-C, so it waited 5 s per worker while they went on writing frames. The temporaries the
    killed workers were writing are removed before the exit (they were left for the next run)."""
    job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="1:200", size="128x128")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mimika", "run", str(job), "--jobs", "1", "--quiet", "--output", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    frames = out / "Jaw_lps" / "frames"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120 and not (frames.is_dir() and len(list(frames.glob("Jaw.*.png"))) >= 3):
        time.sleep(0.01)
    # what a worker killed mid-write leaves: its temporary beside a frame
    planted = frames / ".Jaw.0150.k1ll3d.tmp.png"
    planted.write_bytes(b"\x89PNG half")
    t_kill = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    took = time.monotonic() - t_kill
    assert proc.returncode == 143 and "terminated" in err, err
    assert took < 3.0, f"the run took {took:.1f} s to end after SIGTERM"
    written = sorted(p.name for p in frames.iterdir())
    time.sleep(1.0)
    assert sorted(p.name for p in frames.iterdir()) == written  # no worker left writing
    assert len([n for n in written if not n.startswith(".")]) < 200
    # the killed workers' temporaries are removed by the run itself, not left for the next run
    assert not planted.exists() and _temporaries(out) == [], _temporaries(out)


def _kinds_written(stdout: str, unit: str) -> tuple[int, int]:
    m = re.search(rf"^{unit}: ok, (\d+) outputs? written(?:, (\d+) kept)?", stdout, re.M)
    assert m, stdout
    return int(m.group(1)), int(m.group(2) or 0)


def test_settings_changes_redo_only_what_depends_on_them(tmp_path, samples_dir):
    out = tmp_path / "out"
    u = out / "Nose_lps"

    def run(frames, size):
        job = _write_job(tmp_path, samples_dir, takes=("Nose",), frames=frames, size=size)
        proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout

    run("1:2", "64x64")
    usd = u / "Nose_lps.usda"
    usd_mtime = usd.stat().st_mtime_ns
    f1 = (u / "frames" / "Nose.0001.png").stat().st_mtime_ns
    # a longer range renders only the new frames (and the contact sheet that shows them)
    written, _ = _kinds_written(run("1:4", "64x64"), "Nose_lps")
    assert written == 3
    assert sorted(p.name for p in (u / "frames").iterdir()) == [f"Nose.{i:04d}.png" for i in (1, 2, 3, 4)]
    assert (u / "frames" / "Nose.0001.png").stat().st_mtime_ns == f1 and usd.stat().st_mtime_ns == usd_mtime
    # a shorter range deletes the frames it no longer makes: none is left over or duplicated
    stdout = run("2:2", "64x64")
    assert "3 stale removed" in stdout
    assert sorted(p.name for p in (u / "frames").iterdir()) == ["Nose.0002.png"]
    man = json.loads((u / "manifest.json").read_text())
    assert [k for k, e in man["outputs"].items() if e["kind"] == "frame"] == ["Nose_lps/frames/Nose.0002.png"]
    # a new size re-renders the frames, keeps the USD, take and rig
    written, _ = _kinds_written(run("2:2", "80x64"), "Nose_lps")
    assert written == 2  # the frame and the contact sheet
    with Image.open(u / "frames" / "Nose.0002.png") as im:
        assert im.size == (80, 64)
    assert usd.stat().st_mtime_ns == usd_mtime


def test_target_trained_on_example_shapes(small_run, tmp_path, samples_dir, example_deltas):
    """[[target]] train_shapes: the unit's rig is fitted to the scan's example shapes; a new ridge
    redoes the rig (and what depends on it)."""
    _, out0, proc0 = small_run
    assert proc0.returncode == 0, proc0.stderr
    base = Rig.load(out0 / "Jaw_lps" / "lps.rig.npz")
    S = 12
    np.savez(tmp_path / "facs.npz", neutral=base.vertices, deltas=example_deltas(base, S, seed=5))
    out = tmp_path / "out"

    def run(ridge):
        job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="1:1",
                         target_extra=f'train_shapes = "facs.npz"\ntrain_ridge = {ridge}')
        proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout, Rig.load(out / "Jaw_lps" / "lps.rig.npz")

    _, rig = run(0.1)
    t = rig.provenance["training"]
    assert t["shapes"] == S and t["ridge"] == 0.1 and t["rms_after_mm"] < 0.9 * t["rms_before_mm"]
    ex = rig.expressive
    assert np.abs(rig.weights[ex] - base.weights[ex]).max() > 1e-3
    np.testing.assert_array_equal(rig.static, base.static)
    assert "rig trained on 12 example shapes" in (out / "report.md").read_text()
    stdout, again = run(1.0)
    assert re.search(r"^Jaw_lps: ok, \d+ outputs? written", stdout, re.M), stdout
    assert again.provenance["training"]["ridge"] == 1.0


def test_run_job_from_a_script_without_a_main_guard_says_what_to_do(tmp_path, samples_dir):
    """The workers are spawned and re-import the calling script; without the `__main__` guard
    the worker's own call of run_job stops with a message naming the fix (docs/jobs.md)."""
    job = _write_job(tmp_path, samples_dir)
    script = tmp_path / "unguarded.py"
    script.write_text("from mimika.job.spec import load_job\nfrom mimika.job.runner import run_job\n"
                      f"res = run_job(load_job({str(job)!r}, output={str(tmp_path / 'out')!r}), jobs=1)\n"
                      "print('units ok:', [u.ok for u in res.units])\n")
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert "put the call under `if __name__ == \"__main__\":`" in proc.stderr
    assert "units ok: [False, False]" in proc.stdout  # the parent goes on and reports the failed units


def test_a_jobs_c3d_take_keeps_the_source_analog_channels_and_events(tmp_path, samples_dir):
    import ezc3d

    from mimika.io.c3d import read_c3d_extras

    src = tmp_path / "Nose.c3d"
    c = ezc3d.c3d(str(samples_dir / "animface" / "Nose.c3d"))
    n = c["header"]["points"]["last_frame"] - c["header"]["points"]["first_frame"] + 1
    c["parameters"]["ANALOG"]["RATE"]["value"] = [120.0]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ["audio"]
    audio = np.cos(np.arange(2 * n) / 5.0)[None]
    c["data"]["analogs"] = audio[None]
    c.add_parameter("EVENT", "USED", [1])
    c.add_parameter("EVENT", "LABELS", ["Sneer"])
    c.add_parameter("EVENT", "TIMES", np.array([[0.0], [2.5]]))
    c.write(str(src))
    job = _write_job(tmp_path, samples_dir, takes=("Nose",), frames="1:1")
    job.write_text(job.read_text().replace(f'"{samples_dir / "animface" / "Nose.c3d"}"', f'"{src}"'))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    got = read_c3d_extras(out / "Nose_lps" / "Nose_lps.retargeted.c3d")
    np.testing.assert_allclose(got.analogs, audio, atol=1e-6)
    assert got.events["LABELS"] == ["Sneer"]
    summary = json.loads((out / "Nose_lps" / "manifest.json").read_text())["summary"]
    assert "carried over from the source C3D: 1 analog channel at 120 Hz, 1 event" in summary["cleanup"]


def test_lights_are_recorded_and_a_change_re_renders_only_the_frames(tmp_path, samples_dir):
    """[output.frames] lights: a file that restates the defaults leaves the unit up to date; a
    brighter key re-renders the frame and the contact sheet only (the USD is kept), brightens the
    frame, and the manifest records the lights it was drawn with."""
    out = tmp_path / "out"
    u = out / "Nose_lps"
    (tmp_path / "same.toml").write_text("".join(f"[{n}]\ndirection = {list(d)}\nradiance = {list(r)}\n"
                                                for n, (d, r) in zip(("key", "fill", "rim"), DEFAULT_LIGHTS)))

    def run(lights: str) -> str:
        job = _write_job(tmp_path, samples_dir, takes=("Nose",), frames="1:1", size="64x64")
        job.write_text(job.read_text().replace("samples = 0\n", f"samples = 0\n{lights}\n"))  # into [output.frames]
        proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout

    run("")
    frame = u / "frames" / "Nose.0001.png"
    default = np.asarray(Image.open(frame)).astype(int)
    usd_mtime = (u / "Nose_lps.usda").stat().st_mtime_ns
    man = json.loads((u / "manifest.json").read_text())
    assert_allclose(man["summary"]["lights"]["key"]["radiance"], DEFAULT_LIGHTS[0][1])
    assert "Nose_lps: up to date" in run('lights = "same.toml"')
    written, _ = _kinds_written(run("lights = { key = { radiance = [3.0, 3.0, 3.0] } }"), "Nose_lps")
    assert written == 2  # the frame and the contact sheet
    assert (u / "Nose_lps.usda").stat().st_mtime_ns == usd_mtime
    d = np.asarray(Image.open(frame)).astype(int)[..., :3] - default[..., :3]
    assert d.min() >= 0 and (d.max(-1) > 10).mean() > 0.1
    man = json.loads((u / "manifest.json").read_text())
    assert man["summary"]["lights"]["key"]["radiance"] == [3.0, 3.0, 3.0]
    assert man["summary"]["lights"]["fill"] == {"direction": list(DEFAULT_LIGHTS[1][0]), "radiance": list(DEFAULT_LIGHTS[1][1])}


def test_a_targets_rig_table_builds_the_rig_with_its_options(tmp_path, samples_dir):
    """[target.rig] weights = "linear": the unit's rig and its USD carry no negative weight (for
    DCCs and engines that clamp them), as mimika rig --weights linear would build it; and a
    take's own neutral frame (job.neutral_frame as a table) is the one its unit retargets from."""
    job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="1:1",
                     target_extra='[target.rig]\nweights = "linear"\nsmooth = 0\nfalloff = 10\nneck_band = [-30, -75]')
    job.write_text(job.read_text().replace('name = "small"', 'name = "small"\nneutral_frame = { Jaw = 5 }'))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rig = Rig.load(out / "Jaw_lps" / "lps.rig.npz")
    p = rig.provenance["parameters"]
    assert (p["weights"], p["smooth_iterations"], p["falloff"], p["neck"]) == ("linear", 0, 10.0, [-30.0, -75.0])
    assert rig.has_neck
    assert rig.provenance["counts"]["negative_weights"] == 0
    usd = next((out / "Jaw_lps").glob("*.usda"))
    assert usd_summary(usd)["negative_weights"] == 0
    assert read_skel(usd).joints[:2] == ("body", "body/head")  # the neck blend's body joint
    summary = json.loads((out / "Jaw_lps" / "manifest.json").read_text())["summary"]
    assert summary["retarget"]["neutral_frame"] == 5  # the file frame (the default would be the first, 1)


def test_only_runs_the_matching_units_and_list_says_what_is_to_do(tmp_path, samples_dir):
    """--only 'Jaw_*' (a render farm's task): that unit alone runs, another unit's leftover
    temporary is kept (its task may be writing it), and the report covers every unit;
    --list prints each unit's state and writes nothing; a pattern matching no unit is bad input."""
    job = _write_job(tmp_path, samples_dir, frames="1:1")
    out = tmp_path / "out"

    def mimika(*args):
        return subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), *args],
                              capture_output=True, text=True, timeout=300)

    listed = mimika("--list")
    assert listed.returncode == 0 and listed.stdout.split("\n")[:2] == ["Jaw_lps   to do", "Nose_lps  to do"]
    assert not out.exists()
    (out / "Nose_lps").mkdir(parents=True)
    busy = out / "Nose_lps" / ".Nose.usda.k2j4.tmp.usda"  # as mimika._atomic names them
    busy.write_text("being written by another task")
    assert TEMP_FILE.match(busy.name)
    proc = mimika("--only", "Jaw_*")
    assert proc.returncode == 0, proc.stderr
    assert (out / "Jaw_lps" / "manifest.json").is_file() and not (out / "Nose_lps" / "manifest.json").exists()
    assert busy.is_file()
    report = (out / "report.md").read_text()
    assert "Jaw_lps" in report and "Nose_lps" in report
    assert mimika("--list").stdout.split("\n")[:2] == ["Jaw_lps   up to date", "Nose_lps  to do"]
    assert mimika().returncode == 0 and not busy.exists()  # a run of every unit clears leftovers
    bad = mimika("--only", "Cheeks_*")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert "--only Cheeks_*: expected a pattern that matches a unit of the job (Jaw_lps, Nose_lps)" in bad.stderr


def test_cleanup_swaps_and_despike_mend_a_take_before_the_retarget(tmp_path, samples_dir):
    """Nose and a copy with its chin markers swapped over frames 101-160 and a spike on Chin at
    frame 300. Without ``cleanup.swaps`` the report notes the swap; with ``swaps`` and
    ``despike`` the copy's report names both, and its outputs are Nose's (at frame 300, to the
    gap fill)."""
    take = read_take(samples_dir / "animface" / "Nose.c3d")
    pos = np.array(take.positions)
    a, b = take.index("Chin_L1"), take.index("Chin_R1")
    pos[100:160, [a, b]] = pos[100:160, [b, a]]
    pos[299, take.index("Chin")] += [0.0, 10.0, 0.0]
    swapped = write_take(take.replace(positions=pos), tmp_path / "Swapped.c3d")
    job = _write_job(tmp_path, samples_dir, takes=("Nose",), frames="120:120")
    text = job.read_text().replace(f'"{samples_dir / "animface" / "Nose.c3d"}"',
                                   f'"{samples_dir / "animface" / "Nose.c3d"}", "{swapped}"')
    out = tmp_path / "out"
    job.write_text(text)  # first without: the report says the swaps are there and left
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    notes = {u: json.loads((out / u / "manifest.json").read_text())["summary"]["notes"] for u in ("Nose_lps", "Swapped_lps")}
    assert not any("label swaps" in n for n in notes["Nose_lps"])
    assert ("the take has label swaps, left as they are: 1 (Chin_R1 <-> Chin_L1 frames 101-160); set cleanup.swaps = "
            "true to mend them (docs/cleanup.md, Label swaps)") in notes["Swapped_lps"]
    assert "label swaps, left as they are" in (out / "report.md").read_text()
    job.write_text(text.replace("[[target]]", "[cleanup]\nswaps = true\ndespike = true\n\n[[target]]"))
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = {u: json.loads((out / u / "manifest.json").read_text())["summary"]["cleanup"] for u in ("Nose_lps", "Swapped_lps")}
    assert "swaps: none found (tolerance 3 mm, ratio 1.5)" in lines["Nose_lps"]
    assert "swaps: mended 1 label swaps (120 samples), tolerance 3 mm, ratio 1.5" in lines["Swapped_lps"]
    assert "  Chin_R1 <-> Chin_L1 frames 101-160 (60)" in lines["Swapped_lps"]
    assert "spikes: none found (threshold 5 mm, up to 3 frames)" in lines["Nose_lps"]
    assert "spikes: removed 1 spikes (1 samples, now gaps), threshold 5 mm, up to 3 frames" in lines["Swapped_lps"]
    got = read_take(out / "Swapped_lps" / "Swapped_lps.retargeted.c3d").positions
    want = read_take(out / "Nose_lps" / "Nose_lps.retargeted.c3d").positions
    np.testing.assert_array_equal(np.delete(got, 299, axis=0), np.delete(want, 299, axis=0))
    np.testing.assert_allclose(got[299], want[299], atol=0.1)  # the spike's sample, gap-filled
    assert (out / "Swapped_lps" / "frames").is_dir() and (out / "Nose_lps" / "frames").is_dir()
    pngs = [sorted((out / u / "frames").glob("*.png")) for u in ("Nose_lps", "Swapped_lps")]
    assert len(pngs[0]) == 1 and pngs[0][0].read_bytes() == pngs[1][0].read_bytes()


def test_a_jobs_cleanup_options_clean_the_take_as_mimika_clean_before_the_retarget(tmp_path, samples_dir, gappy_take):
    """A job with despike, spike_frames, max_gap_frames, fill, lowpass and order retargets what a
    job (filling nothing) retargets from the take mimika clean makes with the same options; the
    unit's clean-up lines and the report say each setting."""
    layout = samples_dir / "animface" / "animface41.layout.toml"
    cleaned = tmp_path / "Cleaned.csv"
    proc = subprocess.run([sys.executable, "-m", "mimika", "clean", str(gappy_take), "-o", str(cleaned), "--layout", str(layout),
                           "--despike", "--spike-frames", "5", "--max-gap-frames", "12", "--fill", "spline",
                           "--lowpass", "10", "--order", "2"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    nose = f'"{samples_dir / "animface" / "Nose.c3d"}"'
    runs = {}
    for take, cleanup in ((gappy_take, 'despike = true\nspike_frames = 5\nmax_gap_frames = 12\nfill = "spline"\n'
                                       'lowpass = 10\norder = 2'), (cleaned, "max_gap = 0")):
        job = _write_job(tmp_path, samples_dir, takes=("Nose",), frames="1:1")
        job.write_text(job.read_text().replace(nose, f'"{take}"').replace("[[target]]", f"[cleanup]\n{cleanup}\n\n[[target]]"))
        out = tmp_path / take.stem
        proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), "--quiet"],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        unit = out / f"{take.stem}_lps"
        runs[take.stem] = (read_take(unit / f"{take.stem}_lps.retargeted.c3d"), json.loads((unit / "manifest.json").read_text()),
                           (out / "report.md").read_text())
    (got, man, report), (want, _, _) = runs["Gappy"], runs["Cleaned"]
    assert_allclose(got.positions, want.positions, atol=1e-3)  # NaN where both left the 20-frame gap
    assert int(got.missing.sum()) == 20 and int(want.missing.sum()) == 20
    lines = man["summary"]["cleanup"]
    assert "spikes: removed 1 spikes (5 samples, now gaps), threshold 5 mm, up to 5 frames" in lines
    assert "gaps: filled 3 gaps (25 samples; 0 from neighbours, 3 by spline), max gap 12 frames (0.2 s)" in lines
    assert any(x.startswith("lowpass: Butterworth order 2 at 10 Hz") for x in lines)
    assert ("Clean-up: spikes removed (over 5 mm off the path, up to 5 frames); gaps up to 12 frames filled by spline only; "
            "low-pass 10 Hz (Butterworth order 2); rate as captured; outputs in head space (head motion removed).") in report


def test_run_job_refuses_a_string_for_only_and_a_fraction_for_jobs(tmp_path, samples_dir):
    """From Python, only="Jaw_*" was iterated as the patterns 'J', 'a', 'w', ... ("--only J:
    expected a pattern that matches a unit"), jobs=1.7 was truncated to 1 and jobs="2" taken;
    jobs=0 was a plain MimikaError naming the CLI's --jobs. Each is now a JobError, before any
    work: nothing is written."""
    from mimika.errors import JobError
    from mimika.job.runner import run_job, select_units
    from mimika.job.spec import load_job

    out = tmp_path / "out"
    job = load_job(_write_job(tmp_path, samples_dir, frames="1:1"), output=out)
    with pytest.raises(JobError, match=r"only must be a sequence of unit name patterns, got the string 'Jaw_\*' "
                                       r"\(give \['Jaw_\*'\]\)"):
        run_job(job, jobs=1, only="Jaw_*")
    with pytest.raises(JobError, match="only must be a sequence"):
        select_units(job, "Jaw_lps")
    assert [u.name for u in select_units(job, ("Jaw_*",))] == ["Jaw_lps"]
    for bad in (0, 1.7, "2", -1, float("nan")):
        with pytest.raises(JobError, match=r"jobs \(units at the same time\) must be a whole number >= 1"):
            run_job(job, jobs=bad)
    assert not out.exists()


def test_a_jaw_joint_in_the_jobs_usd(tmp_path, samples_dir):
    """[output.usd] jaw = true: the unit's USD gets the jaw joint fitted to the layout's jaw group
    on the exported (head-space) frames, the report says how it fitted, and turning it on redoes
    the USD alone."""
    job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="1:1")
    out = tmp_path / "out"

    def run():
        return subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out)],
                              capture_output=True, text=True, timeout=300)

    assert run().returncode == 0
    unit = out / "Jaw_lps"
    stamps = lambda: {p.relative_to(unit).as_posix(): p.stat().st_mtime_ns for p in unit.rglob("*") if p.is_file()}  # noqa: E731
    before = stamps()
    job.write_text(job.read_text().replace('format = "usda"', 'format = "usda"\njaw = true'))
    proc = run()
    assert proc.returncode == 0 and re.search(r"Jaw_lps: ok, 2 outputs written", proc.stdout), proc.stdout + proc.stderr
    after = stamps()
    assert {k for k in before if after.get(k) != before[k]} == {"Jaw_lps.usda", "Jaw_lps_basecolor.png", "manifest.json"}
    c = read_skel(out / "Jaw_lps" / "Jaw_lps.usda")
    labels = ("Chin", "Chin_R1", "Chin_R2", "Chin_L1", "Chin_L2")
    assert c.joints[-1] == "head/jaw" and c.jaw_markers == labels
    rig = Rig.load(out / "Jaw_lps" / "lps.rig.npz")
    pos = c.translations[:, 1 : 1 + rig.n_markers].astype(np.float64)  # the marker joints: head space
    fit = fit_jaw(rig, pos, labels)
    assert_allclose(c.translations[:, -1], fit.pivot + fit.translation, rtol=0, atol=1e-3)
    said = json.loads((unit / "manifest.json").read_text())["summary"]["jaw"]
    assert said.startswith("jaw joint from 5 markers: pivot (") and f"- USD {said}" in (out / "report.md").read_text()
    assert abs(fit.summary["open_max_deg"] - float(re.search(r"open -?[\d.]+\.\.([\d.]+) deg", said).group(1))) < 0.1
    # a take without two of the jaw markers (strict = false: its rig is built without them): a note,
    # and the joint fitted to the three left
    t = read_take(samples_dir / "animface" / "Jaw.c3d")
    keep = [i for i, lab in enumerate(t.labels) if lab not in ("Chin_R2", "Chin_L2")]
    short = write_take(t.replace(labels=tuple(t.labels[i] for i in keep), positions=t.positions[:, keep],
                                 residuals=None if t.residuals is None else t.residuals[:, keep]), tmp_path / "Jaw.c3d")
    job.write_text(job.read_text().replace(str(samples_dir / "animface" / "Jaw.c3d"), str(short)))
    proc = run()
    assert proc.returncode == 0, proc.stderr
    assert "usd: the jaw joint is fitted to 3 of its 5 markers (the take lacks Chin_R2, Chin_L2)" in proc.stdout + (out / "report.md").read_text()
    assert read_skel(unit / "Jaw_lps.usda").jaw_markers == ("Chin", "Chin_R1", "Chin_L1")
    # two left: no fit, a note, and the USD without the joint
    keep = [i for i, lab in enumerate(t.labels) if lab not in ("Chin_R2", "Chin_L2", "Chin")]
    write_take(t.replace(labels=tuple(t.labels[i] for i in keep), positions=t.positions[:, keep],
                         residuals=None if t.residuals is None else t.residuals[:, keep]), tmp_path / "Jaw.c3d")
    proc = run()
    assert proc.returncode == 0, proc.stderr
    assert ("usd: no jaw joint: the take has 2 of its markers (Chin, Chin_R1, Chin_R2, Chin_L1, Chin_L2), and a fit needs 3"
            in proc.stdout + (out / "report.md").read_text())
    c = read_skel(unit / "Jaw_lps.usda")
    assert c.jaw_markers == () and not any(j.endswith("/jaw") for j in c.joints)


def _usd_after_an_edit_redoes_the_usd_alone(job: Path, out: Path, old: str, new: str):
    """Run the one-take job, replace ``old`` by ``new`` in it and run again: the second run writes
    the unit's USD, its texture and its manifest alone. Returns what the first run's USD held
    (``jaw_pivot``, ``points``: its skinned points)."""
    def run():
        return subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out)],
                              capture_output=True, text=True, timeout=300)

    assert run().returncode == 0
    unit = out / "Jaw_lps"
    first = SimpleNamespace(jaw_pivot=read_skel(unit / "Jaw_lps.usda").jaw_pivot, points=skinned_points(unit / "Jaw_lps.usda")[1])
    stamps = lambda: {p.relative_to(unit).as_posix(): p.stat().st_mtime_ns for p in unit.rglob("*") if p.is_file()}  # noqa: E731
    before = stamps()
    job.write_text(job.read_text().replace(old, new))
    proc = run()
    assert proc.returncode == 0 and re.search(r"Jaw_lps: ok, 2 outputs written", proc.stdout), proc.stdout + proc.stderr
    after = stamps()
    assert {k for k in before if after.get(k) != before[k]} == {"Jaw_lps.usda", "Jaw_lps_basecolor.png", "manifest.json"}
    return first


def test_a_targets_jaw_pivot_places_the_jaw_joint(tmp_path, samples_dir):
    """[[target]] jaw_pivot: the unit's jaw joint turns about it (fit_jaw(pivot=) of the exported
    frames), and setting it redoes the USD alone."""
    job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="1:1")
    job.write_text(job.read_text().replace('format = "usda"', 'format = "usda"\njaw = true'))
    out = tmp_path / "out"
    before = _usd_after_an_edit_redoes_the_usd_alone(job, out, 'fiducials = "', 'jaw_pivot = [0.5, -40, 60]\nfiducials = "')
    usd = out / "Jaw_lps" / "Jaw_lps.usda"
    c = read_skel(usd)
    assert c.jaw_pivot == (0.5, -40.0, 60.0) != before.jaw_pivot
    rig = Rig.load(out / "Jaw_lps" / "lps.rig.npz")
    pos = c.translations[:, 1 : 1 + rig.n_markers].astype(np.float64)
    fit = fit_jaw(rig, pos, c.jaw_markers, pivot=(0.5, -40.0, 60.0))
    assert_allclose(c.translations[:, -1], fit.pivot + fit.translation, rtol=0, atol=1e-3)
    assert "pivot (0.5, -40.0, 60.0) mm (given)" in (out / "report.md").read_text()


def test_the_jobs_usd_in_metres(tmp_path, samples_dir):
    """[output.usd] stage_units = "m": turning it on redoes the USD alone (and its texture), and the
    file is the mm one's face with every length in metres (metersPerUnit 1)."""
    job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="1:1")
    out = tmp_path / "out"
    usd = out / "Jaw_lps" / "Jaw_lps.usda"
    before = _usd_after_an_edit_redoes_the_usd_alone(job, out, 'format = "usda"', 'format = "usda"\nstage_units = "m"')
    assert read_skel(usd).meters_per_unit == 1.0 and validate_usd(usd) == []
    _, P = skinned_points(usd)
    assert_allclose(P * 1000.0, before.points, rtol=0, atol=1e-3)
    assert usd_summary(usd, validate=False)["meters_per_unit"] == 1.0


def test_blender_script_is_written_beside_the_usd_and_follows_it(tmp_path, samples_dir):
    """[output.usd] blender_script = true: <stem>_blender.py beside the USD, with the take's rate
    and range, kept by an up-to-date rerun, removed when turned off; turning it on or off writes
    or removes the script alone (the USD and its texture are kept, and a job without it keeps the
    keys it had); a value that is not true/false is refused before any unit."""
    job = _write_job(tmp_path, samples_dir, takes=("Jaw",), frames="1:1")
    out = tmp_path / "out"

    def run(*extra):
        return subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), *extra],
                              capture_output=True, text=True, timeout=300)

    assert run().returncode == 0
    usd = out / "Jaw_lps" / "Jaw_lps.usda"
    stamp = lambda: [(p.name, p.stat().st_mtime_ns) for p in sorted((out / "Jaw_lps").glob("Jaw_lps*.*"))]  # noqa: E731
    before = stamp()
    job.write_text(job.read_text().replace('format = "usda"', 'format = "usda"\nblender_script = true'))
    proc = run()
    assert proc.returncode == 0, proc.stderr
    py = out / "Jaw_lps" / "Jaw_lps_blender.py"
    assert "ok, 1 output written" in proc.stdout and stamp() == sorted(before + [(py.name, py.stat().st_mtime_ns)])
    text = py.read_text()
    assert "USD = 'Jaw_lps.usda'" in text and "RATE = 60.0" in text and "FRAME_START, FRAME_END = 1, 1590" in text
    assert f"USD_ABSOLUTE = {str(usd.resolve())!r}" in text
    compile(text, str(py), "exec")
    man = json.loads((out / "Jaw_lps" / "manifest.json").read_text())
    assert man["outputs"]["Jaw_lps/Jaw_lps_blender.py"]["kind"] == "blender_script"
    with_script = stamp()
    assert "up to date" in run().stdout and stamp() == with_script
    py.unlink()  # lost: written again, alone
    assert run().returncode == 0 and py.exists() and [x for x in stamp() if x[0] != py.name] == before
    job.write_text(job.read_text().replace("blender_script = true", "blender_script = false"))
    assert run().returncode == 0 and not py.exists() and stamp() == before
    job.write_text(job.read_text().replace("blender_script = false", 'blender_script = "yes"'))
    proc = run()
    assert proc.returncode == 2 and "output.usd.blender_script" in proc.stderr, proc.stderr


def test_a_unit_whose_head_markers_are_hidden_says_so(tmp_path, samples_dir):
    """Two of the four rigid markers hidden for 20 frames (longer than max_gap): those frames have
    no head pose, so every marker in them is NaN. The unit failed saying '20 frames have no visible
    marker after gap filling', though 39 markers were seen in each: it now names the rigid markers."""
    take = read_take(samples_dir / "animface" / "Nose.csv")
    pos = np.array(take.positions[:40])
    pos[10:30, [take.index("ForeHead_L"), take.index("ForeHead_R")]] = np.nan
    hidden = write_take(take.replace(positions=pos), tmp_path / "Hidden.csv")
    job = _write_job(tmp_path, samples_dir, takes=("Nose",), frames="1:1")
    job.write_text(job.read_text().replace(f'"{samples_dir / "animface" / "Nose.c3d"}"', f'"{hidden}"'))
    proc = subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(tmp_path / "out"),
                           "--jobs", "1"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    fail = [ln for ln in proc.stderr.splitlines() if ln.startswith("mimika run: unit Hidden_lps failed: ")]
    assert len(fail) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert fail[0].endswith("Hidden_lps: 20 frames have no head pose (first: file frame 11): fewer than 3 of the rigid "
                            "markers ['ForeHead_M', 'ForeHead_L', 'ForeHead_R', 'NoseTop'] seen there after gap "
                            "filling; raise cleanup.max_gap to fill their gaps, or add a rigid marker to the layout"), fail[0]
