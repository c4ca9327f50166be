"""The frame-diff engine behind ``mimika diff``: compare rendered frames, point caches, marker
takes and shape curves.

Images are compared per pixel as the largest absolute difference over the RGBA channels, in
[0, 1] units for PNG (8-bit values / 255) and in linear scene units for EXR (its RGBA; its Z
and N passes too when ``depth_tolerance`` and ``normal_tolerance`` are given). A frame passes when
the fraction of pixels whose difference exceeds ``threshold`` is at most ``max_fraction``
(defaults 2/255 and 0.1 %). Also reported: the maximum difference, RMSE, PSNR (peak 1) and the
FLIP mean where the optional ``flip-evaluator`` package is importable.

Bad input (a missing frame, a size mismatch, an unreadable file) raises
:class:`~mimika.errors.RenderError` naming the file; a comparison that ran and failed is a
report with ``passed = False``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mimika._atomic import check_not_input
from mimika.engine._readonly import read_only
from mimika.errors import NPZ_READ_ERRORS, RenderError
from mimika.render.images import _exr_rgba, read_exr, read_image, write_png

try:  # optional perceptual metric (NVIDIA FLIP); not a dependency
    import flip_evaluator
except ImportError:
    flip_evaluator = None

__all__ = [
    "IMAGE_SUFFIXES",
    "FrameDiff",
    "DiffReport",
    "GeometryDiff",
    "DEFAULT_THRESHOLD",
    "DEFAULT_MAX_FRACTION",
    "HAVE_FLIP",
    "compare_images",
    "heatmap",
    "collect_frames",
    "compare_sequences",
    "compare_point_caches",
    "compare_points",
    "compare_takes",
    "compare_curves",
    "load_point_cache",
]

DEFAULT_THRESHOLD = 2.0 / 255.0
DEFAULT_MAX_FRACTION = 0.001
HAVE_FLIP = flip_evaluator is not None
#: The frames a folder comparison reads; other files in the folder are not its input.
IMAGE_SUFFIXES = (".png", ".exr")


@dataclass(frozen=True)
class FrameDiff:
    """The comparison of one frame (differences in [0, 1] units for PNG)."""

    frame: int | None
    ref: str
    out: str
    max_abs: float
    fraction_over: float
    pixels_over: int
    rmse: float
    psnr: float
    flip_mean: float | None
    passed: bool
    heatmap: str | None = None
    #: EXR data passes compared beside the colour (``depth_tolerance``, ``normal_tolerance``):
    #: ``{"Z": {"max_abs", "fraction_over", "tolerance", "passed"}, "N": {...}}``, else None.
    passes: Mapping[str, Mapping[str, object]] | None = None
    #: Mean of ``out - ref`` over every channel of every pixel, each value capped at
    #: +-``threshold`` (image units): a global shift (a light, a gain) that stays under the
    #: per-pixel threshold shows here; an edge that flips either way does not.
    mean_shift: float = 0.0

    def __post_init__(self) -> None:
        if self.passes is not None:  # read-only, as the engine's records' mappings (CONVENTIONS.md)
            object.__setattr__(self, "passes", read_only(dict(self.passes)))


@dataclass(frozen=True)
class DiffReport:
    """A sequence comparison: its frames, the tolerances and the verdict."""

    threshold: float
    max_fraction: float
    frames: tuple[FrameDiff, ...]
    flip_available: bool = HAVE_FLIP
    depth_tolerance: float | None = None
    normal_tolerance: float | None = None
    max_shift: float | None = None

    @property
    def passed(self) -> bool:
        return all(f.passed for f in self.frames)

    @property
    def failed(self) -> tuple[FrameDiff, ...]:
        return tuple(f for f in self.frames if not f.passed)

    def as_dict(self) -> dict:
        return {
            "passed": self.passed,
            "threshold": self.threshold,
            "max_fraction": self.max_fraction,
            "max_shift": self.max_shift,
            "depth_tolerance": self.depth_tolerance,
            "normal_tolerance": self.normal_tolerance,
            "flip_available": self.flip_available,
            "n_frames": len(self.frames),
            "n_failed": len(self.failed),
            "frames": [asdict(f) for f in self.frames],
        }


#: Image units of integer images: a value divided by this is 0..1 (float images are as they are).
_INT_SCALE = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}


def _as_unit(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    scale = _INT_SCALE.get(a.dtype)
    return a.astype(np.float64) if scale is None else a.astype(np.float64) / scale


def _int_differences(ra: np.ndarray, rb: np.ndarray, scale: float) -> tuple[np.ndarray, float]:
    """Integer fast path: the (H, W) difference and the MSE of two same-shape uint8/uint16 images.

    Bit-identical to the float path: ``|a - b|`` is exact in the images' own dtype, the channel
    maximum commutes with the (monotonic) division by ``scale``, and the MSE is the mean of the
    same (H, W, C) float64 array of squares, so numpy sums it in the same order.
    """
    diff = np.maximum(ra, rb)
    diff -= np.minimum(ra, rb)  # |a - b|, no wrap-around
    if diff.ndim == 3:
        m = diff[..., 0].copy()
        for c in range(1, diff.shape[-1]):  # channels, not pixels
            np.maximum(m, diff[..., c], out=m)
    else:
        m = diff
    per_px = m / scale  # (H, W) float64
    if not m.any():
        return per_px, 0.0
    d = diff / scale
    np.square(d, out=d)
    return per_px, float(np.mean(d))


def compare_images(ref, out, *, threshold: float = DEFAULT_THRESHOLD, max_fraction: float = DEFAULT_MAX_FRACTION,
                   frame=None, ref_name: str = "", out_name: str = "", max_shift: float | None = None
                   ) -> tuple[FrameDiff, np.ndarray]:
    """Compare two (H, W, C) images; returns the :class:`FrameDiff` and the (H, W) difference.

    The per-pixel difference is ``max_c |ref - out|`` in image units: uint8 scaled by 1/255,
    uint16 by 1/65535, float as it is. Non-finite values (EXR ``inf``) compare equal when both
    are the same, else count as a difference of inf. Two uint8 (or two uint16) images take an
    integer path with the same results. With ``max_shift`` the frame also fails when the mean
    signed difference (:attr:`FrameDiff.mean_shift`) is beyond +-``max_shift``.
    """
    ra, rb = np.asarray(ref), np.asarray(out)
    if ra.shape != rb.shape:
        raise RenderError(f"image sizes differ: {ref_name or 'ref'} is {ra.shape[1]}x{ra.shape[0]}x{ra.shape[2] if ra.ndim == 3 else 1}, "
                          f"{out_name or 'out'} is {rb.shape[1]}x{rb.shape[0]}x{rb.shape[2] if rb.ndim == 3 else 1}")
    scale = _INT_SCALE.get(ra.dtype, 1.0) if ra.dtype == rb.dtype else 1.0
    if (ra.dtype == rb.dtype and ra.dtype in _INT_SCALE and ra.ndim in (2, 3) and ra.size
            and ra.flags.c_contiguous and rb.flags.c_contiguous):
        per_px, mse = _int_differences(ra, rb, scale)
        a = b = None  # scaled images only if FLIP wants them
    else:
        if scale != 1.0:  # integers, exact: |a - b| / 255 is 2/255 for 2 levels
            a, b = ra.astype(np.int32), rb.astype(np.int32)
        else:
            a, b = _as_unit(ra), _as_unit(rb)
        same = (a == b) | (np.isnan(a) & np.isnan(b))
        with np.errstate(invalid="ignore"):
            d = np.where(same, 0.0, np.abs(a - b) / scale)
        d = np.where(np.isnan(d), np.inf, d)
        per_px = d.max(axis=-1) if d.ndim == 3 else d  # (H, W)
        finite = np.isfinite(d)
        mse = float(np.mean(np.where(finite, d, 0.0) ** 2)) if finite.all() else float("inf")
    over = int((per_px > threshold).sum())
    frac = over / per_px.size
    rmse = float(np.sqrt(mse))
    psnr = float("inf") if mse == 0 else (10.0 * np.log10(1.0 / mse) if np.isfinite(mse) else 0.0)
    flip = None
    if HAVE_FLIP and ra.ndim == 3:
        a, b = (ra / scale, rb / scale) if a is None else (a / scale, b / scale)
        if np.isfinite(a).all() and np.isfinite(b).all():
            try:
                _, flip, _ = flip_evaluator.evaluate(np.ascontiguousarray(a[..., :3], np.float32),
                                                     np.ascontiguousarray(b[..., :3], np.float32), "LDR")
                flip = float(flip)
            except (RuntimeError, ValueError, TypeError):
                flip = None
    shift = _mean_shift(ra, rb, threshold, scale)
    passed = frac <= max_fraction and (max_shift is None or abs(shift) <= max_shift)
    fd = FrameDiff(frame=frame, ref=ref_name, out=out_name, max_abs=float(per_px.max()), fraction_over=frac,
                   pixels_over=over, rmse=rmse, psnr=psnr, flip_mean=flip, passed=passed, mean_shift=shift)
    return fd, per_px


def _mean_shift(ra: np.ndarray, rb: np.ndarray, threshold: float, scale: float) -> float:
    """Mean of ``clip(out - ref, -threshold, threshold)`` in image units; non-finite values
    (EXR ``inf``) that differ count as +-threshold, equal ones as 0."""
    if ra.size == 0:
        return 0.0
    if scale != 1.0:  # integers, exact
        d = (rb.astype(np.int64) - ra.astype(np.int64)) / scale
    else:
        a, b = ra.astype(np.float64), rb.astype(np.float64)
        same = (a == b) | (np.isnan(a) & np.isnan(b))
        with np.errstate(invalid="ignore"):
            d = np.where(same, 0.0, b - a)
        d = np.nan_to_num(d, nan=threshold)  # NaN against a number: a difference, of unknown sign
    return float(np.clip(d, -threshold, threshold).mean())


def heatmap(per_px, *, threshold: float = DEFAULT_THRESHOLD) -> np.ndarray:
    """(H, W) differences -> (H, W, 3) uint8 heat map.

    Dark blue below the threshold (brighter with the difference), then red at the threshold
    through yellow at 8x the threshold to white at 32x.
    """
    d = np.nan_to_num(np.asarray(per_px, dtype=np.float64), nan=np.inf, posinf=1e9)
    t = max(float(threshold), 1e-12)
    img = np.zeros(d.shape + (3,), dtype=np.float64)
    low = d <= t
    img[low] = np.stack([np.zeros(low.sum()), np.zeros(low.sum()), 0.15 + 0.45 * d[low] / t], axis=-1)
    s = np.clip(np.log2(np.maximum(d[~low], t) / t) / 5.0, 0.0, 1.0)  # 0 at t, 1 at 32 t
    img[~low] = np.stack([0.6 + 0.4 * np.clip(s * 2, 0, 1), np.clip(s * 5 / 3 - 0.2, 0, 1), np.clip(s * 2 - 1, 0, 1)], axis=-1)
    return np.round(img * 255).astype(np.uint8)


_NUMBER = re.compile(r"(\d+)(?!.*\d)")


def collect_frames(path: str | os.PathLike, suffix: str | None = None) -> dict[int | None, Path]:
    """Frames of a single image file (``{None: path}``) or a folder (``{frame: path}``).

    In a folder, a file's frame is the last run of digits in its name; files without one are
    skipped, and with ``suffix`` (``".png"`` or ``".exr"``) so are files of the other kind. Two
    files with the same frame number are refused.
    """
    if suffix is not None and suffix not in IMAGE_SUFFIXES:
        raise RenderError(f"suffix must be one of {list(IMAGE_SUFFIXES)}, got {suffix!r}")
    p = Path(path)
    if p.is_file():
        if p.suffix.lower() not in IMAGE_SUFFIXES:
            raise RenderError(f"{p}: expected a .png or .exr image, got {p.suffix or 'no suffix'!r}")
        return {None: p}
    if not p.exists():
        raise RenderError(f"{p}: no such file or folder")
    frames: dict[int | None, Path] = {}
    for f in sorted(p.iterdir()):
        if f.suffix.lower() not in ((suffix,) if suffix else IMAGE_SUFFIXES) or not f.is_file():
            continue
        m = _NUMBER.search(f.stem)
        if m is None:
            continue
        k = int(m.group(1))
        if k in frames:
            hint = "; compare one kind with --ext png or --ext exr" if frames[k].suffix.lower() != f.suffix.lower() else ""
            raise RenderError(f"{p}: frame {k} appears twice ({frames[k].name}, {f.name}){hint}")
        frames[k] = f
    if not frames:
        others = sorted({f.suffix.lower() for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES} - {suffix})
        if suffix and others:
            raise RenderError(f"{p}: expected numbered {suffix} frames (the kind compared; --ext picks it), "
                              f"found none, only {', '.join(others)} files")
        raise RenderError(f"{p}: expected numbered .png or .exr frames, found none")
    return frames


def _heatmap_name(k: int | None) -> str:
    return "diff.png" if k is None else f"diff.{k:04d}.png"


def _folder_kind(path) -> str | None:
    """The one image suffix of a folder's frames, None for a file or a folder with both kinds."""
    p = Path(path)
    if not p.is_dir():
        return None
    kinds = {f.suffix.lower() for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file()}
    return kinds.pop() if len(kinds) == 1 else None


