"""read_shapes / write_shapes: the example-shapes .npz of ``mimika rig --train-shapes``."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from mimika.engine import ExampleShapes
from mimika.errors import RecordError, RigError
from mimika.io import read_shapes, write_shapes


def _shapes(n=7, s=3, seed=0):
    rng = np.random.default_rng(seed)
    return ExampleShapes(rng.normal(0, 50, (n, 3)), rng.normal(0, 2, (s, n, 3)), tuple(f"e{i}" for i in range(s)))


def test_round_trip_and_the_two_spellings(tmp_path):
    sh = _shapes()
    back = read_shapes(write_shapes(tmp_path / "a.npz", sh))
    np.testing.assert_array_equal(back.neutral, sh.neutral)
    np.testing.assert_array_equal(back.deltas, sh.deltas)
    assert back.names == sh.names
    # absolute positions ('shapes') in cm, no names
    np.savez(tmp_path / "b.npz", neutral=sh.neutral / 10, shapes=(sh.neutral + sh.deltas) / 10, units=np.array("cm"))
    b = read_shapes(tmp_path / "b.npz")
    np.testing.assert_allclose(b.neutral, sh.neutral, atol=1e-12)
    np.testing.assert_allclose(b.deltas, sh.deltas, atol=1e-9)
    assert b.names == ("shape_000", "shape_001", "shape_002")
    # a scale factor (43 mm per unit, as a scan's sidecar says) and byte-string names and units
    np.savez(tmp_path / "c.npz", neutral=sh.neutral / 43, deltas=sh.deltas / 43, scale=np.array(43.0),
             names=np.array([b"x", b"y", b"z"]))
    c = read_shapes(tmp_path / "c.npz")
    np.testing.assert_allclose(c.deltas, sh.deltas, atol=1e-9)
    assert c.names == ("x", "y", "z")
    np.savez(tmp_path / "d.npz", neutral=sh.neutral, deltas=sh.deltas, units=np.array(b"mm"))
    np.testing.assert_array_equal(read_shapes(tmp_path / "d.npz").deltas, sh.deltas)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "b.npz", "c.npz", "d.npz"]  # no temporary left


@pytest.mark.parametrize(
    "arrays, message",
    [
        ({"shapes": np.zeros((1, 4, 3))}, "expected a 'neutral' \\(n, 3\\) array"),
        ({"neutral": np.zeros((4, 3))}, "exactly one of 'shapes' and 'deltas'"),
        ({"neutral": np.zeros((4, 3)), "shapes": np.zeros((1, 4, 3)), "deltas": np.zeros((1, 4, 3))}, "exactly one of"),
        ({"neutral": np.zeros((4, 2)), "deltas": np.zeros((1, 4, 3))}, "'neutral' must have shape \\(n, 3\\), got \\(4, 2\\)"),
        ({"neutral": np.zeros((4, 3)), "deltas": np.zeros((1, 5, 3))}, "'deltas' must have shape \\(S, 4, 3\\), got \\(1, 5, 3\\)"),
        ({"neutral": np.zeros((4, 3)), "deltas": np.full((1, 4, 3), np.nan)}, "must be finite"),
        ({"neutral": np.zeros((4, 3)), "deltas": np.zeros((2, 4, 3)), "names": np.array(["a"])}, "'names' must be 2 strings"),
        ({"neutral": np.zeros((4, 3)), "deltas": np.zeros((1, 4, 3)), "units": np.array("inch")}, "units must be one of"),
        ({"neutral": np.zeros((4, 3)), "deltas": np.zeros((1, 4, 3)), "weights": np.zeros(3)}, "unknown \\['weights'\\]"),
        ({"neutral": np.array([["a", "b", "c"]]), "deltas": np.zeros((1, 1, 3))}, "'neutral' must be numeric"),
        ({"neutral": np.zeros((4, 3)), "deltas": np.zeros((0, 4, 3))}, "at least one shape"),
        ({"neutral": np.zeros((4, 3)), "deltas": np.zeros((1, 4, 3)), "units": np.array("mm"), "scale": np.array(2.0)},
         "expected 'units' or 'scale', got both"),
        ({"neutral": np.zeros((4, 3)), "deltas": np.zeros((1, 4, 3)), "scale": np.array(-1.0)}, "scale must be one number > 0"),
        ({"neutral": np.zeros((4, 3)), "deltas": np.zeros((1, 4, 3)), "scale": np.array([1.0, 2.0])}, "scale must be one number"),
    ],
)
def test_bad_files_get_one_clear_error(tmp_path, arrays, message):
    p = tmp_path / "bad.npz"
    np.savez(p, **arrays)
    with pytest.raises(RigError, match=message):
        read_shapes(p)


def test_write_shapes_takes_example_shapes_only(tmp_path):
    sh = _shapes()
    with pytest.raises(RecordError, match="write_shapes takes ExampleShapes .*got dict"):
        write_shapes(tmp_path / "a.npz", {"neutral": sh.neutral, "deltas": sh.deltas})
    assert list(tmp_path.iterdir()) == []


def test_not_an_archive_pickle_and_missing(tmp_path):
    p = tmp_path / "x.npz"
    p.write_text("neutral,deltas\n")
    with pytest.raises(RigError, match="expected a .npz archive"):
        read_shapes(p)
    np.savez(tmp_path / "obj.npz", neutral=np.array([object()], dtype=object), deltas=np.zeros((1, 1, 3)))
    with pytest.raises(RigError, match="without pickle"):
        read_shapes(tmp_path / "obj.npz")
    with pytest.raises(FileNotFoundError):
        read_shapes(tmp_path / "missing.npz")
    # a zip member that is not a .npy: np.load hands back raw bytes
    with zipfile.ZipFile(tmp_path / "raw.npz", "w") as z:
        z.writestr("neutral", b"not an array")
    with pytest.raises(RigError, match="expected numpy arrays"):
        read_shapes(tmp_path / "raw.npz")
