"""Solve in jobs: ``shapes`` and ``[target.solve]`` on a target, ``[output] curves`` and
``shapes_usd``. The spec's one-line errors, the keys (the solve enters only its own outputs'),
and real runs: a 60-frame window of the AnimFace Jaw take onto the ICT face and its 53 shapes
(written as docs/solve.md's recipe writes them) beside the scanned head without shapes."""

from __future__ import annotations

import html
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mimika.engine import apply_transforms, fill_gaps
from mimika.engine.fiducials import find_fiducials
from mimika.engine.retarget import retarget
from mimika.engine.jaw import fit_jaw
from mimika.engine.solve import check_solve_options, shape_points, solve_shapes
from mimika.errors import RigError
from mimika.io import read_layout, read_mesh, read_shapes, read_take, write_take
from mimika.io.curves import read_curves
from mimika.io.fiducials import load_fiducial_template
from mimika.io.usd import read_skel, skinned_points, validate_usd
from mimika.job.spec import SOLVE_DEFAULTS, job_units, load_job
from mimika.job.unit import _common, plan_key, unit_inputs, unit_keys
from test_job_spec import _run_error

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))
from _rigdata import ict_face  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "samples"
LAYOUT = SAMPLES / "animface" / "animface41.layout.toml"
LPS = SAMPLES / "lee-perry-smith-head" / "LeePerrySmith.glb"
LPS_FID = SAMPLES / "lee-perry-smith-head" / "landmarks.json"
FIRST, N = 301, 60  # the window: the chin drops about 25 mm in it


@pytest.fixture(scope="module")
def ict(tmp_path_factory):
    """docs/solve.md's "Try it on the bundled ICT face" files, and a 60-frame window of Jaw."""
    d = tmp_path_factory.mktemp("ict")
    mesh, names, deltas = ict_face()  # the face region and its 53 shapes, as the recipe writes them
    mesh.export(d / "ict_face.ply")
    np.savez(d / "ict_face.shapes.npz", neutral=mesh.vertices, deltas=deltas, names=np.array(names))
    t = read_take(SAMPLES / "animface" / "Jaw.c3d")
    cut = slice(FIRST - 1, FIRST - 1 + N)
    res = None if t.residuals is None else t.residuals[cut]
    write_take(t.replace(positions=t.positions[cut], residuals=res, first_frame=FIRST), d / "Jaw.c3d")
    return d


def _job(d: Path, *, solve: str = "", output: str = "curves = true\nshapes_usd = true", lps: str = "",
         ict_extra: str = 'shapes = "ict_face.shapes.npz"', cleanup: str = "", name: str = "job.toml") -> Path:
    p = d / name
    p.write_text(f"""
[job]
takes = ["Jaw.c3d"]
layout = "{LAYOUT}"
{cleanup}
[[target]]
name = "ict"
mesh = "ict_face.ply"
units = "mm"
{ict_extra}
{solve}

[[target]]
name = "lps"
mesh = "{LPS}"
fiducials = "{LPS_FID}"
{lps}

[output]
take = true
{output}
""")
    return p




