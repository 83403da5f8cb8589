"""Figures of evaluation results: error heatmaps, image grids and animations.

* :func:`error_heatmap`: the per-pixel error of a prediction as a colour image.
* :func:`image_grid`: a PNG of ground truth | prediction | error rows.
* :func:`image_table`: a PNG of images in rows and titled columns (e.g. input | truth |
  several methods), each cell with an optional caption.
* :func:`turntable`: frames (e.g. an orbit) as an animated GIF or MP4, through
  :func:`pica_mi.render.outputs.write_animation`.

Images are LINEAR RGB ``(H, W, 3)`` in [0, 1] throughout, as in :mod:`.image_metrics`;
every file is written atomically.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from pica_mi.capture.images import srgb_to_linear
from pica_mi.io import atomic_path
from pica_mi.metrics.image_metrics import SSIM_WIN, _mse, _prepare, _ssim, psnr_from_mse

__all__ = ["error_heatmap", "image_grid", "image_table", "turntable"]


def _error_255(p255: np.ndarray, g255: np.ndarray, fg: np.ndarray | None) -> np.ndarray:
    d = p255 - g255
    err = np.sqrt(np.sum(d * d, axis=-1))
    return err if fg is None else np.where(fg, err, 0.0)


def _colormap_linear(values01: np.ndarray, cmap: str = "inferno") -> np.ndarray:
    from matplotlib import colormaps

    srgb = colormaps[cmap](np.clip(values01, 0.0, 1.0))[..., :3]   # sRGB-encoded colours
    return np.clip(srgb_to_linear(srgb), 0.0, 1.0).astype(np.float32)


def error_heatmap(pred, gt, mask=None, vmax: float | None = None,
                  cmap: str = "inferno") -> np.ndarray:
    """Per-pixel error image, ``(H, W, 3)`` float32 LINEAR RGB.

    The error is the L2 norm over channels of ``to_255(pred) - to_255(gt)`` (0 ..
    255 * sqrt(3)), mapped through the perceptually ordered colormap ``cmap`` with 0 at the
    dark end and ``vmax`` (default: the largest error, at least 1) at the bright end. With a
    mask, background pixels show zero error. The colormap's (sRGB) colours are converted to
    linear, so writing the result with ``write_image`` (or :func:`image_grid`) shows them.
    """
    err = _error_255(*_prepare(pred, gt, mask))
    if vmax is None:
        vmax = max(float(err.max()), 1.0)
    vmax = float(vmax)
    if not math.isfinite(vmax) or vmax <= 0:
        raise ValueError(f"vmax must be finite and > 0, got {vmax}")
    return _colormap_linear(err / vmax, cmap)


def _save_png(fig, path, dpi: int, title: str | None = None) -> Path:
    """Title ``fig``, write it as a PNG atomically and clear it; returns the path."""
    if title:
        fig.suptitle(str(title))
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=dpi)
    finally:
        fig.clear()
    return path


def image_grid(rows: Sequence[tuple], path: str | os.PathLike,
               labels: Sequence[str] | None = None, masks: Sequence | None = None,
               title: str | None = None, vmax: float | None = None, dpi: int = 100) -> Path:
    """Write a PNG grid: one row per ``(gt, pred)`` pair, columns ground truth | prediction |
    error map (:func:`error_heatmap`, one ``vmax`` shared by all rows, default the largest
    error over the grid, shown on a colour bar), with ``labels[i]`` beside row ``i`` and the
    row's PSNR / SSIM above its error map. ``masks[i]`` (or None) masks row ``i``'s error and
    metrics. Uses matplotlib's Agg canvas directly (no pyplot state, no global backend
    change); atomic write. Returns ``path``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    rows = list(rows)
    if not rows:
        raise ValueError("image_grid needs at least one (gt, pred) row")
    n = len(rows)
    if labels is not None and len(labels) != n:
        raise ValueError(f"got {len(labels)} labels for {n} rows")
    if masks is not None and len(masks) != n:
        raise ValueError(f"got {len(masks)} masks for {n} rows")
    for i, r in enumerate(rows):
        if len(r) != 2:
            raise ValueError(f"row {i} must be a (gt, pred) pair, got {len(r)} items")

    shown, errs, metrics = [], [], []
    for i, (gt, pred) in enumerate(rows):
        p255, g255, fg = _prepare(pred, gt, None if masks is None else masks[i])
        ssim = _ssim(p255, g255, fg) if min(p255.shape[:2]) >= SSIM_WIN else float("nan")
        shown.append(((g255 / 255.0).astype(np.float32), (p255 / 255.0).astype(np.float32)))
        errs.append(_error_255(p255, g255, fg))
        metrics.append((psnr_from_mse(_mse(p255, g255, fg)), ssim))
    if vmax is None:
        vmax = max(max(float(e.max()) for e in errs), 1.0)

    aspect = max(e.shape[0] / e.shape[1] for e in errs)
    cell_w = 3.0
    fig = Figure(figsize=(3 * cell_w + 0.8, n * cell_w * aspect + 0.5 + (0.4 if title else 0)),
                 dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 3, squeeze=False)
    for i in range(n):
        psnr, ssim = metrics[i]
        axes[i, 0].imshow(shown[i][0])
        axes[i, 1].imshow(shown[i][1])
        axes[i, 2].imshow(errs[i], cmap="inferno", vmin=0.0, vmax=vmax)
        psnr_txt = "inf" if math.isinf(psnr) else f"{psnr:.2f}"
        metrics_txt = f"PSNR {psnr_txt} dB, SSIM {ssim:.4f}"
        if i == 0:
            axes[i, 0].set_title("ground truth", fontsize=9)
            axes[i, 1].set_title("prediction", fontsize=9)
            axes[i, 2].set_title("error (RGB L2, 8-bit units)\n" + metrics_txt, fontsize=8)
        else:
            axes[i, 2].set_title(metrics_txt, fontsize=8)
        if labels is not None:
            axes[i, 0].set_ylabel(str(labels[i]), fontsize=9)
        for ax in axes[i]:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.colorbar(ScalarMappable(norm=Normalize(0.0, vmax), cmap="inferno"),
                 ax=axes[:, 2].tolist(), fraction=0.05, pad=0.02)
    return _save_png(fig, path, dpi, title)


