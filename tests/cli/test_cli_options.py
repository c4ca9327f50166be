"""CLI options that change the result, each checked against the engine call it stands for.

Every test here runs the real command on real data and compares its output with what the
documented engine function gives for the same setting, and with the default (so an option the
CLI silently dropped would fail: the two differ).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "render"))
from _rigdata import ict_face, ict_markers  # noqa: E402
from scene import jaw_scene  # noqa: E402

import mimika  # noqa: E402
from mimika.cli import build_parser, main  # noqa: E402
from mimika.engine import Rig, Take, build_rig, fill_gaps, lowpass  # noqa: E402
from mimika.engine.retarget import retarget  # noqa: E402
from mimika.io import format_layout, load_fiducial_template, read_fiducials, read_layout, read_mesh, read_take, write_take  # noqa: E402
from mimika.render import Renderer, read_png  # noqa: E402
from mimika.render.camera import parse_camera  # noqa: E402


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"mimika {mimika.__version__}"


@pytest.mark.parametrize("command, spaced, key", [
    ("rig m.obj --layout l.toml --markers p.csv -o r.npz", ["--neck-band", "-1e3", "-2.5E3"], "neck_band"),
    ("export-usd t.c3d --rig r.npz -o x.usdc --jaw-markers Chin,Chin_R1,Chin_L1", ["--jaw-pivot", "-5,60,10"], "jaw_pivot"),
    ("solve t.c3d --rig r.npz --shapes s.npz -o c.csv", ["--bounds", "-1:1"], "bounds"),
    ("solve t.c3d --rig r.npz --shapes s.npz -o c.csv", ["--bounds", "-inf:1"], "bounds"),
    ("solve t.c3d --rig r.npz --shapes s.npz -o c.csv", ["--bounds", "-INF:inf"], "bounds"),
    ("solve t.c3d --rig r.npz --shapes s.npz -o c.csv", ["--bounds", "-Infinity:1"], "bounds"),
    ("render t.c3d --rig r.npz -o f.####.png", ["--camera", "-300,0,500:0,0,0"], "camera"),
    ("render t.c3d --rig r.npz -o f.####.png", ["--camera", "-.5,0,500:0,0,0:30"], "camera"),
])
def test_a_value_starting_with_a_minus_is_a_value(command, spaced, key):
    # plain argparse took '-1e3', '-5,60,10', '-1:1' and '-inf:1' for options ("expected one
    # argument"); spaced they parse as with '=' (one value) or as plain numbers (--neck-band)
    parser = build_parser()
    got = vars(parser.parse_args([*command.split(), *spaced]))[key]
    if len(spaced) == 2:
        assert got == vars(parser.parse_args([*command.split(), "=".join(spaced)]))[key]
    else:
        assert_allclose(got, [float(v) for v in spaced[1:]])
    assert got is not None


def test_an_unknown_option_with_a_minus_is_still_refused(capsys):
    with pytest.raises(SystemExit) as e:
        main(["render", "t.c3d", "--rig", "r.npz", "-o", "f.####.png", "--camera", "-x"])
    assert e.value.code == 2
    assert "--camera: expected one argument" in capsys.readouterr().err


# ----------------------------------------------------------------------------- mimika rig
@pytest.fixture(scope="module")
def ict_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("opts")
    mesh, _, _ = ict_face()
    markers, _, layout = ict_markers()
    mesh.export(d / "face.obj")
    # binary PLY keeps float64: the face in mm, and in units of half a millimetre (exact in binary)
    mesh.export(d / "face.ply")
    trimesh.Trimesh(mesh.vertices * 2.0, mesh.faces, process=False).export(d / "face_half_mm.ply")
    (d / "face.layout.toml").write_text(format_layout(layout))
    (d / "pos.csv").write_text("label,x,y,z\n" + "".join(f"{k},{float(p[0])!r},{float(p[1])!r},{float(p[2])!r}\n" for k, p in markers.items()))
    # a two-frame take of the markers: frame 2 has the mouth and jaw markers moved
    labels = tuple(markers)
    P0 = np.array([markers[k] for k in labels])
    P1 = P0.copy()
    moved = [i for i, k in enumerate(labels) if k in layout.groups.get("mouth", ()) or k in layout.groups.get("jaw", ())]
    assert moved
    P1[moved] += [0.0, -4.0, 1.0]
    write_take(Take(labels, np.stack([P0, P1]), 60.0), d / "take.csv")
    return d, mesh, markers, layout, P1, labels


def _rig_cli(d, tmp_path, *extra, mesh="face.obj", units=("--units", "mm")):
    out = tmp_path / f"r{len(list(tmp_path.glob('*.npz')))}.npz"
    args = ["rig", str(d / mesh), *units, "--layout", str(d / "face.layout.toml"), "-o", str(out), "--quiet", *extra]
    assert main(args) == 0
    return Rig.load(out)


def test_rig_weight_options_are_the_engines(ict_files, tmp_path):
    d, mesh, markers, layout, _, _ = ict_files
    got = _rig_cli(d, tmp_path, "--markers", str(d / "pos.csv"), "--weights", "linear", "--method", "graph")
    want = build_rig(read_mesh(d / "face.obj", units="mm"), markers, layout, weights="linear", method="graph")
    np.testing.assert_array_equal(got.influences, want.influences)
    np.testing.assert_array_equal(got.weights, want.weights)
    assert got.provenance["parameters"]["method"] == "graph" and got.provenance["parameters"]["weights"] == "linear"
    reg = _rig_cli(d, tmp_path, "--markers", str(d / "pos.csv"), "--lam-fit", "0.2", "--lam-affine", "0.5")
    want = build_rig(read_mesh(d / "face.obj", units="mm"), markers, layout, lam_fit=0.2, lam_affine=0.5)
    np.testing.assert_array_equal(reg.weights, want.weights)
    default = _rig_cli(d, tmp_path, "--markers", str(d / "pos.csv"))
    assert not np.array_equal(reg.weights, default.weights)
    assert not np.array_equal(got.weights, default.weights)


def test_rig_frame_picks_the_takes_frame(ict_files, tmp_path):
    d, mesh, _, layout, P1, labels = ict_files
    got = _rig_cli(d, tmp_path, "--markers", str(d / "take.csv"), "--frame", "2")
    want = build_rig(read_mesh(d / "face.obj", units="mm"), dict(zip(labels, P1)), layout)
    assert_allclose(got.rest_markers, want.rest_markers, atol=1e-3)  # the take CSV keeps 4 decimals
    first = _rig_cli(d, tmp_path, "--markers", str(d / "take.csv"))
    assert np.abs(first.rest_markers - got.rest_markers).max() > 1.0


def test_rig_scale_brings_a_mesh_in_other_units_to_mm(ict_files, tmp_path):
    """--scale 0.5 on a mesh stored in half-millimetres gives the mm mesh exactly, so the same
    rig; without it the markers (in mm) sit far off the surface, and the rig is refused."""
    d, _, _, _, _, _ = ict_files
    mm = _rig_cli(d, tmp_path, "--markers", str(d / "pos.csv"), mesh="face.ply")
    half = _rig_cli(d, tmp_path, "--markers", str(d / "pos.csv"), mesh="face_half_mm.ply", units=("--scale", "0.5"))
    np.testing.assert_array_equal(half.vertices, mm.vertices)
    np.testing.assert_array_equal(half.influences, mm.influences)
    np.testing.assert_array_equal(half.weights, mm.weights)
    r = subprocess.run([sys.executable, "-m", "mimika", "rig", str(d / "face_half_mm.ply"), "--scale", "1", "--layout",
                        str(d / "face.layout.toml"), "--markers", str(d / "pos.csv"), "-o", str(tmp_path / "big.npz")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "median distance of" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "big.npz").exists()


# ----------------------------------------------------------------------------- mimika clean
@pytest.fixture
def gappy(tmp_path, animface_dir):
    take = read_take(animface_dir / "Jaw.csv")
    pos = np.array(take.positions)
    pos[100:110, take.index("Mouth_Up")] = np.nan  # 10 frames
    pos[300:320, take.index("Chin")] = np.nan  # 20 frames
    path = tmp_path / "gappy.csv"
    write_take(take.replace(positions=pos), path)
    return path


def test_clean_fill_method_gap_limit_and_filter_order(gappy, tmp_path, capsys):
    out = tmp_path / "c.csv"
    assert main(["clean", str(gappy), "-o", str(out), "--fill", "spline", "--max-gap-frames", "15",
                 "--lowpass", "8", "--order", "2"]) == 0
    want = lowpass(fill_gaps(read_take(gappy), method="spline", max_gap_frames=15), 8.0, order=2)
    got = read_take(out)
    assert_allclose(got.positions, want.positions, atol=2e-3)  # the CSV keeps 4 decimals
    assert int(got.missing.sum()) == 20  # the 20-frame gap is over the limit
    assert "left 1 gaps missing (20 samples)" in capsys.readouterr().out
    # a longer limit fills both gaps; the default fill (neighbours) and order (4) give another take
    out2 = tmp_path / "d.csv"
    assert main(["clean", str(gappy), "-o", str(out2), "--max-gap-frames", "30", "--lowpass", "8"]) == 0
    other = read_take(out2)
    assert int(other.missing.sum()) == 0
    assert np.nanmax(np.abs(other.positions - got.positions)) > 1e-2


# ----------------------------------------------------------------------------- mimika render
@pytest.fixture(scope="module")
def jaw_rig(tmp_path_factory):
    """The Jaw take's rig on the scan and the retargeted take in its head space (a C3D)."""
    rig, *_, take = jaw_scene("Jaw")
    d = tmp_path_factory.mktemp("jr")
    return rig.save(d / "head.npz"), write_take(take, d / "Jaw_head.c3d")