# ---------------------------------------------------------------------------- the spec
def test_shapes_solve_options_and_the_solve_outputs_parse(ict):
    job = load_job(_job(ict, solve="[target.solve]\nridge = 0.01\nsmooth = 2\nsparsity = 0.1\nbounds = [0, inf]"))
    ict_t, lps_t = job.targets
    assert ict_t.shapes == (ict / "ict_face.shapes.npz").resolve() and lps_t.shapes is None
    assert dict(ict_t.solve) == {"ridge": 0.01, "smooth": 2.0, "sparsity": 0.1, "lower": 0.0, "upper": float("inf")}
    assert lps_t.solve == SOLVE_DEFAULTS and dict(SOLVE_DEFAULTS) == {"ridge": 1e-3, "smooth": 1.0, "sparsity": 0.0,
                                                                      "lower": 0.0, "upper": 1.0}
    units = {u.name: u for u in job_units(job)}
    assert units["Jaw_ict"].path("curves") == "Jaw_ict/Jaw_ict.curves.csv"
    assert units["Jaw_ict"].path("shapes_usd") == "Jaw_ict/Jaw_ict.shapes.usdc"
    # a target without shapes: its units make neither
    assert units["Jaw_lps"].path("curves") is None and units["Jaw_lps"].path("shapes_usd") is None
    assert units["Jaw_lps"].path("take") == "Jaw_lps/Jaw_lps.retargeted.c3d"
    job = load_job(_job(ict, output='curves = "{target}/{take}.csv"\nshapes_usd = { path = "{unit}/s.usda", format = "usda" }'))
    u = job_units(job)[0]
    assert (u.path("curves"), u.path("shapes_usd")) == ("ict/Jaw.csv", "Jaw_ict/s.usda")
    u = job_units(load_job(_job(ict, output='shapes_usd = { format = "usdz" }')))[0]
    assert u.path("shapes_usd") == "Jaw_ict/Jaw_ict.shapes.usdz" and u.path("curves") is None


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"solve": "[target.solve]\nridge = 0"}, "target[0].solve.ridge must be a finite number > 0, got 0"),
        ({"solve": "[target.solve]\nridge = inf"}, "target[0].solve.ridge must be a finite number > 0, got inf"),
        ({"solve": "[target.solve]\nsmooth = -1"}, "target[0].solve.smooth must be a finite number >= 0, got -1"),
        ({"solve": "[target.solve]\nsparsity = nan"}, "target[0].solve.sparsity must be a finite number >= 0, got nan"),
        ({"solve": '[target.solve]\nsmooth = "lots"'}, "target[0].solve.smooth: expected an integer or a number, got a string"),
        ({"solve": "[target.solve]\nridge = true"}, "target[0].solve.ridge: expected an integer or a number, got a boolean"),
        ({"solve": "[target.solve]\nbounds = [1e300, inf]"}, "the weight bounds must allow a weight within 1e+06 of 0"),
        ({"solve": "[target.solve]\nshape_bounds = { jawOpen = [1e30, inf] }"}, "target[0].solve.shape_bounds: shape bounds "
         "'jawOpen' must allow a weight within 1e+06 of 0"),
        ({"solve": "[target.solve]\nbounds = [1, 0]"}, "lower < upper, got target[0].solve.bounds lo 1, target[0].solve.bounds hi 0"),
        ({"solve": "[target.solve]\nbounds = [0]"}, "target[0].solve.bounds: expected [lo, hi]"),
        ({"solve": "[target.solve]\nbounds = \"0:1\""}, "target[0].solve.bounds: expected [lo, hi] (numbers, -inf and inf "
         "allowed), got a string"),
        ({"solve": "[target.solve]\nbounds = [nan, 1]"}, "target[0].solve.bounds lo must be a number (or +-inf), got nan"),
        ({"solve": "[target.solve]\nbounds = [0, \"1\"]"}, "target[0].solve.bounds hi must be a number (or +-inf), got '1'"),
        ({"solve": "[target.solve]\nsparsity = 0.1\nbounds = [-1, 1]"}, "target[0].solve.sparsity (an L1 term on the "
         "weights) needs lower >= 0, got target[0].solve.bounds lo -1"),
        ({"solve": "[target.solve]\nlambda = 1"}, "target[0].solve.lambda: unknown key (expected one of ['bounds', "
         "'calibrate_frame', 'exclude', 'exclusive', 'marker_weights', 'ridge', 'shape_bounds', 'shape_ridge', 'smooth', 'sparsity'])"),
        ({"solve": "[target.solve]\nshape_ridge = { jawOpen = 0 }"}, "target[0].solve.shape_ridge.jawOpen must be a "
         "finite number > 0, got 0"),
        ({"solve": "[target.solve]\nshape_ridge = { \"jaw_*\" = 0.1 }"}, "target[0].solve.shape_ridge: shape ridge "
         "pattern 'jaw_*' matches none of the 53 shapes"),
        ({"solve": "[target.solve]\nexclusive = [\"jawLeft\", \"jawRight\"]"}, "target[0].solve.exclusive: expected an "
         "array of groups of two or more shape names or patterns ([[\"jawLeft\", \"jawRight\"]]), got 'jawLeft' as a group"),
        ({"solve": "[target.solve]\nexclusive = [[\"jawLeft\"]]"}, "target[0].solve.exclusive: expected an array of groups "
         "of two or more"),
        ({"solve": "[target.solve]\nexclusive = [[\"jawLeft\", \"jawRigth\"]]"}, "target[0].solve.exclusive: exclusive "
         "pattern 'jawRigth' matches none of the 53 shapes"),
        ({"solve": "[target.solve]\nexclusive = [[\"jawLeft\", \"jawOpen\"]]\nshape_bounds = { jawOpen = [0.1, 1] }"},
         "target[0].solve.exclusive: exclusive shapes must be allowed weight 0 (the losers of a frame are held there), got "
         "'jawOpen' bounded 0.1:1"),
        ({"solve": "[target.solve]\nexclusive = [[\"jawLeft\", \"jawRight\"]]\nbounds = [0.05, 1]"},
         "target[0].solve.exclusive: exclusive shapes must be allowed weight 0 (the losers of a frame are held there), got "
         "'jawLeft' bounded 0.05:1"),
        ({"solve": "[target.solve]\nshape_bounds = { jawOpen = [1, 0] }"}, "target[0].solve.shape_bounds.jawOpen: expected "
         "[lo, hi] with lo < hi (numbers, -inf and inf allowed), got [1, 0]"),
        ({"solve": "[target.solve]\nshape_bounds = { jawOpen = [0, true] }"}, "target[0].solve.shape_bounds.jawOpen: expected [lo, hi]"),
        ({"solve": "[target.solve]\nshape_bounds = [0, 1]"}, "target[0].solve.shape_bounds: expected a table of shape name"),
        ({"solve": "[target.solve]\nshape_bounds = { \"jaw_*\" = [0, 1] }"}, "target[0].solve.shape_bounds: shape bounds "
         "pattern 'jaw_*' matches none of the 53 shapes"),
        ({"solve": "[target.solve]\nsparsity = 0.1\nshape_bounds = { jawLeft = [-1, 1] }"}, "target[0].solve.shape_bounds: "
         "sparsity (an L1 term on the weights) needs every lower bound >= 0, got 'jawLeft' below 0"),
        ({"solve": "[target.solve]\nmarker_weights = { Chin = -1 }"}, "target[0].solve.marker_weights.Chin must be a "
         "finite number >= 0, got -1"),
        ({"solve": "[target.solve]\nmarker_weights = { Chin = 1e-320 }"}, "target[0].solve.marker_weights.Chin must be "
         "0 or from 1e-12 to 1e+12, got 1e-320"),
        ({"solve": "[target.solve]\nshape_ridge = { jawOpen = 1e300 }"}, "target[0].solve.shape_ridge.jawOpen must be "
         "from 1e-12 to 1e+12, got 1e+300"),
        ({"solve": "[target.solve]\nmarker_weights = { \"Nope*\" = 1 }"}, "target[0].solve.marker_weights: marker weight "
         "pattern 'Nope*' matches none of the rig's 41 markers"),
        ({"solve": "[target.solve]\nexclude = \"eyeLook*\""}, "target[0].solve.exclude: expected an array of shape names"),
        ({"solve": "[target.solve]\nexclude = [1]"}, "target[0].solve.exclude: expected an array of shape names or patterns"),
        ({"solve": "[target.solve]\nexclude = [\"eyelook*\"]"}, "target[0].solve.exclude: exclude pattern 'eyelook*' "
         "matches none of the 53 shapes"),
        ({"solve": "solve = 3"}, "target[0].solve: expected a table of solve options"),
        # the calibration: frames of the take (the window is 301:360), a pair first <= last, takes by name
        ({"solve": "[target.solve]\ncalibrate_frame = 1"}, "target[0].solve.calibrate_frame: expected file frame numbers "
         "of Jaw.c3d in 301:360, got 1"),
        ({"solve": "[target.solve]\ncalibrate_frame = [355, 361]"}, "target[0].solve.calibrate_frame: expected file frame "
         "numbers of Jaw.c3d in 301:360, got 355:361"),
        ({"solve": "[target.solve]\ncalibrate_frame = { Jaw = 300 }"}, "target[0].solve.calibrate_frame.Jaw: expected "
         "file frame numbers of Jaw.c3d in 301:360, got 300"),
        ({"solve": "[target.solve]\ncalibrate_frame = [310, 301]"}, "target[0].solve.calibrate_frame: expected a file "
         "frame number or [first, last] (integers, first <= last), got an array [310, 301]"),
        ({"solve": "[target.solve]\ncalibrate_frame = [301, 305, 310]"}, "target[0].solve.calibrate_frame: expected a "
         "file frame number or [first, last]"),
        ({"solve": "[target.solve]\ncalibrate_frame = { Jaw = 301.5 }"}, "target[0].solve.calibrate_frame.Jaw: expected "
         "a file frame number or [first, last] (integers, first <= last), got a number 301.5"),
        ({"solve": "[target.solve]\ncalibrate_frame = true"}, "target[0].solve.calibrate_frame: expected a file frame "
         "number, [first, last], or a table of them by take, got a boolean"),
        ({"solve": "[target.solve]\ncalibrate_frame = \"301\""}, "target[0].solve.calibrate_frame: expected a file "
         "frame number, [first, last], or a table of them by take, got a string"),
        ({"solve": "[target.solve]\ncalibrate_frame = { Cheeks = 301 }"}, "target[0].solve.calibrate_frame.Cheeks: "
         "expected the name of one of the job's takes (Jaw), got 'Cheeks'"),
        ({"ict_extra": "[target.solve]\nsmooth = 1"}, "target[0].solve: expected shapes beside it (the blendshape rig to "
         "solve onto), got solve alone"),
        ({"ict_extra": 'shapes = "ict_face.shapes.npz"\npreprocess = true'}, "target[0].shapes: expected preprocess = false "
         "beside it"),
        ({"ict_extra": 'shapes = "none.npz"'}, "target[0].shapes: expected an existing file, got 'none.npz'"),
        ({"ict_extra": "shapes = 1"}, "target[0].shapes: expected a blendshape-rig .npz path, got an integer 1"),
        ({"ict_extra": 'shapes = "garbage.npz"'}, "target[0].shapes: "),
        ({"ict_extra": ""}, "output.curves: expected a [[target]] with shapes (the blendshape rig to solve onto), got none"),
        ({"ict_extra": "", "output": "shapes_usd = true"}, "output.shapes_usd: expected a [[target]] with shapes"),
        ({"output": ""}, "target[0].shapes: expected [output] curves or shapes_usd to solve onto them, got neither"),
        ({"output": 'curves = "{unit}/c.txt"'}, "output.curves: expected a path ending in .csv, got '{unit}/c.txt'"),
        ({"output": "curves = 1"}, "output.curves: expected true, false or a .csv path, got an integer 1"),
        ({"output": 'curves = "c.csv"', "lps": 'shapes = "ict_face.shapes.npz"'}, "output.curves: expected a distinct "
         "path per unit"),
        ({"output": 'shapes_usd = { format = "fbx" }'}, "output.shapes_usd.format: expected one of usd, usda, usdc, usdz"),
        ({"output": 'shapes_usd = { path = "{unit}/s.usda", format = "usdc" }'}, "output.shapes_usd.format: expected the "
         "suffix of output.shapes_usd.path ('{unit}/s.usda') or no format, got 'usdc'"),
        ({"output": 'shapes_usd = { points = true }'}, "output.shapes_usd.points: unknown key"),
        ({"output": 'shapes_usd = { path = "{unit}/x.usdc" }\nusd = { path = "{unit}/x.usda" }'},
         "output.shapes_usd.path: expected a path whose texture ('Jaw_ict/x_basecolor.png') is no other output"),
        # the two USDs' Blender scripts would be one file (a .usdz has no texture to clash first)
        ({"output": 'shapes_usd = { path = "{unit}/x.usdc", blender_script = true }\n'
                    'usd = { path = "{unit}/x.usdz", blender_script = true }'},
         "output.shapes_usd.path: expected a path whose Blender script ('Jaw_ict/x_blender.py') is no other output"),
        ({"output": 'shapes_usd = { path = "{unit}/x.usdz", blender_script = true }\n'
                    'usd = { path = "{unit}/x.usda", blender_script = true }'},
         "output.shapes_usd.path: expected a path whose Blender script ('Jaw_ict/x_blender.py') is no other output"),
        # the shapes of another mesh (the ICT face's on the scanned head), before any unit
        ({"lps": 'shapes = "ict_face.shapes.npz"'}, "target[1].shapes: expected the shapes of the target mesh's"),
    ],
)
def test_bad_solve_keys_are_one_line_exit_2(capsys, ict, tmp_path, kw, needle):
    (ict / "garbage.npz").write_bytes(b"not an archive")
    line = _run_error(capsys, tmp_path, _job(ict, name="bad.toml", **kw))
    assert needle in line, line


