"""read_mesh on the real samples, on round trips through every format, and on bad files."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from mimika.engine.meshprep import mesh_summary, preprocess_mesh
from mimika.errors import MeshFormatError, MimikaWarning
from mimika.io import read_mesh

# SOURCE.md of the scan: bounding box of the GLB in its own units.
HEAD_SIZE_UNITS = np.array([8.553, 7.945, 5.181])


@pytest.fixture(scope="module")
def head(head_path):
    return read_mesh(head_path)


@pytest.fixture(scope="module")
def ict_path(ict_dir):
    return ict_dir / "obj" / "generic_neutral_mesh.obj"


@pytest.fixture(scope="module")
def ict(ict_path):
    return read_mesh(ict_path)


def test_head_is_read_in_mm_with_the_sidecar_scale(head):
    meta = head.metadata
    assert (meta["mimika_scale"], meta["mimika_units_from"]) == (43.0, "sidecar")
    size = np.ptp(head.vertices, axis=0)
    np.testing.assert_allclose(size, 43.0 * HEAD_SIZE_UNITS, rtol=2e-4)  # about 368 x 342 x 223 mm
    summary = mesh_summary(head)
    assert (summary["vertices"], summary["faces"]) == (8844, 17684)
    assert summary["watertight"] and summary["components"] == 1


def test_head_welding_keeps_positions_and_face_varying_uvs(head, head_path):
    raw = trimesh.load(head_path, force="mesh", process=False)
    vmap = head.metadata["mimika_vertex_map"]
    np.testing.assert_allclose(head.vertices, 43.0 * np.asarray(raw.vertices)[vmap], rtol=1e-12)
    # Every corner of every face sits where the stored corner sat and has its stored UV.
    np.testing.assert_allclose(head.vertices[head.faces], 43.0 * np.asarray(raw.vertices)[raw.faces], rtol=1e-12)
    uvd = head.metadata["mimika_uv"]
    assert uvd["uv"].shape == (9279, 2) and uvd["uv"].dtype == np.float32
    assert uvd["uv_faces"].shape == (17684, 3) and uvd["uv_faces"].dtype == np.int32
    # the sidecar's flip_v: this GLB's UVs follow the OBJ convention (v = 0 at the bottom)
    want = np.asarray(raw.visual.uv, np.float32) * [1, -1] + [0, 1]
    np.testing.assert_allclose(uvd["uv"][uvd["uv_faces"]], want.astype(np.float32)[raw.faces], atol=1e-7)
    tex = head.metadata["mimika_texture"]
    assert isinstance(tex, Image.Image) and tex.mode == "RGB" and tex.size == (1024, 1024)


def test_head_preprocessing_changes_nothing(head):
    out, report = preprocess_mesh(head)
    assert not report.changed
    assert report.holes_filled == () and report.holes_open == ()
    assert report.components_dropped == 0 and report.non_manifold_vertices == 0
    np.testing.assert_array_equal(out.vertices, head.vertices)
    np.testing.assert_array_equal(out.faces, head.faces)


def test_units_argument_overrides_the_sidecar(head_path):
    mesh = read_mesh(head_path, units="cm")
    assert (mesh.metadata["mimika_units"], mesh.metadata["mimika_scale"], mesh.metadata["mimika_units_from"]) == ("cm", 10.0, "argument")
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), 10.0 * HEAD_SIZE_UNITS, rtol=2e-4)
    with pytest.raises(MeshFormatError, match="not both"):
        read_mesh(head_path, units="mm", scale=2.0)


def test_ict_neutral_in_mm_in_file_order(ict, ict_dir):
    npz = np.load(ict_dir / "ict_expressions_53.npz", allow_pickle=False)
    neutral, quads = npz["neutral"].astype(np.float64), npz["faces_quad"]
    assert (ict.metadata["mimika_units"], ict.metadata["mimika_scale"]) == ("cm", 10.0)
    # Welding by position: one vertex per distinct position, first file occurrence first.
    _, first = np.unique(neutral, axis=0, return_index=True)
    vmap = ict.metadata["mimika_vertex_map"]
    np.testing.assert_array_equal(vmap, np.sort(first))
    np.testing.assert_allclose(ict.vertices, 10.0 * neutral[vmap], atol=1e-4)
    # trimesh splits each quad in two.
    assert len(ict.faces) == 2 * int((quads[:, 3] >= 0).sum()) + int((quads[:, 3] < 0).sum())
    summary = mesh_summary(ict)
    assert summary["components"] > 10  # eyeballs, teeth, lashes, ... are separate parts
    assert summary["non_manifold_edges"] > 0  # welding joins eye parts onto the face
    assert ict.metadata["mimika_uv"]["uv"].shape[0] == 28911


def test_ict_preprocessing_keeps_the_head_and_maps_to_file_vertices(ict):
    out = read_mesh(ict.metadata["mimika_source"], preprocess=True)
    rep = out.metadata["mimika_preprocess"]
    assert rep.components_dropped > 0 and mesh_summary(out)["non_manifold_edges"] == 0
    vmap = out.metadata["mimika_vertex_map"]
    assert vmap.max() < 13294  # face, head and neck, mouth socket (README vertex ranges)
    np.testing.assert_array_less(-1, vmap)  # no hole was filled: eyes and mouth are larger
    index = np.full(ict.metadata["mimika_vertex_map"].max() + 1, -1)
    index[ict.metadata["mimika_vertex_map"]] = np.arange(len(ict.vertices))
    np.testing.assert_allclose(out.vertices, ict.vertices[index[vmap]], rtol=0)


@pytest.mark.parametrize("suffix", [".stl", ".ply", ".off", ".obj", ".glb"])
def test_round_trip_through_each_format_welds_back(tmp_path, suffix):
    src = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    path = tmp_path / f"ball{suffix}"
    src.export(path)
    mesh = read_mesh(path, units="mm")
    assert (len(mesh.vertices), len(mesh.faces)) == (len(src.vertices), len(src.faces))
    np.testing.assert_allclose(np.sort(mesh.vertices, axis=0), np.sort(src.vertices, axis=0), atol=1e-5)
    assert mesh_summary(mesh)["watertight"]


def test_scene_nodes_are_merged_with_their_transforms(tmp_path):
    box = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    scene = trimesh.Scene()
    scene.add_geometry(box, node_name="a", transform=trimesh.transformations.translation_matrix((100.0, 0.0, 0.0)))
    scene.add_geometry(box, node_name="b", transform=trimesh.transformations.translation_matrix((0.0, 50.0, 0.0)))
    path = tmp_path / "two.glb"
    scene.export(path)
    mesh = read_mesh(path, units="mm")
    assert (len(mesh.vertices), len(mesh.faces)) == (16, 24)
    np.testing.assert_allclose(mesh.vertices.min(axis=0), [-5.0, -5.0, -5.0], atol=1e-5)
    np.testing.assert_allclose(mesh.vertices.max(axis=0), [105.0, 55.0, 5.0], atol=1e-5)
    assert mesh_summary(mesh)["components"] == 2


TETRA = "v 0 0 0\nv {s} 0 0\nv 0 {s} 0\nv 0 0 {s}\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def test_small_mesh_is_taken_as_metres_with_a_warning(tmp_path):
    path = tmp_path / "small.obj"
    path.write_text(TETRA.format(s=0.2))
    with pytest.warns(MimikaWarning, match="taken as metres"):
        mesh = read_mesh(path)
    assert (mesh.metadata["mimika_units"], mesh.metadata["mimika_units_from"]) == ("m", "guess")
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), [200.0, 200.0, 200.0])


def test_large_mesh_is_taken_as_mm_and_says_so(tmp_path):
    path = tmp_path / "big.obj"
    path.write_text(TETRA.format(s=150))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mesh = read_mesh(path)
    assert (mesh.metadata["mimika_units"], mesh.metadata["mimika_scale"], mesh.metadata["mimika_units_from"]) == ("mm", 1.0, "guess")


def test_sidecar_scale_and_units(tmp_path):
    path = tmp_path / "part.obj"
    path.write_text(TETRA.format(s=2))
    (tmp_path / "part.mimika.toml").write_text("# cm, from the vendor\nunits = 'cm'\n")
    np.testing.assert_allclose(np.ptp(read_mesh(path).vertices, axis=0), [20.0, 20.0, 20.0])
    (tmp_path / "part.mimika.toml").write_text("scale = 25.4  # inches\n")
    np.testing.assert_allclose(np.ptp(read_mesh(path).vertices, axis=0), [50.8, 50.8, 50.8])


def test_sidecar_up_axis_z_turns_a_z_up_file_upright(tmp_path, head_path):
    """up_axis = "Z": a Z-up file (front toward -Y) reads as the upright mesh, exactly (a signed
    permutation of the coordinates), winding kept (normals still outward); other values refused."""
    scan = read_mesh(head_path)
    trimesh.Trimesh(scan.vertices, scan.faces, process=False).export(tmp_path / "upright.ply")  # float32 coordinates
    (tmp_path / "upright.mimika.toml").write_text('units = "mm"\n')
    upright = read_mesh(tmp_path / "upright.ply")
    zup = tmp_path / "zup.ply"
    v = upright.vertices @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).T  # +Y up -> +Z up, +Z front -> -Y
    trimesh.Trimesh(v, upright.faces, process=False).export(zup)
    (tmp_path / "zup.mimika.toml").write_text('units = "mm"\nup_axis = "Z"\n')
    got = read_mesh(zup)
    np.testing.assert_array_equal(got.vertices, upright.vertices)
    np.testing.assert_array_equal(got.faces, upright.faces)
    assert got.metadata["mimika_up_axis"] == "Z" and upright.metadata["mimika_up_axis"] == "Y"
    (tmp_path / "zup.mimika.toml").write_text('units = "mm"\n')
    assert np.abs(read_mesh(zup).vertices - upright.vertices).max() > 50.0  # without it, as stored
    for bad in ('"z"', '"-Z"', "2", '"X"'):
        (tmp_path / "zup.mimika.toml").write_text(f"up_axis = {bad}\n")
        with pytest.raises(MeshFormatError, match=r"zup.mimika.toml: up_axis must be one of \['Y', 'Z'\], got "):
            read_mesh(zup)


def _bad_corpus(tmp_path):
    cases = {
        "junk.ply": (bytes(range(256)) * 3, "expected a readable PLY mesh"),
        "junk.glb": (b"\x00\xff" * 200, "expected a readable GLB mesh"),
        "empty.obj": (b"", "empty file"),
        "nofaces.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "expected a surface mesh with faces, got a point cloud of 3 points"),
        "cloud.ply": (
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 1 1\n",
            "point cloud of 2 points",
        ),
        "nan.obj": (b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "expected finite vertex positions, got 1 vertices with NaN"),
        "text.stl": (b"hello\n", "expected a surface mesh with faces"),
        "mesh.xyz": (b"0 0 0\n", "expected one of .obj"),
    }
    for name, (data, _) in cases.items():
        (tmp_path / name).write_bytes(data)
    return [(tmp_path / name, msg) for name, (_, msg) in cases.items()]


def test_bad_files_raise_one_line_mesh_format_errors(tmp_path):
    for path, message in _bad_corpus(tmp_path):
        with pytest.raises(MeshFormatError) as info:
            read_mesh(path)
        text = str(info.value)
        assert message in text, (path.name, text)
        assert "\n" not in text and text.startswith(str(path))


def test_missing_file_unknown_unit_and_bad_sidecar(tmp_path):
    with pytest.raises(MeshFormatError, match="no such file"):
        read_mesh(tmp_path / "absent.obj")
    path = tmp_path / "t.obj"
    path.write_text(TETRA.format(s=10))
    with pytest.raises(MeshFormatError, match=r"unknown unit 'inch'; expected one of \['cm', 'm', 'mm'\]"):
        read_mesh(path, units="inch")
    with pytest.raises(MeshFormatError, match="scale must be a positive number"):
        read_mesh(path, scale=-1.0)
    (tmp_path / "t.mimika.toml").write_text("unit = 'cm'\n")
    with pytest.raises(MeshFormatError, match=r"unknown keys \['unit'\]"):
        read_mesh(path)
    (tmp_path / "t.mimika.toml").write_text("units = [\n")
    with pytest.raises(MeshFormatError, match="expected a TOML sidecar"):
        read_mesh(path)
    # nesting deep enough to exhaust the parser's recursion is one line, not a RecursionError
    (tmp_path / "t.mimika.toml").write_text("a = " + "[" * 100_000 + "]" * 100_000)
    with pytest.raises(MeshFormatError, match="nested too deep"):
        read_mesh(path)


def test_a_folder_given_as_the_mesh_is_called_a_folder_not_missing(tmp_path):
    (tmp_path / "face.obj").mkdir()
    with pytest.raises(MeshFormatError, match="expected a mesh file, got a directory"):
        read_mesh(tmp_path / "face.obj")


def test_sidecar_flip_v_is_a_boolean(tmp_path, head_path):
    p = tmp_path / "h.glb"
    shutil.copy(head_path, p)
    (tmp_path / "h.mimika.toml").write_text('scale = 43.0\nflip_v = "yes"\n')
    with pytest.raises(MeshFormatError, match="flip_v must be true or false"):
        read_mesh(p)
    (tmp_path / "h.mimika.toml").write_text("scale = 43.0\n")
    plain = read_mesh(p)
    flipped = read_mesh(head_path)
    np.testing.assert_allclose(plain.metadata["mimika_uv"]["uv"][:, 1], 1.0 - flipped.metadata["mimika_uv"]["uv"][:, 1], atol=1e-6)


def test_an_obj_with_latin1_bytes_reads(tmp_path):
    """A DCC's OBJ with a Latin-1 comment is not UTF-8: read as Latin-1, not refused (trimesh
    would otherwise need the optional charset_normalizer to guess the encoding)."""
    p = tmp_path / "latin.obj"
    p.write_bytes("# Scanné par René\nv 0 0 0\nv 10 0 0\nv 0 10 0\nv 10 10 0\nf 1 2 3\nf 2 4 3\n".encode("latin-1"))
    m = read_mesh(p, units="mm")
    np.testing.assert_allclose(m.vertices, [[0, 0, 0], [10, 0, 0], [0, 10, 0], [10, 10, 0]])
    assert m.faces.shape == (2, 3)


def _quad_obj(d, *, mtllib: str | None, comment: str = "# Scanné par René") -> Path:
    lines = [comment] + ([f"mtllib {mtllib}"] if mtllib else []) + [
        "v 0 0 0", "v 10 0 0", "v 0 10 0", "v 10 10 0",
        "vt 0 0", "vt 1 0", "vt 0 1", "vt 1 1",
        "usemtl skin", "f 1/1 2/2 3/3", "f 2/2 4/4 3/3",
    ]
    p = d / "quad.obj"
    p.write_bytes(("\n".join(lines) + "\n").encode("latin-1"))
    return p


def test_latin1_material_files_keep_their_texture_and_a_missing_one_is_said(tmp_path):
    """A Latin-1 .mtl (written by the same DCC as the OBJ) still gives the OBJ its texture; an OBJ
    with UVs and no material file takes the sidecar's texture, not trimesh's grey 2 x 2 stand-in;
    a material file that is not there is said in a warning."""
    rng = np.random.default_rng(5)
    tex = rng.integers(0, 255, (4, 4, 3), dtype=np.uint8)
    Image.fromarray(tex).save(tmp_path / "skin.png")
    (tmp_path / "quad.mtl").write_bytes("# matériau de René\nnewmtl skin\nmap_Kd skin.png\n".encode("latin-1"))
    m = read_mesh(_quad_obj(tmp_path, mtllib="quad.mtl"), units="mm")
    np.testing.assert_array_equal(np.asarray(m.metadata["mimika_texture"].convert("RGB")), tex)
    assert m.metadata["mimika_uv"]["uv"].shape == (4, 2)
    (tmp_path / "quad.mtl").unlink()
    (tmp_path / "quad.mimika.toml").write_text('units = "mm"\ntexture = "skin.png"\n')
    m = read_mesh(_quad_obj(tmp_path, mtllib=None))
    np.testing.assert_array_equal(np.asarray(m.metadata["mimika_texture"].convert("RGB")), tex)
    with pytest.warns(MimikaWarning, match="its material file 'gone.mtl' is missing"):
        read_mesh(_quad_obj(tmp_path, mtllib="gone.mtl"))


def test_binary_data_under_a_text_name_says_so(tmp_path, head_path):
    p = tmp_path / "head.obj"
    p.write_bytes(head_path.read_bytes())  # a GLB renamed
    with pytest.raises(MeshFormatError, match=r"the file is not text \(binary data under a text format's name\?\)"):
        read_mesh(p)


def test_an_obj_face_with_index_0_is_refused_not_dropped(tmp_path):
    # OBJ counts from 1 (or back from -1): trimesh drops a face with a 0 without a word
    verts = "v 0 0 0\nv 100 0 0\nv 0 100 0\nv 0 0 100\n"
    bad = tmp_path / "zero.obj"
    bad.write_text(verts + "f 1 2 3\nf 1 3 4\nf 1/1/1 0/2/2 4\n")
    with pytest.raises(MeshFormatError, match=r"zero.obj: line 7: expected face indices from 1 .*, got 0$"):
        read_mesh(bad, units="mm")
    ok = tmp_path / "ok.obj"  # 10, 20 and -1 are indices, vt 0 is not a vertex index
    ok.write_text(verts + "f 1 2 3\nf 1 3 4\nf -4 2/0 -1\n")
    assert len(read_mesh(ok, units="mm").faces) == 3


@pytest.mark.parametrize("text", [
    "\ufeffv 100 0 0\nv 0 100 0\nv 0 0 100\nv 50 50 50\nf 1 2 3\nf 2 3 4\n",  # a UTF-8 BOM on line 1
    "v\t100\t0\t0\nv\t0\t100\t0\nv\t0\t0\t100\nv\t50\t50\t50\nf\t1\t2\t3\nf\t2\t3\t4\n",  # tabs
])
def test_an_obj_with_a_bom_or_tabs_keeps_its_first_vertex(tmp_path, text):
    """trimesh skipped a BOM-prefixed or tab-separated "v" line: vertex 1 lost, every face shifted."""
    p = tmp_path / "m.obj"
    p.write_text(text, encoding="utf-8")
    mesh = read_mesh(p, units="mm")
    np.testing.assert_allclose(mesh.vertices, [[100, 0, 0], [0, 100, 0], [0, 0, 100], [50, 50, 50]])
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [1, 2, 3]])


def test_an_obj_vertex_with_two_coordinates_is_one_line_not_a_matmul_traceback(tmp_path, capsys):
    from mimika.cli import main

    p = tmp_path / "v2.obj"
    p.write_text("v 0 0\nv 10 0 0\nv 0 10 0\nf 1 2 3\n")
    with pytest.raises(MeshFormatError, match="expected 3 coordinates per vertex"):
        read_mesh(p)
    assert main(["info", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "3 coordinates per vertex" in err


def test_an_obj_whose_faces_all_collapse_is_refused(tmp_path):
    p = tmp_path / "c.obj"
    p.write_text("v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n")
    with pytest.raises(MeshFormatError, match="1 faces that all collapse"):
        read_mesh(p, units="mm")


def test_the_files_an_obj_names_are_recorded_with_spaces_and_several_mtllibs(tmp_path):
    """write_skel must not overwrite them; names with spaces or tabs and two mtllib files count."""
    (tmp_path / "my head.mtl").write_text("newmtl a\nmap_Kd my head_basecolor.png\n")
    (tmp_path / "b.mtl").write_text("newmtl b\nmap_Kd -s 1 1 1 b.png\n")
    for name in ("my head_basecolor.png", "b.png"):
        (tmp_path / name).write_bytes(b"")
    p = tmp_path / "m.obj"
    p.write_text("mtllib my head.mtl\nmtllib b.mtl c_missing.mtl\nv 0 0 0\nv 10 0 0\nv 0 10 0\nf 1 2 3\n")
    with pytest.warns(MimikaWarning, match="material file 'c_missing.mtl' is missing"):
        got = {Path(x).name for x in read_mesh(p, units="mm").metadata["mimika_inputs"]}
    assert got == {"m.obj", "my head.mtl", "my head_basecolor.png", "b.mtl", "b.png"}


def test_mesh_files_lists_what_reading_the_mesh_reads(tmp_path, head_path):
    """The mesh, its sidecar and the sidecar's texture, and a .gltf's external buffers and
    images (not data: URIs, not files that are absent): what no command may overwrite."""
    from mimika.io.mesh import mesh_files

    g = tmp_path / "face.gltf"
    g.write_text('{"buffers": [{"uri": "face%20data.bin"}, {"uri": "data:application/octet-stream;base64,AA=="}],'
                 ' "images": [{"uri": "skin.png"}, {"uri": "gone.png"}]}')
    (tmp_path / "face data.bin").write_bytes(b"\0" * 4)
    (tmp_path / "skin.png").write_bytes(b"png")
    (tmp_path / "face.mimika.toml").write_text('units = "mm"\ntexture = "col.jpg"\n')
    assert mesh_files(g) == [str(g), str(tmp_path / "face.mimika.toml"), str(tmp_path / "col.jpg"),
                             str(tmp_path / "face data.bin"), str(tmp_path / "skin.png")]
    # a name that really holds "%20": trimesh opens the raw name, so it is listed too
    (tmp_path / "raw%20name.png").write_bytes(b"png")
    g.write_text('{"images": [{"uri": "raw%20name.png"}]}')
    assert str(tmp_path / "raw%20name.png") in mesh_files(g)
    assert read_mesh(head_path).metadata["mimika_inputs"] == mesh_files(head_path)
    assert len(mesh_files(head_path)) == 3  # the GLB, its sidecar and the sidecar's Map-COL.jpg


def test_a_glb_naming_an_external_image_lists_it_and_no_command_overwrites_it(tmp_path, head_path, capsys):
    """A .glb's JSON chunk can name images by URI, as a .gltf does: those are inputs too."""
    import json
    import struct

    from mimika.cli import main
    from mimika.io.mesh import mesh_files

    src = head_path.read_bytes()
    n = struct.unpack("<I", src[12:16])[0]
    doc = json.loads(src[20:20 + n])
    doc["images"] = [{"uri": "skin.png"}, {"uri": "gone.png"}]
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<I", len(js)) + b"JSON" + js + src[20 + n:]
    glb = tmp_path / "h.glb"
    glb.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
    (tmp_path / "h.mimika.toml").write_text("scale = 43.0\n")
    (tmp_path / "skin.png").write_bytes(b"not to be overwritten")
    assert mesh_files(glb) == [str(glb), str(tmp_path / "h.mimika.toml"), str(tmp_path / "skin.png")]
    assert read_mesh(glb).metadata["mimika_inputs"] == mesh_files(glb)
    assert main(["fiducials", str(glb), "-o", str(tmp_path / "f.json"), "--preview", str(tmp_path / "skin.png")]) == 2
    assert "would overwrite the input" in capsys.readouterr().err
    assert (tmp_path / "skin.png").read_bytes() == b"not to be overwritten"


def test_a_too_small_mesh_and_a_glb_with_damaged_json_say_so_naming_the_file(tmp_path, head_path):
    from mimika.io import check_head_size

    tri = tmp_path / "tri.obj"
    tri.write_text("v 0 0 0\nv 100 0 0\nv 0 100 0\nf 1 2 3\n")
    with pytest.raises(MeshFormatError, match=r"tri\.obj: expected a scan of a face or head \(at least 10 vertices and 10 faces\), "
                                              r"got 3 vertices and 1 faces"):
        check_head_size(read_mesh(tri), tri)
    bad = bytearray(head_path.read_bytes())
    bad[30:60] = b"\xff" * 30  # inside the GLB's JSON chunk
    glb = tmp_path / "bad.glb"
    glb.write_bytes(bytes(bad))
    with pytest.raises(MeshFormatError, match=r"bad\.glb: expected a readable GLB mesh, got .*could not decode") as info:
        read_mesh(glb)
    assert "No module named" not in str(info.value)
