"""Collecting, writing and showing evaluation results.

* :class:`MetricsAccumulator` gathers per-image metrics of one split and summarises them.
* :func:`write_metrics_json` writes ``metrics.json`` (one entry per split, merged with the
  splits already in the file) and optionally ``metrics_per_image.json``.
* :func:`markdown_table` formats summaries for a README / report.
* :func:`error_heatmap`, :func:`image_grid` and :func:`turntable` make figures and videos.

Every file is written atomically (temporary file in the destination folder, then rename).
Images are LINEAR RGB ``(H, W, 3)`` in [0, 1] throughout, as in :mod:`.image_metrics`.
"""
from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from pica_mi.capture.images import srgb_to_linear
from pica_mi.io import atomic_path, atomic_write_text, locked_folder
from pica_mi.metrics.image_metrics import SSIM_WIN, _mse, _prepare, _ssim, psnr_from_mse, to_255

log = logging.getLogger("pica_mi.metrics")

__all__ = ["MetricsAccumulator", "write_metrics_json", "read_metrics_json", "per_image_path",
           "markdown_table",
           "error_heatmap", "image_grid", "turntable"]

_METRIC_KEYS = ("mse", "psnr", "ssim")


# ---------------------------------------------------------------------------- accumulator
def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def evenly_spaced(items: Sequence, n: int | None) -> list:
    """At most ``n`` of ``items``, evenly spaced over the list (all of them when ``n`` is None
    or not smaller)."""
    items = list(items)
    if not n or len(items) <= n:
        return items
    step = len(items) / n
    return [items[int(k * step)] for k in range(n)]


class MetricsAccumulator:
    """Per-image metrics of one split (e.g. ``"test"``) and their summary.

    ``add(name, pred, gt, mask=None, **extra)`` computes ``mse``, ``psnr`` and ``ssim``
    (:func:`~pica_mi.metrics.image_metrics.image_metrics`) and stores them with ``name`` and
    any ``extra`` values (e.g. ``camera="400029"``). Names must be unique.

    With ``lpips="alex"`` (or ``"vgg"``, or an :class:`~pica_mi.metrics.lpips.LPIPS`) every
    ``add`` also computes ``lpips`` on the same 8-bit sRGB images (``pred`` composited over
    ``gt`` outside the mask). When that network's weights are not in the cache
    (``lpips_cache``) the accumulator works without it: records and summary lack ``lpips`` and
    a warning is logged once; ``require_lpips=True`` raises ``LPIPSWeightsMissing`` instead.
    """

    def __init__(self, lpips=None, *, require_lpips: bool = False, lpips_cache=None) -> None:
        self._records: list[dict] = []
        self._names: set[str] = set()
        self._warned_small = False
        self.lpips_model = None
        if lpips is None:
            if require_lpips:
                raise ValueError("require_lpips=True needs lpips='alex' or 'vgg' "
                                 "(or an LPIPS instance)")
            return
        from pica_mi.metrics.lpips import LPIPS, LPIPSWeightsMissing, warn_missing_once

        if isinstance(lpips, LPIPS):
            self.lpips_model = lpips
            return
        try:
            self.lpips_model = LPIPS(lpips, cache=lpips_cache)
        except LPIPSWeightsMissing as exc:
            if require_lpips:
                raise
            warn_missing_once(exc)

    def __len__(self) -> int:
        return len(self._records)

    def add(self, name: str, pred, gt, mask=None, **extra) -> dict:
        """Evaluate one pair; returns (a copy of) the stored record."""
        name = str(name)
        if name in self._names:
            raise ValueError(f"image name {name!r} was already added to this accumulator")
        computed = {"name", *_METRIC_KEYS} | ({"lpips"} if self.lpips_model else set())
        clash = set(extra) & computed
        if clash:
            raise ValueError(f"extra keys {sorted(clash)} would overwrite computed fields")
        p255, g255, fg = _prepare(pred, gt, mask)
        if self.lpips_model is not None:
            from pica_mi.metrics.image_metrics import _lpips
            from pica_mi.metrics.lpips import min_image_side

            side = min_image_side(self.lpips_model.net)
            if min(p255.shape[:2]) >= side:
                extra = {"lpips": _lpips(p255, g255, fg, self.lpips_model), **extra}
            elif not self._warned_small:
                self._warned_small = True
                log.warning("%s: %d x %d pixels is below LPIPS-%s's minimum of %d; LPIPS is "
                            "left out for such images", name, p255.shape[1], p255.shape[0],
                            self.lpips_model.net, side)
        mse = _mse(p255, g255, fg)
        rec = {"name": name, "mse": mse, "psnr": psnr_from_mse(mse),
               "ssim": _ssim(p255, g255, fg)}
        for k, v in extra.items():
            rec[k] = float(v) if isinstance(v, (np.floating, np.integer)) else v
        self._records.append(rec)
        self._names.add(name)
        return dict(rec)

    def per_image(self) -> list[dict]:
        """The stored records, in the order added (copies)."""
        return [dict(r) for r in self._records]

    def summary(self) -> dict:
        """Means over the images added so far.

        * ``mse``, ``ssim``: means of the per-image values;
        * ``psnr``: the mean of the per-image PSNRs (dB), as the papers report it; ``inf``
          if any image is identical to its ground truth;
        * ``psnr_of_mean_mse``: ``psnr_from_mse(mean mse)``, the PSNR of the pooled error
          (never above ``psnr``, by Jensen's inequality);
        * ``n_images``;
        * the mean of every numeric ``extra`` key that all images have (e.g. ``lpips``).

        ValueError if nothing was added.
        """
        if not self._records:
            raise ValueError("no images were added: nothing to summarise")
        out: dict = {}
        for k in _METRIC_KEYS:
            out[k] = float(np.mean([r[k] for r in self._records]))
        out["psnr_of_mean_mse"] = psnr_from_mse(out["mse"])
        out["n_images"] = len(self._records)
        extra_keys = [k for k in self._records[0] if k not in ("name", *_METRIC_KEYS)]
        for k in extra_keys:
            vals = [r.get(k) for r in self._records]
            if all(_is_number(v) for v in vals):
                out[k] = float(np.mean(vals))
        return out