def test_the_options_are_refused_as_solve_shapes_refuses_them(capsys, ict, tmp_path):
    """Parity with the engine: what the job refuses, solve_shapes refuses, and what it accepts
    solve_shapes accepts (the job checks before any work what the unit would fail on)."""
    cases = [("ridge = 1e-9", True), ("ridge = -1", False), ("smooth = 0", True), ("smooth = inf", False),
             ("sparsity = 0.5", True), ("bounds = [-inf, inf]", True), ("bounds = [-1, 1]\nsparsity = 1", False),
             ("bounds = [0.5, 0.5]", False), ("bounds = [-2, -1]", True), ("ridge = 0.0", False),
             ("ridge = 1e-12", True), ("ridge = 1e12", True), ("smooth = 1e12", True), ("sparsity = 1e12", True),
             ("ridge = 1e-320", False), ("ridge = 1e300", False), ("smooth = 1e300", False), ("sparsity = 1e300", False)]
    for text, ok in cases:
        opts = dict(x.split(" = ") for x in text.split("\n"))
        kw = {k: float(v) for k, v in opts.items() if k != "bounds"}
        if "bounds" in opts:
            kw["lower"], kw["upper"] = (float(x) for x in opts["bounds"].strip("[]").split(","))
        try:
            check_solve_options(**kw)
            engine_ok = True
        except RigError:
            engine_ok = False
        assert engine_ok == ok, text
        job = _job(ict, name="parity.toml", solve="[target.solve]\n" + text)
        if ok:
            assert dict(load_job(job).targets[0].solve)["lower"] == kw.get("lower", 0.0)
        else:
            _run_error(capsys, tmp_path, job)


