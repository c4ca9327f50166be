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
