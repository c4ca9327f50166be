"""Head stabilisation (METHOD.md §10): known rigid motion recovered, residuals on AnimFace."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.transform import Rotation

from mimika.engine import MarkerLayout, Take, apply_transforms, stabilize, stabilize_report
from mimika.errors import LayoutError, RecordError
from mimika.io import read_layout, read_take

TAKES = ("Cheeks", "Eyebrows", "Jaw", "Nose")


LABELS = ("R0", "R1", "R2", "R3", "lip", "brow", "jaw")
LAYOUT = MarkerLayout(labels=LABELS, groups={"rigid": ("R0", "R1", "R2", "R3")})


def moving_head(rng, F=30):
    """A head-space take (rigid markers still, the others moving) and random head transforms."""
    head = np.repeat(rng.normal(scale=50.0, size=(1, len(LABELS), 3)), F, axis=0)
    head[:, 4:] += np.cumsum(rng.normal(scale=0.5, size=(F, 3, 3)), axis=0)  # expression motion
    head[0, 4:] = head[1, 4:]
    T = np.tile(np.eye(4), (F, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=0.4, size=(F, 3))).as_matrix()
    T[:, :3, 3] = rng.normal(scale=100.0, size=(F, 3))
    T[0] = np.eye(4)  # head space is the neutral frame's pose
    return head, T


@given(seed=st.integers(0, 2**32 - 1))
def test_known_rigid_motion_is_recovered(seed):
    rng = np.random.default_rng(seed)
    head, T = moving_head(rng)
    capture = Take(LABELS, apply_transforms(head, T), 60.0)
    out, T_est, rep = stabilize_report(capture, LAYOUT)
    assert_allclose(T_est, T, atol=1e-6)
    assert_allclose(out.positions, head, atol=1e-6)
    assert_allclose(apply_transforms(out.positions, T_est), capture.positions, atol=1e-6)
    assert_allclose(rep.residual, 0.0, atol=1e-6)
    assert not rep.failed.any()


def test_neutral_frame_other_than_zero():
    rng = np.random.default_rng(1)
    head, T = moving_head(rng)
    capture = Take(LABELS, apply_transforms(head, T), 60.0)
    out, T_est = stabilize(capture, LAYOUT, neutral_frame=5)
    assert_allclose(T_est[5], np.eye(4), atol=1e-9)
    assert_allclose(out.positions[5], capture.positions[5], atol=1e-9)
    assert_allclose(apply_transforms(out.positions, T_est), capture.positions, atol=1e-6)


@given(seed=st.integers(0, 2**32 - 1))
def test_a_reference_from_another_take_defines_head_space(seed):
    """reference= (another take's rigid markers at its neutral): the head space is that take's
    capture space there, so a second take of the same head moved by a known rigid motion is
    recovered in the first one's head space, whatever its own first frame is."""
    rng = np.random.default_rng(seed)
    head, T = moving_head(rng)
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix()
    M[:3, 3] = rng.normal(scale=80.0, size=3)  # the calibration take's neutral pose in capture space
    ref = apply_transforms(head[0, :4], M)
    capture = Take(LABELS, apply_transforms(head, T), 60.0)  # this take: head space = its frame 0
    out, T_est = stabilize(capture, LAYOUT, reference=ref)
    assert_allclose(T_est, T @ np.linalg.inv(M), atol=1e-6)
    assert_allclose(out.positions, apply_transforms(head, M), atol=1e-6)


@pytest.mark.parametrize(("ref", "needle"), [
    (np.zeros((3, 3)), "reference must be the 4 rigid markers' positions, shape (4, 3), got (3, 3)"),
    (np.array([[0, 0, 0], [1, 0, 0], [np.nan] * 3, [np.nan] * 3], float), "the reference needs >= 3 valid rigid markers, got 2"),
    (np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0], [30, 0.001, 0]], float), "lie nearly on one line in the reference"),
    ([["a", "b", "c"]] * 4, "reference must be the 4 rigid markers' positions, numbers, got list"),
])
def test_a_reference_that_cannot_define_head_space_is_refused(ref, needle):
    capture = Take(LABELS, moving_head(np.random.default_rng(2))[0], 60.0)
    with pytest.raises(RecordError) as exc:
        stabilize(capture, LAYOUT, reference=ref)
    assert needle in str(exc.value)