def compare_sequences(ref, out, *, threshold: float = DEFAULT_THRESHOLD, max_fraction: float = DEFAULT_MAX_FRACTION,
                      heatmap_dir=None, suffix: str | None = None, depth_tolerance: float | None = None,
                      normal_tolerance: float | None = None, max_shift: float | None = None) -> DiffReport:
    """Compare two frame sequences (or two single images) matched by frame number.

    Parameters
    ----------
    ref, out : path
        Image files or folders of numbered frames.
    threshold : float
        Per-pixel difference counted as a change (image units; 2/255 by default).
    max_fraction : float
        Largest allowed fraction of changed pixels per frame (0.001 = 0.1 %).
    heatmap_dir : path, optional
        Where to write ``diff.<frame>.png`` heat maps of the failing frames.
    suffix : ``".png"`` or ``".exr"``, optional
        Compare only frames of this kind in folders. Default: the kind of ``ref``'s frames when
        it holds one kind (a folder ``mimika render --exr`` wrote holds both beside each other).
    max_shift : float, optional
        Also fail a frame whose mean signed difference (each value capped at +-``threshold``) is
        beyond +-``max_shift``: a shift of a step over much of the picture (a light, a gain) that
        the per-pixel threshold lets through. ``0.05/255`` catches a 1 % light change.
    depth_tolerance, normal_tolerance : float, optional
        EXR frames only: also compare the ``Z`` channel (a change over ``depth_tolerance`` scene
        units, mm, counts; ``inf``, no surface, equals only ``inf``) and the ``N`` channels
        (over ``normal_tolerance`` in any component), each on all but ``max_fraction`` of the
        pixels. A frame passes when its colour and every pass compared do.

    Raises
    ------
    RenderError
        Frames missing on either side (named), sizes that differ, unreadable files.
    """
    if not threshold >= 0:
        raise RenderError(f"threshold must be >= 0, got {threshold}")
    if not 0 <= max_fraction <= 1:
        raise RenderError(f"max_fraction must lie in [0, 1], got {max_fraction}")
    if max_shift is not None and not max_shift >= 0:
        raise RenderError(f"max_shift must be >= 0, got {max_shift}")
    data_passes = {k: float(t) for k, t in (("Z", depth_tolerance), ("N", normal_tolerance)) if t is not None}
    for k, t in data_passes.items():
        if not t >= 0:
            raise RenderError(f"{'depth' if k == 'Z' else 'normal'}_tolerance must be >= 0, got {t}")
    if suffix is None:
        suffix = _folder_kind(ref)
    rf, of = collect_frames(ref, suffix), collect_frames(out, suffix)
    if data_passes:
        png = [str(p) for p in (*rf.values(), *of.values()) if p.suffix.lower() != ".exr"]
        if png:
            raise RenderError(f"depth and normal tolerances compare EXR passes, got {png[0]} (compare EXR frames, --ext exr)")
    if (None in rf) != (None in of):
        if len(rf) == 1 and len(of) == 1:
            rf, of = {None: next(iter(rf.values()))}, {None: next(iter(of.values()))}
        else:
            raise RenderError(f"compare a file with a file and a folder with a folder, got {ref} and {out}")
    missing_out = sorted(k for k in rf if k not in of)
    missing_ref = sorted(k for k in of if k not in rf)
    if missing_out or missing_ref:
        parts = []
        if missing_out:
            parts.append(f"{out} lacks frames {missing_out[:10]}{' ...' if len(missing_out) > 10 else ''}")
        if missing_ref:
            parts.append(f"{ref} lacks frames {missing_ref[:10]}{' ...' if len(missing_ref) > 10 else ''}")
        raise RenderError("frames do not match: " + "; ".join(parts))
    if heatmap_dir is not None:  # every heat map that may be written, against every compared file
        inputs = list(rf.values()) + list(of.values())
        for k in rf:
            check_not_input(Path(heatmap_dir) / _heatmap_name(k), inputs)
    results = []
    for k in sorted(rf, key=lambda x: -1 if x is None else x):  # frames, not pixels
        if data_passes:  # EXRs (checked above), each read once for its colour and its passes
            ea, eb = read_exr(rf[k]), read_exr(of[k])
            a, b = _exr_rgba(ea, rf[k]), _exr_rgba(eb, of[k])
        else:
            a, b = read_image(rf[k]), read_image(of[k])
        if (a.dtype == np.uint8) != (b.dtype == np.uint8):
            raise RenderError(f"cannot compare an 8-bit PNG with a float EXR: {rf[k]} and {of[k]}")
        fd, per_px = compare_images(a, b, threshold=threshold, max_fraction=max_fraction, frame=k,
                                    ref_name=str(rf[k]), out_name=str(of[k]), max_shift=max_shift)
        if data_passes:
            fd = _with_data_passes(fd, (rf[k], ea), (of[k], eb), data_passes, max_fraction)
        if not fd.passed and heatmap_dir is not None:
            hp = write_png(Path(heatmap_dir) / _heatmap_name(k), heatmap(per_px, threshold=threshold))
            fd = FrameDiff(**{**asdict(fd), "heatmap": str(hp)})
        results.append(fd)
    return DiffReport(threshold=float(threshold), max_fraction=float(max_fraction), frames=tuple(results),
                      depth_tolerance=data_passes.get("Z"), normal_tolerance=data_passes.get("N"),
                      max_shift=None if max_shift is None else float(max_shift))