def test_the_solve_enters_only_its_own_outputs_keys(ict):
    """Existing jobs keep their keys: a target without shapes, in a job with a solve, has the plan
    and keys of the same job without one; the ICT unit's other outputs keep theirs; restating the
    defaults changes nothing; smooth or the shapes file's content change the solve's keys only."""
    def unit(**kw):
        u = job_units(load_job(_job(ict, name="keys.toml", **kw)))
        return {x.name: x for x in u}

    def keys(u):
        return unit_keys(u, unit_inputs(u))

    plain = unit(ict_extra="", output="")
    solved = unit()
    for name in ("Jaw_ict", "Jaw_lps"):
        k0, k1 = keys(plain[name]), keys(solved[name])
        assert set(k0) == {"common", "rig", "take", "usd", "frame", "movie", "plot"}
        assert {k: v for k, v in k1.items() if k in k0} == k0
    assert plan_key(solved["Jaw_lps"], unit_inputs(solved["Jaw_lps"])) == plan_key(plain["Jaw_lps"], unit_inputs(plain["Jaw_lps"]))
    assert "curves" not in keys(solved["Jaw_lps"]) and {"curves", "shapes_usd"} <= set(keys(solved["Jaw_ict"]))
    # the shapes file is an input of the manifest, but not of _common (the other outputs' keys)
    ins = unit_inputs(solved["Jaw_ict"])
    assert "shapes" in ins and "shapes" not in _common(solved["Jaw_ict"], ins)["inputs"]
    assert "shapes" not in unit_inputs(solved["Jaw_lps"])
    same = unit(solve="[target.solve]\nridge = 0.001\nsmooth = 1\nsparsity = 0\nbounds = [0, 1]")
    assert keys(same["Jaw_ict"]) == keys(solved["Jaw_ict"])
    assert plan_key(same["Jaw_ict"], unit_inputs(same["Jaw_ict"])) == plan_key(solved["Jaw_ict"], unit_inputs(solved["Jaw_ict"]))
    smooth = keys(unit(solve="[target.solve]\nsmooth = 0")["Jaw_ict"])
    base = keys(solved["Jaw_ict"])
    assert [k for k in base if base[k] != smooth[k]] == ["curves", "shapes_usd"]
    ex = keys(unit(solve="[target.solve]\nexclude = [\"eyeLook*\"]")["Jaw_ict"])
    assert [k for k in base if base[k] != ex[k]] == ["curves", "shapes_usd"]
    mw = keys(unit(solve="[target.solve]\nmarker_weights = { \"Chin*\" = 0.5 }")["Jaw_ict"])
    assert [k for k in base if base[k] != mw[k]] == ["curves", "shapes_usd"]
    sb = keys(unit(solve="[target.solve]\nshape_bounds = { jawLeft = [-1, 1] }")["Jaw_ict"])
    assert [k for k in base if base[k] != sb[k]] == ["curves", "shapes_usd"]
    xg = keys(unit(solve="[target.solve]\nexclusive = [[\"jawLeft\", \"jawRight\"]]")["Jaw_ict"])
    assert [k for k in base if base[k] != xg[k]] == ["curves", "shapes_usd"]
    sr = keys(unit(solve="[target.solve]\nshape_ridge = { \"cheekPuff_*\" = 0.05 }")["Jaw_ict"])
    assert [k for k in base if base[k] != sr[k]] == ["curves", "shapes_usd"]
    # a calibration: the solve's keys; a take's entry of the table keys as the value for every take,
    # and a table that leaves the take out (empty here) as none
    cal = unit(solve="[target.solve]\ncalibrate_frame = [301, 305]")["Jaw_ict"]
    assert cal.target.calibrate_frame_of(cal.take) == (301, 305)
    assert [k for k in base if base[k] != keys(cal)[k]] == ["curves", "shapes_usd"]
    by_take = unit(solve="[target.solve]\ncalibrate_frame = { Jaw = [301, 305] }")["Jaw_ict"]
    assert by_take.target.calibrate_frame_of(by_take.take) == (301, 305) and keys(by_take) == keys(cal)
    assert keys(unit(solve="[target.solve]\ncalibrate_frame = {}")["Jaw_ict"]) == base
    assert unit(solve="[target.solve]\ncalibrate_frame = 303")["Jaw_ict"].target.calibrate_frame_of(cal.take) == 303
    z = dict(np.load(ict / "ict_face.shapes.npz"))
    z["deltas"] = z["deltas"] * 0.5
    np.savez(ict / "half.shapes.npz", **z)
    half = keys(unit(ict_extra='shapes = "half.shapes.npz"')["Jaw_ict"])
    assert [k for k in base if base[k] != half[k]] == ["curves", "shapes_usd"]
    # the same content under another name solves the same: the key hashes content, not the path
    (ict / "copy.shapes.npz").write_bytes((ict / "ict_face.shapes.npz").read_bytes())
    assert keys(unit(ict_extra='shapes = "copy.shapes.npz"')["Jaw_ict"]) == base


