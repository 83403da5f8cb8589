"""Run logs: ``metrics.jsonl`` (one JSON object per logged step), TensorBoard scalars and
images (``tensorboard/``), image snapshots (``images/``) and a loss plot (``loss.png``).

``metrics.jsonl`` lines look like
``{"step": 120, "time": 1718000000.0, "samples_per_s": 812.5, "loss": 0.031, "psnr": 27.1}``
(``time``: Unix time of the log; non-finite values are written as ``null``). A resumed run
calls :meth:`RunLogger.truncate_after` with the checkpoint step and opens TensorBoard with
``purge_step = step + 1``, so neither shows duplicated or stale steps.
"""
from __future__ import annotations

import json
import logging
import math
import os
import re
import time
from pathlib import Path

import numpy as np

from pica_mi.capture.images import linear_to_srgb, write_image
from pica_mi.io import atomic_path, atomic_write_text

log = logging.getLogger("pica_mi.train")

METRICS = "metrics.jsonl"
RESERVED_KEYS = ("step", "time", "samples_per_s")
_LINEAR_HINTS = ("psnr", "ssim", "samples_per_s")


def read_metrics(run_dir: str | os.PathLike) -> list[dict]:
    """The records of ``run_dir/metrics.jsonl`` in file order ([] when there is none).

    Lines that do not parse (a line cut short by a killed process) are skipped with a
    warning.
    """
    path = Path(run_dir) / METRICS
    if not path.exists():
        return []
    records = []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or not isinstance(rec.get("step"), int):
                raise ValueError("no integer 'step'")
        except ValueError as exc:
            log.warning("%s:%d: skipping malformed metrics line (%s)", path, i, exc)
            continue
        records.append(rec)
    return records


def _json_value(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "image"


class RunLogger:
    """Appends metrics to ``run_dir/metrics.jsonl`` and TensorBoard (``run_dir/tensorboard``).

    Args:
        run_dir: the run folder (created).
        purge_step: passed to ``SummaryWriter``: TensorBoard hides earlier events with
            step >= purge_step (a resumed run passes ``checkpoint_step + 1``).
        tensorboard: also write TensorBoard events.
    """

    def __init__(self, run_dir: str | os.PathLike, purge_step: int | None = None,
                 tensorboard: bool = True):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.metrics_path = self.run_dir / METRICS
        self.purge_step = purge_step
        self.tensorboard = tensorboard
        self._writer = None

    def _tb(self):
        if self._writer is None and self.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(self.run_dir / "tensorboard"),
                                         purge_step=self.purge_step)
        return self._writer

    def log(self, step: int, values: dict[str, float], samples_per_s: float | None = None
            ) -> dict:
        """Append one record for ``step`` (scalars ``values``); returns the record written."""
        clash = [k for k in values if k in RESERVED_KEYS]
        if clash:
            raise ValueError(f"RunLogger.log: value names {clash} are reserved "
                             f"({', '.join(RESERVED_KEYS)})")
        rec = {"step": int(step), "time": time.time()}
        if samples_per_s is not None:
            rec["samples_per_s"] = _json_value(samples_per_s)
        rec.update({k: _json_value(v) for k, v in values.items()})
        line = json.dumps(rec, allow_nan=False) + "\n"
        with open(self.metrics_path, "a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
        tb = self._tb()
        if tb is not None:
            for k, v in rec.items():
                if k not in ("step", "time") and v is not None:
                    tb.add_scalar(k, v, int(step))
        return rec

    def log_images(self, step: int, images: dict[str, np.ndarray]) -> list[Path]:
        """Write ``images`` (name -> ``(H, W, 3)`` linear RGB in [0, 1]) to TensorBoard
        (sRGB-encoded) and to ``run_dir/images/step_<step>_<name>.png``; returns the PNGs."""
        out = []
        tb = self._tb()
        for name, img in images.items():
            a = np.asarray(img, dtype=np.float32)
            if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] == 0 or a.shape[1] == 0:
                raise ValueError(f"log image {name!r} at step {step}: expected shape (H, W, 3), "
                                 f"got {a.shape}")
            if not np.all(np.isfinite(a)):
                log.warning("log image %r at step %d has non-finite values; shown as 0",
                            name, step)
                a = np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0)
            a = np.clip(a, 0.0, 1.0)
            if tb is not None:
                tb.add_image(name, linear_to_srgb(a), int(step), dataformats="HWC")
            p = self.run_dir / "images" / f"step_{int(step):08d}_{_safe_name(name)}.png"
            out.append(write_image(p, a))
        return out

    def truncate_after(self, step: int) -> int:
        """Rewrite ``metrics.jsonl`` atomically without the records of steps > ``step``
        (and without malformed lines); returns the number of records kept."""
        if not self.metrics_path.exists():
            return 0
        kept = [r for r in read_metrics(self.run_dir) if r["step"] <= step]
        atomic_write_text(self.metrics_path,
                          "".join(json.dumps(r, allow_nan=False) + "\n" for r in kept))
        return len(kept)

    def flush(self) -> None:
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> "RunLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _smooth(y: np.ndarray) -> np.ndarray:
    """Debiased exponential moving average over about 1/20 of the points."""
    n = len(y)
    alpha = 1.0 / max(1.0, n / 20.0)
    out = np.empty_like(y)
    acc, norm = 0.0, 0.0
    for i, v in enumerate(y):
        acc = (1 - alpha) * acc + alpha * v
        norm = (1 - alpha) * norm + alpha
        out[i] = acc / norm
    return out


def plot_losses(run_dir: str | os.PathLike, path: str | os.PathLike | None = None) -> Path:
    """Plot every logged scalar of ``run_dir/metrics.jsonl`` against the step, one panel per
    key: raw values faint, smoothed solid; log-y for positive series (losses), linear for
    PSNR/SSIM-like metrics and throughput. Writes ``run_dir/loss.png`` (or ``path``)
    atomically and returns its path."""
    from matplotlib.figure import Figure

    run_dir = Path(run_dir)
    path = Path(path) if path is not None else run_dir / "loss.png"
    records = read_metrics(run_dir)
    keys: list[str] = []
    for r in records:
        for k, v in r.items():
            if k not in ("step", "time") and k not in keys and isinstance(v, (int, float)):
                keys.append(k)
    # "loss" first, throughput last
    keys.sort(key=lambda k: (k != "loss", k == "samples_per_s"))
    ncols = min(3, max(1, len(keys)))
    nrows = max(1, math.ceil(len(keys) / ncols))
    fig = Figure(figsize=(4.5 * ncols, 3.2 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    if not keys:
        axes[0].text(0.5, 0.5, "no metrics logged", ha="center", va="center")
    for ax, key in zip(axes, keys):
        pts = [(r["step"], r[key]) for r in records
               if isinstance(r.get(key), (int, float)) and math.isfinite(r[key])]
        x = np.array([p[0] for p in pts], dtype=np.float64)
        y = np.array([p[1] for p in pts], dtype=np.float64)
        logy = len(y) > 0 and bool(np.all(y > 0)) and not any(h in key.lower()
                                                              for h in _LINEAR_HINTS)
        ax.plot(x, y, color="C0", alpha=0.25, linewidth=0.8)
        if len(y):
            ax.plot(x, _smooth(y), color="C0", linewidth=1.5)
        if logy:
            ax.set_yscale("log")
        ax.set_title(key)
        ax.set_xlabel("step")
        ax.grid(True, alpha=0.3, which="both")
    for ax in axes[max(1, len(keys)):]:
        ax.set_visible(False)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return path