def _with_data_passes(fd: FrameDiff, ref: tuple[Path, dict], out: tuple[Path, dict], tolerances: dict,
                      max_fraction: float) -> FrameDiff:
    """``fd`` with the EXR passes named in ``tolerances`` (``Z``, ``N``) compared, and its verdict;
    ``ref`` and ``out`` are (path, :func:`read_exr` channels)."""
    (ref, ra), (out, rb) = ref, out
    passes = {}
    for name, tol in tolerances.items():
        for path, d in ((ref, ra), (out, rb)):
            if name not in d:
                raise RenderError(f"{path}: expected a {name} pass to compare (mimika render --exr writes one), got "
                                  f"channels {sorted(d)}")
        a, b = ra[name], rb[name]
        if a.ndim == 2:  # Z: one channel
            a, b = a[..., None], b[..., None]
        pd, _ = compare_images(a, b, threshold=tol, max_fraction=max_fraction, ref_name=str(ref), out_name=str(out))
        passes[name] = {"max_abs": pd.max_abs, "fraction_over": pd.fraction_over, "tolerance": tol, "passed": pd.passed}
    return FrameDiff(**{**asdict(fd), "passes": passes, "passed": fd.passed and all(v["passed"] for v in passes.values())})


def load_point_cache(path: str | os.PathLike) -> np.ndarray:
    """(F, n, 3) float64 points from ``.npy`` or ``.npz`` (its ``points`` array, else its only one).

    Loaded with ``allow_pickle=False``; a (n, 3) array is one frame.
    """
    p = Path(path)
    with open(p, "rb") as fh:  # FileNotFoundError propagates: the CLI names the file
        magic = fh.read(6)
    if not (magic == b"\x93NUMPY" or magic[:4] == b"PK\x03\x04"):  # else np.load would guess "pickled data"
        raise RenderError(f"{p}: expected a .npy/.npz point cache, got a file that is neither (it starts {magic!r})")
    try:
        z = np.load(p, allow_pickle=False)
        if isinstance(z, np.lib.npyio.NpzFile):
            with z:
                keys = list(z.keys())
                key = "points" if "points" in keys else (keys[0] if len(keys) == 1 else None)
                if key is None:
                    raise RenderError(f"{p}: expected an array 'points' or a single array, got {keys}")
                a = z[key]
        else:
            a = z
    except FileNotFoundError:
        raise
    except NPZ_READ_ERRORS as exc:
        raise RenderError(f"{p}: expected a .npy/.npz point cache, got an unreadable file ({exc})") from None
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise RenderError(f"{p}: expected a numeric point cache, got dtype {a.dtype}")
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[2] != 3:
        raise RenderError(f"{p}: a point cache must be (F, n, 3) or (n, 3), got {a.shape}")
    return a