# ---------------------------------------------------------------------------- real runs
def _mimika(job: Path, out: Path, *args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mimika", "run", str(job), "--output", str(out), *args],
                          capture_output=True, text=True, timeout=300)


def _engine_curves(ict: Path, **solve):
    """The Jaw_ict unit's take and solve, by the engine: fill gaps, retarget through the fiducials
    found on the face (as the unit does without a fiducials file), solve onto the shapes."""
    layout = read_layout(LAYOUT)
    mesh = read_mesh(ict / "ict_face.ply", units="mm")
    fid = find_fiducials(mesh, template=load_fiducial_template())
    res = retarget(fill_gaps(read_take(ict / "Jaw.c3d"), layout), layout, mesh, target_fiducials=fid)
    shapes = read_shapes(ict / "ict_face.shapes.npz")
    return res, shapes, solve_shapes(res.rig, shapes, res.take, **solve)


@pytest.mark.gl
@pytest.mark.slow
def test_a_job_solves_onto_the_targets_shapes_and_a_smooth_change_redoes_only_the_solve(ict, tmp_path):
    out = tmp_path / "out"
    job = _job(ict, solve="[target.solve]\nsmooth = 0.5\nexclude = [\"eyeLook*\"]\nmarker_weights = { \"Chin*\" = 0.5 }\n"
                          "shape_bounds = { jawLeft = [-1, 1], \"mouthSmile_*\" = [0, 0.5] }\n"
                          "shape_ridge = { \"cheekPuff_*\" = 0.05 }\n"
                          "exclusive = [[\"jawLeft\", \"jawRight\"], [\"mouthLeft\", \"mouthRight\"]]")
    proc = _mimika(job, out, "--jobs", "2")
    assert proc.returncode == 0, proc.stderr
    u = out / "Jaw_ict"
    curves = read_curves(u / "Jaw_ict.curves.csv")
    res, shapes, want = _engine_curves(ict, smooth=0.5, exclude=["eyeLook*"], marker_weights={"Chin*": 0.5},
                                       shape_bounds={"jawLeft": (-1, 1), "mouthSmile_*": (0, 0.5)},
                                       shape_ridge={"cheekPuff_*": 0.05},
                                       exclusive=[["jawLeft", "jawRight"], ["mouthLeft", "mouthRight"]])
    assert curves.names == shapes.names and curves.first_frame == FIRST and curves.rate == 60.0 and curves.n_frames == N
    assert_allclose(curves.weights, want.weights, atol=1e-6)  # the CSV's 6 decimals
    assert_allclose(curves.residual, want.residual, atol=1e-4)
    assert (curves.visible == want.visible).all()
    # jawOpen opens with the chin in this window (smoothing applied: the engine without it differs)
    jaw = curves.weights[:, curves.names.index("jawOpen")]
    assert jaw[-1] > jaw[0] + 0.3
    unsmoothed = solve_shapes(res.rig, shapes, res.take, smooth=0.0)
    assert np.abs(unsmoothed.weights - curves.weights).max() > 1e-3
    usd = u / "Jaw_ict.shapes.usdc"
    assert validate_usd(usd) == []
    times, pts = skinned_points(usd)
    assert_allclose(times, np.arange(FIRST, FIRST + N))
    assert_allclose(pts, shape_points(shapes, want.weights), atol=2e-3)  # head space: stabilize = true
    # the target without shapes: no solve outputs, and the report says why
    assert not list((out / "Jaw_lps").glob("*.csv")) and not list((out / "Jaw_lps").glob("*shapes*"))
    man = json.loads((u / "manifest.json").read_text())
    assert {e["kind"] for e in man["outputs"].values()} >= {"curves", "shapes_usd"}
    assert man["inputs"]["shapes"]["path"] == str((ict / "ict_face.shapes.npz").resolve())
    sv = man["summary"]["solve"]
    r = want.residual
    assert sv["frames"] == sv["solved_frames"] == N and sv["shapes"] == 53
    assert sv["reweighted"] == len(want.parameters["marker_weights"]) >= 3 and sv["excluded"] == 8 and sv["own_bounds"] == 3
    assert sv["exclusive"] == 2 and sv["exclusive_held"] == want.solver["exclusive_held"] > 0
    assert sv["own_ridge"] == 2 and want.parameters["shape_ridge"] == {"cheekPuff_L": 0.05, "cheekPuff_R": 0.05}
    for g in (["jawLeft", "jawRight"], ["mouthLeft", "mouthRight"]):
        assert ((curves.weights[:, [curves.names.index(n) for n in g]] != 0).sum(axis=1) <= 1).all()
    assert sv["residual_rms_mm"] == pytest.approx(np.sqrt(np.mean(r ** 2)), abs=1e-4)
    assert sv["worst_frame"] == FIRST + int(np.argmax(r)) and sv["worst_mm"] == pytest.approx(r.max(), abs=1e-4)
    assert sv["active_per_frame"] == pytest.approx((np.abs(want.weights) > 1e-3).sum(axis=1).mean(), abs=0.01)
    md, page = (out / "report.md").read_text(), (out / "report.html").read_text()
    line = (f"solved {N} of {N} frames onto 53 shapes of `ict_face.shapes.npz` (ridge 0.001, smooth 0.5, sparsity 0, "
            f"bounds 0:1, 8 excluded at 0, {len(want.parameters['marker_weights'])} markers reweighted, 3 with own bounds, 2 with own ridge, 2 exclusive groups holding "
            f"{sv['exclusive_held']} weights at 0): marker residual RMS {sv['residual_rms_mm']:.3f} mm, worst {sv['worst_mm']:.3f} mm at frame "
            f"{sv['worst_frame']}; {sv['active_per_frame']:.1f} shapes active per frame (|w| > 0.001)")
    assert f"- {line}" in md
    assert html.escape(line).replace("`ict_face.shapes.npz`", "<code>ict_face.shapes.npz</code>") in page
    assert "not solved: target lps has no shapes" in md and "not solved: target lps has no shapes" in page
    assert "[Jaw_ict/Jaw_ict.curves.csv](Jaw_ict/Jaw_ict.curves.csv)" in md
    # a rerun is up to date, and --list says so
    assert _mimika(job, out, "--list").stdout.split("\n")[:2] == ["Jaw_ict  up to date", "Jaw_lps  up to date"]
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file() and not p.name.startswith("report.")}
    proc = _mimika(job, out)
    assert proc.returncode == 0 and "Jaw_ict: up to date" in proc.stdout and "Jaw_lps: up to date" in proc.stdout
    # smooth = 1: the curves and the blend-shape USD only are redone; the other unit is up to date
    job = _job(ict, solve="[target.solve]\nsmooth = 1.0")
    proc = _mimika(job, out)
    assert proc.returncode == 0, proc.stderr
    assert "Jaw_lps: up to date" in proc.stdout
    assert re.search(r"^Jaw_ict: ok, 2 outputs written, \d+ kept", proc.stdout, re.M), proc.stdout
    changed = {p.name for p, t in mtimes.items() if p.stat().st_mtime_ns != t}
    assert changed == {"Jaw_ict.curves.csv", "Jaw_ict.shapes.usdc", "manifest.json"}
    assert_allclose(read_curves(u / "Jaw_ict.curves.csv").weights, _engine_curves(ict, smooth=1.0)[2].weights, atol=1e-6)
    assert "smooth 1," in (out / "report.md").read_text()


