"""Records are validated on construction, immutable, and keep NaN as NaN."""

from __future__ import annotations

import numpy as np
import pytest

from mimika.engine import FIDUCIAL_NAMES, Fiducials, MarkerLayout, Take
from mimika.errors import LayoutError, MimikaError, RecordError


def _take(F=4, m=3, **kw):
    pos = np.arange(F * m * 3, dtype=float).reshape(F, m, 3)
    return Take(tuple(f"M{i}" for i in range(m)), pos, kw.pop("rate", 60.0), **kw)


def test_take_holds_a_read_only_copy():
    pos = np.zeros((2, 2, 3))
    t = Take(("a", "b"), pos, 60)
    pos[0, 0, 0] = 5.0
    assert t.positions[0, 0, 0] == 0.0
    with pytest.raises(ValueError):
        t.positions[0, 0, 0] = 1.0


def test_take_derived_fields():
    t = _take(F=61, first_frame=10)
    assert t.n_frames == 61 and t.n_markers == 3
    np.testing.assert_allclose(t.duration, 1.0)
    assert t.frames[0] == 10 and t.frames[-1] == 70
    np.testing.assert_allclose(t.times[-1], 1.0)


def test_partial_nan_sample_becomes_all_nan():
    pos = np.ones((2, 2, 3))
    pos[1, 0, 1] = np.nan
    t = Take(("a", "b"), pos, 30)
    assert np.isnan(t.positions[1, 0]).all()
    np.testing.assert_array_equal(t.missing, [[False, False], [True, False]])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(labels=("a", "a"), positions=np.zeros((1, 2, 3)), rate=60), "duplicates"),
        (dict(labels=(), positions=np.zeros((1, 0, 3)), rate=60), "at least one marker"),
        (dict(labels=("a",), positions=np.zeros((1, 2, 3)), rate=60), r"\(\*, 1, 3\)"),
        (dict(labels=("a",), positions=np.zeros((0, 1, 3)), rate=60), "at least one frame"),
        (dict(labels=("a",), positions=np.zeros((1, 1, 3)), rate=0), "positive"),
        (dict(labels=("a",), positions=np.zeros((1, 1, 3)), rate=float("nan")), "positive"),
        (dict(labels=("a",), positions=np.full((1, 1, 3), np.inf), rate=60), "infinite"),
        (dict(labels=("a",), positions=np.zeros((1, 1, 3)), rate=60, units="m"), "mm"),
        (dict(labels=("a",), positions=np.zeros((1, 1, 3)), rate=60, residuals=np.zeros((2, 1))), "residuals"),
    ],
)
def test_take_refuses_bad_fields(kwargs, match):
    with pytest.raises(RecordError, match=match):
        Take(**kwargs)


def test_take_select_and_unknown_label():
    t = _take()
    np.testing.assert_allclose(t.select(["M2", "M0"]), t.positions[:, [2, 0]])
    with pytest.raises(MimikaError, match="'nope' is not in the take"):
        t.index("nope")


def test_layout_validates_names_groups_and_triangles():
    lay = MarkerLayout(("a", "b", "c"), fiducials={"a": "pronasale"}, groups={"rigid": ("a", "b")}, triangles=(("a", "b", "c"),))
    assert lay.rigid == ("a", "b") and lay.marker_on("pronasale") == "a" and lay.group_of("b") == ("rigid",)
    with pytest.raises(LayoutError, match="must be one of"):
        MarkerLayout(("a",), fiducials={"a": "nose"})
    with pytest.raises(LayoutError, match="not in the layout"):
        MarkerLayout(("a",), groups={"g": ("z",)})
    with pytest.raises(LayoutError, match="three different markers"):
        MarkerLayout(("a", "b"), triangles=(("a", "b", "b"),))
    with pytest.raises(LayoutError, match="several on"):
        MarkerLayout(("a", "b"), fiducials={"a": "nasion", "b": "nasion"})
    with pytest.raises(LayoutError, match=r"lacks layout markers \['c'\]"):
        lay.check_take(("a", "b"))


def test_fiducials_record():
    pts = np.arange(6.0).reshape(2, 3)
    f = Fiducials(FIDUCIAL_NAMES[:2], pts)
    np.testing.assert_allclose(f["nasion"], [3, 4, 5])
    assert "pronasale" in f and len(f) == 2 and list(f) == list(FIDUCIAL_NAMES[:2])
    np.testing.assert_allclose(f.confidence, [1, 1])
    with pytest.raises(KeyError):
        f["chin"]
    with pytest.raises(RecordError, match="finite"):
        Fiducials(("a",), [[np.nan, 0, 0]])


def test_a_missing_sample_has_no_residual():
    pos = np.ones((2, 2, 3))
    t = Take(("a", "b"), pos, 30, residuals=np.zeros((2, 2)))
    pos[1, 1] = np.nan
    t2 = t.replace(positions=pos)
    np.testing.assert_array_equal(np.isnan(t2.residuals), [[False, False], [False, True]])


def test_clip_keeps_the_frames_named_with_their_numbers_and_residuals():
    t = _take(F=20, first_frame=10, residuals=np.arange(60, dtype=float).reshape(20, 3))
    c = t.clip(12, 15)
    assert c.first_frame == 12 and c.n_frames == 4 and c.labels == t.labels and c.rate == t.rate
    np.testing.assert_array_equal(c.positions, t.positions[2:6])
    np.testing.assert_array_equal(c.residuals, t.residuals[2:6])
    np.testing.assert_array_equal(c.frames, np.arange(12, 16))
    assert t.clip(last=10).n_frames == 1 and t.clip(25).frames[-1] == 29 and t.clip().n_frames == 20
    assert _take(F=5).clip(2, 3).residuals is None
    for a, b, needle in ((9, 12, "clip must name frames of the take (10..29), first <= last, got 9..12"),
                         (15, 12, "got 15..12"), (10, 30, "got 10..30"), (10.5, 12, "first frame must be a whole number")):
        with pytest.raises(RecordError) as exc:
            t.clip(a, b)
        assert needle in str(exc.value)
