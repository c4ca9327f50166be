"""The report's plots of one unit (matplotlib, Agg, no pyplot state): gaps, stabilisation
residual, marker trajectories, weight map and contact sheet.  Each writes one PNG atomically.

The figures hold no dates or timings and matplotlib's ``Software`` tag is left out, so the same
inputs give byte-identical images (a resumed job equals an uninterrupted one).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mimika._atomic import atomic_path

__all__ = ["save_figure", "plot_gaps", "plot_stabilization", "plot_trajectories", "plot_image", "plot_contact_sheet"]

_META = {"Software": None}


def _figure(**kwargs):
    """A matplotlib Figure, imported on first use: matplotlib is half a second of every command's
    start-up, and only jobs draw plots."""
    from matplotlib.figure import Figure as _Figure

    return _Figure(**kwargs)


def save_figure(fig, path: str | os.PathLike, *, dpi: int = 100) -> Path:
    """Write ``fig`` (a matplotlib Figure) as PNG to ``path`` atomically (temporary file, then rename)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, metadata=_META)
    return path


def plot_gaps(path, labels, missing_before: np.ndarray, missing_after: np.ndarray, *, first_frame: int, rate: float) -> Path:
    """Missing samples per marker and frame, before and after gap filling.

    Parameters
    ----------
    labels : sequence of str, length m
    missing_before, missing_after : (F, m) bool
        True where a marker's sample is missing (NaN) before / after :func:`fill_gaps`.
    first_frame : int
        File number of row 0.
    rate : float, Hz
    """
    F, m = missing_before.shape
    fig = _figure(figsize=(9, 0.16 * m + 2.0))
    axes = fig.subplots(1, 2, sharey=True)
    ext = (first_frame - 0.5, first_frame + F - 0.5, m - 0.5, -0.5)
    for ax, miss, title in zip(axes, (missing_before, missing_after), ("before gap filling", "after gap filling")):
        ax.imshow(miss.T, aspect="auto", interpolation="nearest", cmap="Reds", vmin=0, vmax=1, extent=ext)
        ax.set_title(f"missing samples {title}: {int(miss.sum())}", fontsize=9)
        ax.set_xlabel(f"frame ({rate:g} Hz)")
    axes[0].set_yticks(range(m))
    axes[0].set_yticklabels(labels, fontsize=5)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_stabilization(path, residual: np.ndarray, *, first_frame: int, rate: float) -> Path:
    """The head-stabilisation residual (mm RMS over the rigid markers) per frame, METHOD.md §10.

    ``residual`` is (F,) float64 mm, NaN for frames that could not be stabilised.
    """
    F = len(residual)
    frames = first_frame + np.arange(F)
    fig = _figure(figsize=(9, 2.6))
    ax = fig.subplots()
    ax.plot(frames, residual, lw=0.8, color="tab:blue")
    ok = residual[np.isfinite(residual)]
    if ok.size:
        ax.axhline(float(np.median(ok)), color="tab:gray", lw=0.6, ls="--", label=f"median {np.median(ok):.3f} mm")
        ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel(f"frame ({rate:g} Hz)")
    ax.set_ylabel("residual, mm RMS")
    ax.set_title("head stabilisation residual (rigid markers)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_trajectories(path, labels, positions: np.ndarray, *, first_frame: int, rate: float, title: str, max_markers: int = 8) -> Path:
    """X, Y and Z displacement from the first valid sample of up to ``max_markers`` markers.

    ``positions`` is (F, m, 3) float64 mm (NaN gaps stay gaps in the plot); the markers shown
    are those that move most (largest displacement range), so the plot shows the performance.
    """
    F, m, _ = positions.shape
    frames = first_frame + np.arange(F)
    with np.errstate(invalid="ignore"):
        ref = positions[np.argmax(np.isfinite(positions[..., 0]), axis=0), np.arange(m)]  # (m, 3)
        d = positions - ref[None]
        span = np.nan_to_num(np.nanmax(np.linalg.norm(d, axis=2), axis=0) if np.isfinite(d).any() else np.zeros(m))
    pick = np.argsort(-span, kind="stable")[: min(max_markers, m)]
    fig = _figure(figsize=(9, 6))
    axes = fig.subplots(3, 1, sharex=True)
    for ax, c, name in zip(axes, range(3), "XYZ"):
        for j in pick:
            ax.plot(frames, d[:, j, c], lw=0.8, label=labels[j])
        ax.set_ylabel(f"{name}, mm")
    axes[0].legend(fontsize=6, ncol=4, loc="upper right")
    axes[0].set_title(title, fontsize=9)
    axes[-1].set_xlabel(f"frame ({rate:g} Hz)")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_image(path, image: np.ndarray, *, title: str, legend: list[tuple[str, np.ndarray]] | None = None) -> Path:
    """One image (H, W, 3|4 uint8, e.g. the renderer's weight map) with a title and an
    optional colour legend of ``(label, (4,) uint8 RGBA)`` pairs."""
    h, w = image.shape[:2]
    fig = _figure(figsize=(6.5 if legend else 5, 5 * h / w + 0.4))
    ax = fig.subplots()
    ax.imshow(image, interpolation="nearest")
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)
    if legend:
        handles = [ax.scatter([], [], color=np.asarray(c[:3]) / 255, s=20, label=lab) for lab, c in legend]
        ax.legend(handles=handles, fontsize=5, loc="center left", bbox_to_anchor=(1.0, 0.5), ncol=2, frameon=False)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_contact_sheet(path, images: list[np.ndarray], captions: list[str], *, columns: int = 4, title: str = "") -> Path:
    """A grid of rendered frames (each (H, W, 3|4) uint8) with one caption each."""
    n = len(images)
    cols = max(1, min(columns, n))
    rows = max(1, -(-n // cols))
    h, w = images[0].shape[:2]
    fig = _figure(figsize=(2.4 * cols, 2.4 * rows * h / w + 0.4))
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).reshape(-1)
    for ax in axes:
        ax.set_axis_off()
    for ax, im, cap in zip(axes, images, captions):
        ax.imshow(im, interpolation="nearest")
        ax.set_title(cap, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)