@pytest.mark.slow
def test_a_jaw_joint_in_the_jobs_blend_shape_usd(ict, tmp_path, capsys):
    """[output.shapes_usd] jaw = true: the blend-shape USD gets the jaw joint (the layout's jaw
    group, fitted on the unit's head-space take); it enters that output's key alone; a bad value
    is one line before any unit."""
    out = tmp_path / "out"
    job = _job(ict, output="shapes_usd = { jaw = true }")
    u = job_units(load_job(job))[0]
    plain = job_units(load_job(_job(ict, output="shapes_usd = true", name="plain.toml")))[0]
    k, k0 = unit_keys(u, unit_inputs(u)), unit_keys(plain, unit_inputs(plain))
    assert [x for x in k if k[x] != k0[x]] == ["shapes_usd"]
    proc = _mimika(job, out)
    assert proc.returncode == 0, proc.stderr
    c = read_skel(out / "Jaw_ict" / "Jaw_ict.shapes.usdc")
    assert c.joints == ("head", "head/jaw") and c.jaw_markers == ("Chin", "Chin_R1", "Chin_R2", "Chin_L1", "Chin_L2")
    res, _, _ = _engine_curves(ict)
    fit = fit_jaw(res.rig, res.take, c.jaw_markers)
    assert_allclose(c.translations[:, 1], fit.pivot + fit.translation, rtol=0, atol=1e-3)
    assert "- blend-shape USD jaw joint from 5 markers: pivot (" in (out / "report.md").read_text()
    (tmp_path / "bad").mkdir()
    line = _run_error(capsys, tmp_path / "bad", _job(ict, output="shapes_usd = { jaw = [\"Chin\"] }", name="bad.toml"))
    assert "output.shapes_usd.jaw: expected true (the layout's jaw group) or an array of three or more distinct" in line