CAM = "0,20,600:0,0,0:25"


@pytest.mark.parametrize(
    "extra, kwargs",
    [
        (["--weight-map"], {"weight_map": True}),
        (["--background", "0.2,0.4,0.6"], {"background": (0.2, 0.4, 0.6)}),
        (["--samples", "0"], {"samples": 0}),
        (["--camera", CAM], {"camera": parse_camera(CAM)}),
        (["--skinning", "gpu"], {"skinning": "gpu"}),
    ],
    ids=["weight-map", "background", "samples", "camera", "skinning"],
)
def test_render_options_are_the_renderers(tmp_path, jaw_rig, extra, kwargs):
    jaw_rig, take_path = jaw_rig
    pat = tmp_path / "f.####.png"
    base = ["render", str(take_path), "--rig", str(jaw_rig), "--frames", "11:11", "--size", "80x60", "--quiet"]
    assert main(base + ["-o", str(pat)] + extra) == 0
    got = read_png(tmp_path / "f.0011.png")
    rig = Rig.load(jaw_rig)
    t = read_take(take_path)
    pos = t.positions[10][rig.order_of(t.labels)]
    r = Renderer(rig, width=80, height=60, **kwargs)
    want = r.render(pos)
    r.release()
    np.testing.assert_array_equal(got, want)
    plain = tmp_path / "p.####.png"
    assert main(base + ["-o", str(plain)]) == 0
    default = read_png(tmp_path / "p.0011.png")
    if extra[0] == "--skinning":  # the shader's Eq. 8 draws the CPU's picture (docs/render.md)
        assert np.abs(got.astype(int) - default.astype(int)).max() <= 2
    else:
        assert not np.array_equal(got, default)
    if extra[0] == "--background":
        assert_allclose(got[0, 0, :3] / 255.0, [0.2, 0.4, 0.6], atol=1.5 / 255)