def image_table(rows: Sequence[Sequence], path: str | os.PathLike,
                columns: Sequence[str], labels: Sequence[str] | None = None,
                captions: Sequence[Sequence[str]] | None = None, title: str | None = None,
                dpi: int = 100) -> Path:
    """Write a PNG of ``rows`` of LINEAR RGB images ``(H, W, 3)`` (shown as 8-bit sRGB),
    ``columns`` titling the first row's cells, ``labels[i]`` beside row ``i``,
    ``captions[i][j]`` (or "") under cell ``(i, j)``. Every row has ``len(columns)`` images.
    Atomic write; returns ``path``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from pica_mi.metrics.image_metrics import to_255

    rows = [list(r) for r in rows]
    if not rows:
        raise ValueError("image_table needs at least one row")
    k = len(columns)
    for i, r in enumerate(rows):
        if len(r) != k:
            raise ValueError(f"row {i} has {len(r)} images for {k} columns")
    if labels is not None and len(labels) != len(rows):
        raise ValueError(f"got {len(labels)} labels for {len(rows)} rows")
    aspect = max(np.shape(img)[0] / np.shape(img)[1] for r in rows for img in r)
    cell = 2.2
    fig = Figure(figsize=(k * cell + 0.6, len(rows) * (cell * aspect + 0.3) + 0.4
                          + (0.4 if title else 0)), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), k, squeeze=False)
    for i, r in enumerate(rows):
        for j, img in enumerate(r):
            ax = axes[i, j]
            ax.imshow(to_255(np.clip(np.asarray(img, np.float32), 0, 1)).astype(np.uint8))
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(str(columns[j]), fontsize=9)
            if captions is not None and captions[i][j]:
                ax.set_xlabel(str(captions[i][j]), fontsize=8)
        if labels is not None:
            axes[i, 0].set_ylabel(str(labels[i]), fontsize=9)
    return _save_png(fig, path, dpi, title)


def _check_frames(images: Sequence) -> list[np.ndarray]:
    frames = []
    shape = None
    for i, im in enumerate(images):
        a = np.asarray(im.detach().cpu().numpy() if hasattr(im, "detach") else im)
        if a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"frame {i} must be an (H, W, 3) RGB image, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"frame {i} has non-finite (NaN/inf) values, shape {a.shape}")
        if shape is None:
            shape = a.shape
        elif a.shape != shape:
            raise ValueError(f"frame {i} has shape {a.shape}, frame 0 has shape {shape}")
        frames.append(a)
    if not frames:
        raise ValueError("turntable needs at least one frame")
    return frames


def turntable(images: Sequence, path: str | os.PathLike, fps: float = 12) -> Path:
    """Write LINEAR ``(H, W, 3)`` frames (all the same size, finite; numpy arrays or
    tensors) as an animated ``.gif`` (looping; Pillow may merge identical consecutive
    frames) or an ``.mp4`` (H.264; frames padded to multiples of 16 pixels by repeating the
    last row / column), checking the frames first with clear errors.

    The file is written by :func:`pica_mi.render.outputs.write_animation`, the writer of
    ``pica-mi render``'s animations (8-bit sRGB frames, atomic write). Returns ``path``.
    """
    from pica_mi.render.outputs import write_animation

    path = Path(path)
    if path.suffix not in (".gif", ".mp4"):
        raise ValueError(f"turntable writes .gif or .mp4, got {path.name!r}")
    fps = float(fps)
    if not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    return write_animation(path, _check_frames(images), fps=fps)