def test_the_jobs_blend_shape_usd_in_other_units(ict, tmp_path, capsys):
    """[output.shapes_usd] stage_units = "cm": the unit's blend-shape USD with its lengths in cm
    (the same face as the engine's solve, scaled by metersPerUnit); it enters that output's key
    alone; a bad value is one line before any unit."""
    out = tmp_path / "out"
    job = _job(ict, output='shapes_usd = { stage_units = "cm" }')
    u = job_units(load_job(job))[0]
    plain = job_units(load_job(_job(ict, output="shapes_usd = true", name="plain.toml")))[0]
    k, k0 = unit_keys(u, unit_inputs(u)), unit_keys(plain, unit_inputs(plain))
    assert [x for x in k if k[x] != k0[x]] == ["shapes_usd"] and plan_key(u, unit_inputs(u)) != plan_key(plain, unit_inputs(plain))
    proc = _mimika(job, out)
    assert proc.returncode == 0, proc.stderr
    usd = out / "Jaw_ict" / "Jaw_ict.shapes.usdc"
    assert read_skel(usd).meters_per_unit == 0.01 and validate_usd(usd) == []
    _, shapes, want = _engine_curves(ict)
    _, pts = skinned_points(usd)
    assert_allclose(pts * 10.0, shape_points(shapes, want.weights), atol=2e-3)  # head space: stabilize = true
    (tmp_path / "bad").mkdir()
    line = _run_error(capsys, tmp_path / "bad", _job(ict, output='shapes_usd = { stage_units = "ft" }', name="bad.toml"))
    assert line.endswith('output.shapes_usd.stage_units: expected "mm", "cm" or "m", got \'ft\'')


@pytest.mark.slow
def test_a_job_calibrates_the_solve_on_a_neutral_hold(ict, tmp_path):
    """calibrate_frame: the unit's curves are solve_shapes(neutral=) of its retargeted take, the
    report says where the neutral sat, and a change redoes the curves alone."""
    out = tmp_path / "out"
    job = _job(ict, solve="[target.solve]\ncalibrate_frame = { Jaw = [301, 305] }", output="curves = true")
    proc = _mimika(job, out, "--jobs", "2")
    assert proc.returncode == 0, proc.stderr
    curves = read_curves(out / "Jaw_ict" / "Jaw_ict.curves.csv")
    res, _, want = _engine_curves(ict, neutral=(301, 305))
    assert_allclose(curves.weights, want.weights, atol=1e-6)  # the CSV's 6 decimals
    assert np.abs(want.weights - _engine_curves(ict)[2].weights).max() > 1e-3  # it is not the plain solve
    cal = want.parameters["calibration"]
    sv = json.loads((out / "Jaw_ict" / "manifest.json").read_text())["summary"]["solve"]
    got = sv["calibration"]
    assert got["frame"] == [301, 305] and got["offset_max_marker"] == cal["offset_max_marker"]
    assert_allclose([got["offset_rms_mm"], got["offset_max_mm"]], [cal["offset_rms_mm"], cal["offset_max_mm"]],
                    atol=1e-6)  # the manifest keeps 6 decimals
    said = (f"calibrated on frames 301:305: its markers sit {cal['offset_rms_mm']:.2f} mm RMS from the rig's rest "
            f"(largest {cal['offset_max_mm']:.2f} mm, {cal['offset_max_marker']})")
    assert f"shapes active per frame (|w| > 0.001); {said}" in (out / "report.md").read_text()
    before = (out / "Jaw_ict" / "Jaw_ict.retargeted.c3d").stat().st_mtime_ns
    proc = _mimika(_job(ict, solve="[target.solve]\ncalibrate_frame = 301", output="curves = true"), out)
    assert proc.returncode == 0 and "Jaw_lps: up to date" in proc.stdout, proc.stderr
    assert re.search(r"^Jaw_ict: ok, 1 output written, \d+ kept", proc.stdout, re.M), proc.stdout
    assert (out / "Jaw_ict" / "Jaw_ict.retargeted.c3d").stat().st_mtime_ns == before
    assert_allclose(read_curves(out / "Jaw_ict" / "Jaw_ict.curves.csv").weights,
                    solve_shapes(res.rig, read_shapes(ict / "ict_face.shapes.npz"), res.take, neutral=301).weights, atol=1e-6)


