"""Building blocks of a method's ``report``.

* :func:`markdown_table`: summaries (one row per method) as a GitHub-markdown table.

The per-image metrics are gathered by :mod:`.accumulate`, written by :mod:`.results` and drawn
by :mod:`.figures`.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from pica_mi.metrics.accumulate import _is_number

__all__ = ["markdown_table"]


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