def test_missing_rigid_markers_are_left_out_and_too_few_fail():
    rng = np.random.default_rng(2)
    head, T = moving_head(rng)
    pos = apply_transforms(head, T)
    pos[3, 0] = np.nan  # three rigid markers left: still exact
    pos[7, 0] = pos[7, 1] = np.nan  # two left: the frame fails
    pos[9, 5] = np.nan  # a missing non-rigid marker stays missing
    capture = Take(LABELS, pos, 60.0)
    before = np.array(capture.positions)
    out, T_est, rep = stabilize_report(capture, LAYOUT)
    assert_array_equal(capture.positions, before)
    assert_allclose(T_est[3], T[3], atol=1e-6)
    assert_allclose(out.positions[3, 1:], head[3, 1:], atol=1e-6)
    assert_array_equal(rep.failed, np.arange(30) == 7)
    assert np.isnan(T_est[7]).all() and np.isnan(out.positions[7]).all() and np.isnan(rep.residual[7])
    assert np.isnan(out.positions[9, 5]).all() and np.isfinite(out.positions[9, :5]).all()
    assert any("1 frames with < 3 valid rigid markers" in line for line in rep.lines())


def test_residual_measures_non_rigid_motion():
    rng = np.random.default_rng(3)
    head, T = moving_head(rng)
    head[10, 0] += np.array([0.0, 2.0, 0.0])  # one rigid marker slides 2 mm in one frame
    _, _, rep = stabilize_report(Take(LABELS, apply_transforms(head, T), 60.0), LAYOUT)
    assert rep.residual[10] > 0.5 and rep.residual[10] < 2.0
    assert_allclose(np.delete(rep.residual, 10), 0.0, atol=1e-6)


def test_bad_layouts_and_frames_say_what_came():
    take = Take(LABELS, np.random.default_rng(0).normal(size=(3, len(LABELS), 3)), 60.0)
    with pytest.raises(LayoutError, match=">= 3 markers in the layout group 'rigid'"):
        stabilize(take, MarkerLayout(labels=LABELS, groups={"rigid": ("R0", "R1")}))
    with pytest.raises(LayoutError, match="lacks the rigid markers"):
        stabilize(Take(LABELS[1:], take.positions[:, 1:], 60.0), MarkerLayout(labels=LABELS, groups={"rigid": LABELS[:3]}))
    with pytest.raises(RecordError, match="neutral_frame must be a row"):
        stabilize(take, LAYOUT, neutral_frame=3)


# Residual RMS over the rigid markers (ForeHead_M/L/R, NoseTop) after stabilisation, mm,
# measured on the four AnimFace takes (median, 95th percentile, max):
# Cheeks 0.79 1.41 1.61 | Eyebrows 1.36 3.80 3.91 | Jaw 0.27 0.45 1.15 | Nose 0.46 3.04 3.34
# The forehead skin moves with the brows; the Eyebrows take shows it. Bounds: 1.3 x measured.
BOUNDS = {"Cheeks": (1.05, 2.1), "Eyebrows": (1.8, 5.1), "Jaw": (0.36, 1.5), "Nose": (0.6, 4.4)}


@pytest.mark.parametrize("name", TAKES)
def test_animface_forehead_residual(animface_dir, layout_path, name):
    take = read_take(animface_dir / f"{name}.csv")
    layout = read_layout(layout_path)
    out, T, rep = stabilize_report(take, layout)
    assert np.isfinite(T).all() and not rep.failed.any()
    assert np.median(rep.residual) < BOUNDS[name][0]
    assert rep.residual.max() < BOUNDS[name][1]
    # in head space the forehead barely moves, while in capture space it travels centimetres
    fh = ["ForeHead_M", "ForeHead_L", "ForeHead_R"]
    raw = np.linalg.norm(take.select(fh) - take.select(fh)[0], axis=-1).max()
    still = np.linalg.norm(out.select(fh) - out.select(fh)[0], axis=-1).max()
    assert raw > 5.0
    assert still < 0.35 * raw
    assert_allclose(apply_transforms(out.positions, T), take.positions, atol=1e-9)