# ----------------------------------------------------------------------------- mimika retarget
@pytest.fixture(scope="module")
def nose_runs(tmp_path_factory, samples):
    """Nose.c3d onto the scan: defaults, and given fiducials + a mouth gain + no gap filling."""
    base = ["retarget", str(samples / "animface" / "Nose.c3d"), "--layout", str(samples / "animface" / "animface41.layout.toml"),
            "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")]
    d = tmp_path_factory.mktemp("rt")
    given = samples / "lee-perry-smith-head" / "landmarks.json"
    assert main(base + ["-o", str(d / "a"), "--target-fiducials", str(given)]) == 0
    assert main(base + ["-o", str(d / "b"), "--target-fiducials", str(given), "--gain", "mouth=1.5", "--method", "graph",
                        "--max-gap", "0"]) == 0
    return d


def test_retarget_given_fiducials_are_the_engines(nose_runs, samples):
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    mesh = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    fid = read_fiducials(samples / "lee-perry-smith-head" / "landmarks.json", mesh)
    res = retarget(fill_gaps(read_take(samples / "animface" / "Nose.c3d"), layout), layout, mesh, target_fiducials=fid, build=False)
    got = read_take(nose_runs / "a" / "Nose.c3d")
    assert_allclose(got.positions, res.world_positions(), atol=1e-3)
    # the template's automatic fiducials would have given another placement
    auto = retarget(fill_gaps(read_take(samples / "animface" / "Nose.c3d"), layout), layout, mesh,
                    template=load_fiducial_template(), build=False)
    assert np.abs(auto.take.positions[0] - res.take.positions[0]).max() > 0.5