# ---------------------------------------------------------------------------- JSON
def _round_sig(x: float, sig: int = 6):
    """Round to ``sig`` significant digits; non-finite values -> None (JSON null)."""
    x = float(x)
    if not math.isfinite(x):
        return None
    if x == 0.0:
        return 0.0
    return float(f"{x:.{sig}g}")


def _jsonable(v):
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return _round_sig(v)
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if v is None or isinstance(v, str):
        return v
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    raise TypeError(f"cannot write a {type(v).__name__} to metrics JSON: {v!r}")


def check_existing_metrics(path) -> dict:
    """The splits already in a metrics JSON ({} when there is none); ValueError naming the
    file when it could not be merged (a merge never overwrites such a file)."""
    path = Path(path)
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: existing metrics file is not valid JSON ({exc}); "
                         f"not overwriting it") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: existing metrics file holds a {type(data).__name__}, "
                         f"expected an object of splits; not overwriting it")
    return data


def _merge_write(path: Path, new: Mapping) -> dict:
    with locked_folder(path):
        data = check_existing_metrics(path)
        data.update(_jsonable(dict(new)))
        text = json.dumps(data, indent=2, allow_nan=False) + "\n"
        atomic_write_text(path, text)
    return data


def per_image_path(path: str | os.PathLike) -> Path:
    """``metrics.json`` -> ``metrics_per_image.json`` (same folder)."""
    path = Path(path)
    return path.with_name(f"{path.stem}_per_image{path.suffix or '.json'}")


def write_metrics_json(path: str | os.PathLike, results: Mapping[str, Mapping],
                       per_image: Mapping[str, Sequence[Mapping]] | None = None) -> Path:
    """Write ``{"<split>": {"mse": .., "psnr": .., "ssim": .., "n_images": .., ...}, ...}``.

    ``results`` maps split names to summary dicts (:meth:`MetricsAccumulator.summary`);
    every key of a summary is written. If ``path`` exists, the splits already in it that are
    not in ``results`` are kept (a split in ``results`` replaces its old entry), so evals of
    several splits can share one file. ``per_image`` (split -> list of records, as from
    :meth:`MetricsAccumulator.per_image`) goes, merged the same way, to the sibling
    ``<stem>_per_image.json``. Floats are rounded to 6 significant digits; non-finite
    values (a PSNR of ``inf`` for an exact match) are written as ``null`` so the file is
    strict JSON. Atomic; ValueError if an existing file is not a JSON object (it is left
    alone). Returns ``path``.
    """
    path = Path(path)
    if not isinstance(results, Mapping) or not all(isinstance(v, Mapping)
                                                   for v in results.values()):
        raise ValueError("results must map split names to summary dicts")
    _merge_write(path, results)
    if per_image is not None:
        if not isinstance(per_image, Mapping):
            raise ValueError("per_image must map split names to lists of records")
        _merge_write(per_image_path(path), {k: list(v) for k, v in per_image.items()})
    return path