@dataclass(frozen=True)
class GeometryDiff:
    """A point-cache comparison: per-frame largest point distance (mm).

    ``frames`` labels the frames (a USD file's time codes); ``None``: 0, 1, 2, ... (a cache's rows).
    ``worst_point`` is the point index of each frame's largest distance (None: not given).
    """

    tolerance: float
    max_distance: tuple[float, ...]
    nan_mismatch: tuple[int, ...]
    passed: bool = field(default=False)
    frames: tuple[float, ...] | None = None
    worst_point: tuple[int, ...] | None = None

    def frame_labels(self) -> tuple:
        """The frames' labels: time codes as ints where whole, else row numbers."""
        if self.frames is None:
            return tuple(range(len(self.max_distance)))
        return tuple(int(t) if float(t).is_integer() else float(t) for t in self.frames)

    def failed(self) -> tuple:
        """Labels of the frames over the tolerance or with NaNs at other places."""
        return tuple(k for k, d, m in zip(self.frame_labels(), self.max_distance, self.nan_mismatch)
                     if d > self.tolerance or m)

    def as_dict(self) -> dict:
        worst = self.worst_point or (-1,) * len(self.max_distance)
        return {
            "passed": self.passed,
            "tolerance": self.tolerance,
            "n_frames": len(self.max_distance),
            "max_distance": float(max(self.max_distance)) if self.max_distance else 0.0,
            "frames": [{"frame": k, "max_distance": d, "worst_point": p, "nan_mismatch": m}
                       for k, d, p, m in zip(self.frame_labels(), self.max_distance, worst, self.nan_mismatch)],
        }


