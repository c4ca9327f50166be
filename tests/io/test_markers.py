"""mimika.io.read_markers: the `--markers` files of `mimika rig`, from Python."""

from __future__ import annotations

import numpy as np
import pytest

from mimika.errors import RigError
from mimika.io import read_markers, read_mesh, read_take


def test_vertex_ids_positions_and_a_take_frame(tmp_path, samples):
    mesh = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    ids = tmp_path / "ids.csv"
    ids.write_text("label,vertex\nChin,10\nNoseTop,200\n")
    got = read_markers(ids, mesh.vertices)
    np.testing.assert_array_equal(got["Chin"], mesh.vertices[10])
    np.testing.assert_array_equal(got["NoseTop"], mesh.vertices[200])
    pos = tmp_path / "pos.csv"
    pos.write_text("Chin,1.5,2,3\nNoseTop,-4,5,6.25\n")  # no header
    np.testing.assert_array_equal(read_markers(pos)["NoseTop"], [-4.0, 5.0, 6.25])
    take = read_take(samples / "animface" / "Jaw.c3d")
    frame = read_markers(samples / "animface" / "Jaw.c3d", frame=take.first_frame + 99)
    np.testing.assert_array_equal(frame["Chin"], take.positions[99, take.index("Chin")])
    with pytest.raises(RigError, match="a label,vertex CSV needs the mesh's vertices"):
        read_markers(ids)
    with pytest.raises(RigError, match=r"the frame must lie in the take's frames 1:1590, got 5000"):
        read_markers(samples / "animface" / "Jaw.c3d", frame=5000)
    with pytest.raises(RigError, match="a frame is for takes"):
        read_markers(pos, frame=3)


def test_bad_arguments_and_files_are_one_clear_rig_error(tmp_path):
    import numpy as np

    from mimika.errors import RigError
    from mimika.io import read_markers

    ids = tmp_path / "ids.csv"
    ids.write_text("A,0\nB,1\n")
    with pytest.raises(RigError, match=r"mesh vertices must be \(n, 3\), got \(5, 2\)"):
        read_markers(ids, np.zeros((5, 2)))
    blank = tmp_path / "blank.csv"
    blank.write_text("A,0,0,0\n ,1,1,1\n")
    with pytest.raises(RigError, match="line 2: expected a marker label"):
        read_markers(blank)
    latin = tmp_path / "latin.csv"
    latin.write_bytes("L\xe8vre,0,0,0\n".encode("latin-1"))
    with pytest.raises(RigError, match="expected a UTF-8 text marker CSV"):
        read_markers(latin)


def test_a_fractional_take_frame_is_refused_not_truncated(samples):
    from mimika.io import read_markers

    with pytest.raises(RigError, match="whole frame number, got 1.7"):
        read_markers(samples / "animface" / "Jaw.c3d", frame=1.7)