@pytest.mark.gl
@pytest.mark.slow
def test_head_motion_on_the_joint_without_stabilising_and_the_scans_texture_beside(ict, tmp_path):
    """cleanup.stabilize = false: the blend-shape USD carries the head motion on its joint (as
    [output.usd] does); a textured target (the scanned head, given shapes of its own) gets its
    UVs and texture, the texture beside the file as part of that output."""
    lps_mesh = read_mesh(LPS)
    v = np.asarray(lps_mesh.vertices, dtype=np.float64)
    c = v.mean(axis=0)
    bumps = [np.exp(-np.sum((v - (c + off)) ** 2, axis=1) / (2 * 25.0 ** 2)) for off in ([0, -40, 60], [30, 20, 60])]
    deltas = np.stack([4.0 * b[:, None] * np.array(d) for b, d in zip(bumps, ([0, -1, 0], [1, 0, 0]))])
    np.savez(ict / "lps.shapes.npz", neutral=v, deltas=deltas, names=np.array(["chinDown", "cheekOut"]))
    out = tmp_path / "out"
    job = _job(ict, lps='shapes = "lps.shapes.npz"', output="shapes_usd = true", cleanup="[cleanup]\nstabilize = false")
    proc = _mimika(job, out, "--jobs", "2")
    assert proc.returncode == 0, proc.stderr
    res, shapes, want = _engine_curves(ict)
    usd = out / "Jaw_ict" / "Jaw_ict.shapes.usdc"
    assert validate_usd(usd) == []
    _, pts = skinned_points(usd)
    assert_allclose(pts, apply_transforms(shape_points(shapes, want.weights), res.head_transforms), atol=2e-3)
    assert not list((out / "Jaw_ict").glob("*.csv"))  # no curves asked for
    lu = out / "Jaw_lps"
    assert validate_usd(lu / "Jaw_lps.shapes.usdc") == []
    man = json.loads((lu / "manifest.json").read_text())
    tex = "Jaw_lps/Jaw_lps.shapes_basecolor.png"
    assert (out / tex).is_file() and man["outputs"][tex]["kind"] == "texture"
    assert man["outputs"][tex]["key"] == man["outputs"]["Jaw_lps/Jaw_lps.shapes.usdc"]["key"]
    assert re.search(r"solved 60 of 60 frames onto 2 shapes of `lps.shapes.npz`", (out / "report.md").read_text())
    # the texture is part of the output: deleting it redoes that USD (and only it)
    (out / tex).unlink()
    proc = _mimika(job, out)
    assert proc.returncode == 0 and "Jaw_ict: up to date" in proc.stdout
    assert re.search(r"^Jaw_lps: ok, 2 outputs written", proc.stdout, re.M), proc.stdout
    assert (out / tex).is_file()


def test_a_blender_script_beside_the_blend_shape_usd(ict, tmp_path):
    """[output.shapes_usd] blender_script = true: <stem>_blender.py beside the blend-shape USD
    (as [output.usd] has it), with the take's rate and range; the USD's keys are the same with it
    or without it, so turning it on writes the script alone; a target without shapes gets none; a
    value that is not true/false is refused before any unit."""
    out = tmp_path / "out"
    plain = _job(ict, output="shapes_usd = true", name="plain.toml")
    job = _job(ict, output="shapes_usd = { blender_script = true }", name="script.toml")
    for name, u in zip(("Jaw_ict", "Jaw_lps"), job_units(load_job(job))):
        p = next(x for x in job_units(load_job(plain)) if x.name == name)
        k0, k1 = unit_keys(p, unit_inputs(p)), unit_keys(u, unit_inputs(u))
        assert {k: v for k, v in k1.items() if k in k0} == k0
        assert set(k1) - set(k0) == ({"shapes_blender_script"} if name == "Jaw_ict" else set())
    assert _mimika(plain, out).returncode == 0
    usd = out / "Jaw_ict" / "Jaw_ict.shapes.usdc"
    before = usd.stat().st_mtime_ns
    proc = _mimika(job, out)
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"^Jaw_ict: ok, 1 output written, \d+ kept", proc.stdout, re.M) and "Jaw_lps: up to date" in proc.stdout
    py = out / "Jaw_ict" / "Jaw_ict.shapes_blender.py"
    text = py.read_text()
    assert "USD = 'Jaw_ict.shapes.usdc'" in text and "RATE = 60.0" in text
    assert f"FRAME_START, FRAME_END = {FIRST}, {FIRST + N - 1}" in text
    compile(text, str(py), "exec")
    times, _ = skinned_points(usd)
    assert (times[0], times[-1]) == (FIRST, FIRST + N - 1)  # the range the script sets is the file's
    assert usd.stat().st_mtime_ns == before and not list((out / "Jaw_lps").glob("*.py"))
    man = json.loads((out / "Jaw_ict" / "manifest.json").read_text())
    assert man["outputs"]["Jaw_ict/Jaw_ict.shapes_blender.py"]["kind"] == "blender_script"
    assert "Jaw_ict: up to date" in _mimika(job, out).stdout
    assert _mimika(plain, out).returncode == 0 and not py.exists() and usd.stat().st_mtime_ns == before
    bad = _job(ict, output='shapes_usd = { blender_script = 1 }', name="bad.toml")
    proc = _mimika(bad, out)
    assert proc.returncode == 2 and "output.shapes_usd.blender_script" in proc.stderr, proc.stderr