def compare_point_caches(ref, out, *, tolerance: float = 1e-3) -> GeometryDiff:
    """Compare two (F, n, 3) point-cache files (:func:`load_point_cache`) with :func:`compare_points`."""
    return compare_points(load_point_cache(ref), load_point_cache(out), tolerance=tolerance, names=(ref, out))


def compare_points(a, b, *, tolerance: float = 1e-3, frames=None, names=("REF", "OUT")) -> GeometryDiff:
    """Compare two (F, n, 3) point sequences in mm: per frame the largest Euclidean point distance.

    NaN points (missing) must be NaN at the same places; any mismatch fails the frame. ``frames``
    (F,) labels the frames in the result; ``names`` name the two inputs in errors.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    for x in (a, b):
        if x.ndim != 3 or x.shape[2] != 3:
            raise RenderError(f"points must be (F, n, 3), got {x.shape}")
    return _compare_rows(a, b, tolerance, frames, names)


def _compare_rows(a: np.ndarray, b: np.ndarray, tolerance: float, frames, names) -> GeometryDiff:
    """:func:`compare_points` on (F, n, d) arrays: the Euclidean distance over the last axis."""
    if a.shape != b.shape:
        what = "frames" if a.shape[0] != b.shape[0] else "points per frame"
        k = 0 if a.shape[0] != b.shape[0] else 1
        raise RenderError(f"the points differ in shape: {names[0]} has {a.shape[k]} {what}, {names[1]} {b.shape[k]} "
                          f"({a.shape} vs {b.shape})")
    if not tolerance >= 0:
        raise RenderError(f"tolerance must be >= 0 mm, got {tolerance}")
    if a.shape[0] == 0 or a.shape[1] == 0:  # a check that compared nothing must not pass
        raise RenderError(f"expected points to compare, got {a.shape[0]} frames of {a.shape[1]} points ({names[0]}, {names[1]})")
    if frames is not None and len(frames) != a.shape[0]:
        raise RenderError(f"frames must label the {a.shape[0]} frames, got {len(frames)}")
    na, nb = np.isnan(a).any(-1), np.isnan(b).any(-1)  # (F, n)
    mism = (na != nb).sum(axis=1)
    both = ~(na | nb)
    d = np.sqrt(((np.where(both[..., None], a - b, 0.0)) ** 2).sum(-1))  # (F, n)
    dmax, worst = d.max(axis=1), d.argmax(axis=1)  # at least one point (checked above)
    ok = bool(((dmax <= tolerance) & (mism == 0)).all())
    return GeometryDiff(tolerance=float(tolerance), max_distance=tuple(float(x) for x in dmax),
                        nan_mismatch=tuple(int(x) for x in mism), passed=ok,
                        frames=None if frames is None else tuple(float(t) for t in frames),
                        worst_point=tuple(int(x) for x in worst))


def _same_frames(a, b, names, what: str) -> None:
    """Refuse two records whose frames differ (numbers or rate), naming both."""
    fa, fb = (a.first_frame, a.first_frame + a.n_frames - 1), (b.first_frame, b.first_frame + b.n_frames - 1)
    if a.rate != b.rate:  # first: a resampled take also holds other frames, and the rate says why
        def hz(r):
            return "no rate" if r is None else f"{r:g} Hz"
        raise RenderError(f"the {what} have other rates: {names[0]} {hz(a.rate)}, {names[1]} {hz(b.rate)}")
    if fa != fb:
        raise RenderError(f"the {what} hold other frames: {names[0]} has {fa[0]}..{fa[1]}, {names[1]} {fb[0]}..{fb[1]}")


def _same_names(ka, kb, names, what: str) -> np.ndarray:
    """Where each of ``ka``'s names stands in ``kb`` (the same set required, in any order)."""
    extra_a, extra_b = sorted(set(ka) - set(kb)), sorted(set(kb) - set(ka))
    if extra_a or extra_b:
        def few(x):
            return ", ".join(x[:5]) + (f" and {len(x) - 5} more" if len(x) > 5 else "")
        raise RenderError(f"the {what} differ: " + "; ".join(
            f"only {n} has {few(x)}" for n, x in ((names[0], extra_a), (names[1], extra_b)) if x))
    where = {k: i for i, k in enumerate(kb)}
    return np.array([where[k] for k in ka], dtype=np.int64)


def compare_takes(a, b, *, tolerance: float = 1e-3, names=("REF", "OUT")) -> GeometryDiff:
    """Compare two marker takes (:class:`~mimika.engine.Take`), marker by label and frame by
    frame number: per frame the largest marker distance in mm; a sample missing in one take and
    not the other fails its frame. Other labels, frame numbers or rates are bad input
    (:class:`RenderError`). ``worst_point`` indexes ``a.labels``."""
    _same_frames(a, b, names, "takes")
    order = _same_names(a.labels, b.labels, names, "marker labels")
    return _compare_rows(a.positions, b.positions[:, order], tolerance, a.frames, names)


def compare_curves(a, b, *, tolerance: float = 1e-3, names=("REF", "OUT")) -> GeometryDiff:
    """Compare two solves' weight curves (:class:`~mimika.engine.solve.ShapeCurves`), shape by
    name and frame by number: per frame the largest weight difference; a frame solved in one and
    not the other fails. Other shapes or frames are bad input. ``worst_point`` indexes ``a.names``."""
    _same_frames(a, b, names, "curves")
    order = _same_names(a.names, b.names, names, "shape names")
    return _compare_rows(a.weights[:, :, None], b.weights[:, order, None], tolerance, a.frames, names)