def read_metrics_json(path: str | os.PathLike) -> dict:
    """Read a file written by :func:`write_metrics_json` (``null`` PSNR -> ``inf``)."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))

    def fix(d):
        if isinstance(d, dict):
            return {k: (float("inf") if k.startswith("psnr") and v is None else fix(v))
                    for k, v in d.items()}
        if isinstance(d, list):
            return [fix(x) for x in d]
        return d

    return fix(data)


# ---------------------------------------------------------------------------- markdown
_COLUMN_LABELS = {"mse": "MSE", "psnr": "PSNR (dB)", "ssim": "SSIM", "lpips": "LPIPS",
                  "psnr_of_mean_mse": "PSNR of mean MSE (dB)", "n_images": "images"}
_COLUMN_FORMATS = {"mse": "{:.2f}", "psnr": "{:.2f}", "psnr_of_mean_mse": "{:.2f}",
                   "ssim": "{:.4f}", "lpips": "{:.4f}", "n_images": "{:d}"}


def _fmt(col: str, v) -> str:
    if v is None:
        return "–" if col not in ("psnr", "psnr_of_mean_mse") else "inf"
    if isinstance(v, (bool, np.bool_)) or not _is_number(v):
        return str(v)
    if isinstance(v, (float, np.floating)) and not math.isfinite(v):
        return "inf" if v > 0 else ("-inf" if v < 0 else "nan")
    fmt = _COLUMN_FORMATS.get(col, "{:.4g}")
    if fmt == "{:d}":
        return str(int(v))
    return fmt.format(float(v))


def markdown_table(results: Mapping[str, Mapping],
                   columns: Sequence[str] = ("mse", "psnr", "ssim", "lpips")) -> str:
    """A GitHub-markdown table, one row per entry of ``results`` (row name -> summary).

    Columns absent from every row are skipped; a value missing from one row shows ``–``.
    MSE and PSNR get 2 decimals, SSIM and LPIPS 4; other columns 4 significant digits.
    Returns the table text ending with a newline.
    """
    cols = [c for c in columns if any(c in (r or {}) for r in results.values())]
    header = ["method"] + [_COLUMN_LABELS.get(c, c) for c in cols]
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join([":---"] + ["---:"] * len(cols)) + "|"]
    for name, row in results.items():
        row = row or {}
        cells = [str(name).replace("|", "\\|")]
        cells += [_fmt(c, row[c]) if c in row else "–" for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- heatmaps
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


# ---------------------------------------------------------------------------- figures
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
    if title:
        fig.suptitle(str(title))
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=dpi)
    finally:
        fig.clear()
    return path


def _frames_uint8(images: Sequence) -> list[np.ndarray]:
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
        frames.append(to_255(a).astype(np.uint8))
    if not frames:
        raise ValueError("turntable needs at least one frame")
    return frames


def turntable(images: Sequence, path: str | os.PathLike, fps: float = 12) -> Path:
    """Write LINEAR ``(H, W, 3)`` frames (all the same size) as an animated ``.gif``
    (looping; Pillow may merge identical consecutive frames) or an ``.mp4`` (H.264 through
    imageio's FFMPEG plugin; frames padded with black at the bottom / right to multiples of
    16 pixels). Atomic write. Returns ``path``.
    """
    import imageio.v3 as iio

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".gif", ".mp4"):
        raise ValueError(f"turntable writes .gif or .mp4, got {path.name!r}")
    fps = float(fps)
    if not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    frames = _frames_uint8(images)
    with atomic_path(path) as tmp:
        if ext == ".gif":
            iio.imwrite(tmp, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
        else:
            h, w = frames[0].shape[:2]
            ph, pw = -h % 16, -w % 16
            if ph or pw:
                frames = [np.pad(f, ((0, ph), (0, pw), (0, 0))) for f in frames]
            iio.imwrite(tmp, np.stack(frames), extension=".mp4", plugin="FFMPEG", fps=fps,
                        codec="libx264")
    return path