# found by a mutation review: the suite missed a change here
def test_stabilize_residual_is_rms_over_the_valid_rigid_markers():
    labels = ("R0", "R1", "R2", "R3", "lip")
    lay = MarkerLayout(labels=labels, groups={"rigid": labels[:4]})
    rng = np.random.default_rng(3)
    head = np.repeat(rng.normal(scale=50.0, size=(1, 5, 3)), 12, axis=0)
    head[10, 1] += [0.0, 2.0, 0.0]
    T = np.tile(np.eye(4), (12, 1, 1))
    T[1:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=0.3, size=(11, 3))).as_matrix()
    pos = apply_transforms(head, T)
    pos[10, 0] = np.nan  # 3 valid rigid markers in frame 10
    _, T_est, rep = stabilize_report(Take(labels, pos, 60.0), lay)
    fit = apply_transforms(pos[0, 1:4], T_est[10])
    want = np.sqrt(((fit - pos[10, 1:4]) ** 2).sum(-1).mean())
    np.testing.assert_allclose(rep.residual[10], want, rtol=1e-9)


def test_rigid_markers_nearly_on_a_line_are_refused_not_fitted_anyhow():
    """Found by a fuzz of the API: 3 rigid markers 1 µm off a line gave a 73° head turn for a true
    40°, with a residual under 0.1 mm. The neutral frame refuses them; a frame left with such a
    subset (the off-line marker missing) fails as a frame with too few markers does."""
    labels = ("R1", "R2", "R3", "X")
    rest = np.array([[0.0, 0, 0], [30, 0, 0], [60, 0.001, 0], [30, -50, 20]])
    R = Rotation.from_euler("y", [[0], [10], [20]], degrees=True).as_matrix()
    pos = np.einsum("fij,mj->fmi", R, rest)
    with pytest.raises(RecordError, match=r"lie nearly on one line in the neutral frame \(spread 0.000"):
        stabilize_report(Take(labels, pos, 60.0), MarkerLayout(labels, groups={"rigid": labels[:3]}))
    # four rigid markers, the off-line one missing in frame 2: that frame fails, the others fit
    gone = pos.copy()
    gone[2, 3] = np.nan
    head, T, rep = stabilize_report(Take(labels, gone, 60.0), MarkerLayout(labels, groups={"rigid": labels}))
    assert_array_equal(np.isnan(T).all(axis=(1, 2)), [False, False, True])
    assert_allclose(T[1, :3, :3], R[1], atol=1e-9)


# found by a mutation review: the suite missed a change here
def test_a_rigid_marker_missing_in_the_neutral_frame_is_left_out_of_every_fit():
    """A pair needs the marker in the neutral frame too: with R3 missing there, every frame is fitted
    on R0-R2 (still exact for a rigid head), including the frames in which R3 is seen."""
    rng = np.random.default_rng(5)
    head, T = moving_head(rng)
    pos = apply_transforms(head, T)
    pos[0, 3] = np.nan
    pos[6, 1] = np.nan  # R1 missing as well: R0, R2 and R3 are seen, but R3 has no neutral
    out, T_est, rep = stabilize_report(Take(LABELS, pos, 60.0), LAYOUT)
    assert_array_equal(rep.failed, np.arange(30) == 6)
    ok = ~rep.failed
    assert_allclose(T_est[ok], T[ok], atol=1e-6)
    assert_allclose(out.positions[ok][:, 4:], head[ok][:, 4:], atol=1e-6)
    assert_allclose(rep.residual[ok], 0.0, atol=1e-6)