def test_retarget_gain_method_and_max_gap_reach_the_outputs(nose_runs, samples):
    a = read_take(nose_runs / "a" / "Nose.c3d")
    b = read_take(nose_runs / "b" / "Nose.c3d")
    Ta = np.load(nose_runs / "a" / "head_transforms.npy", allow_pickle=False)
    Tb = np.load(nose_runs / "b" / "head_transforms.npy", allow_pickle=False)
    assert_allclose(Ta, Tb, atol=1e-9)  # Nose.c3d has no gaps: the same stabilisation
    head = lambda take, T: np.einsum("fij,fmj->fmi", np.linalg.inv(T)[:, :3, :3], take.positions) + np.linalg.inv(T)[:, None, :3, 3]  # noqa: E731
    ha, hb = head(a, Ta), head(b, Tb)
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    mouth = [a.labels.index(k) for k in layout.groups["mouth"]]
    other = [i for i in range(len(a.labels)) if i not in mouth]
    # the gain scales the mouth markers' displacements from the neutral, and nothing else
    assert_allclose(hb[:, mouth] - hb[0, mouth], 1.5 * (ha[:, mouth] - ha[0, mouth]), atol=2e-3)
    assert_allclose(hb[:, other], ha[:, other], atol=1e-3)
    rb = Rig.load(nose_runs / "b" / "rig.npz")
    assert rb.provenance["parameters"]["method"] == "graph"
    assert Rig.load(nose_runs / "a" / "rig.npz").provenance["parameters"]["method"] == "combined"


def test_retarget_max_gap_zero_leaves_gaps(tmp_path, samples):
    take = read_take(samples / "animface" / "Nose.c3d")
    pos = np.array(take.positions)
    pos[200:206, take.index("Chin")] = np.nan
    src = tmp_path / "gappy.c3d"
    write_take(take.replace(positions=pos), src)
    base = ["retarget", str(src), "--layout", str(samples / "animface" / "animface41.layout.toml"),
            "--target", str(samples / "lee-perry-smith-head" / "LeePerrySmith.glb"),
            "--target-fiducials", str(samples / "lee-perry-smith-head" / "landmarks.json")]
    assert main(base + ["-o", str(tmp_path / "kept"), "--max-gap", "0"]) == 0
    assert main(base + ["-o", str(tmp_path / "filled")]) == 0
    kept = read_take(tmp_path / "kept" / "gappy.c3d")
    filled = read_take(tmp_path / "filled" / "gappy.c3d")
    assert int(kept.missing.sum()) == 6 and kept.missing[200:206, kept.index("Chin")].all()  # NaN stays NaN
    assert int(filled.missing.sum()) == 0


# ----------------------------------------------------------------------------- mimika export-usd
def test_export_usd_normals_options(tmp_path, jaw_rig):
    """Skeleton mode authors no normals unless --rest-normals; a point cache has per-frame normals
    unless --no-normals; contradictory options, and --no-normals where it would change nothing
    (skeleton mode), are one line, exit 2."""
    from pxr import Usd, UsdGeom

    from mimika.io.usd import skinned_points

    jaw_rig, take = jaw_rig
    cases = {"skel": [], "rest": ["--rest-normals"], "pc": ["--point-cache"], "pc-no": ["--point-cache", "--no-normals"]}
    paths = {}
    for name, extra in cases.items():
        paths[name] = tmp_path / f"{name}.usda"
        assert main(["export-usd", str(take), "--rig", str(jaw_rig), "--frames", "1:3", "-o", str(paths[name]), "--quiet", *extra]) == 0
    authored = {}
    for name, p in paths.items():
        stage = Usd.Stage.Open(str(p))
        attr = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Head")).GetNormalsAttr()
        authored[name] = (attr.HasAuthoredValue(), attr.GetNumTimeSamples())
    assert authored == {"skel": (False, 0), "rest": (True, 0), "pc": (True, 3), "pc-no": (False, 0)}
    # the animation itself is the same
    assert_allclose(skinned_points(paths["rest"])[1], skinned_points(paths["skel"])[1], atol=1e-6)
    for extra, needle in ((["--rest-normals", "--point-cache"], "--rest-normals"), (["--rest-normals", "--no-normals"], "--rest-normals"),
                          (["--no-normals"], "skeleton mode authors none already: add --point-cache")):
        out = tmp_path / "bad.usda"
        r = subprocess.run([sys.executable, "-m", "mimika", "export-usd", str(take), "--rig", str(jaw_rig), "-o", str(out), *extra],
                           capture_output=True, text=True)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr, r.stderr
        assert not out.exists()
