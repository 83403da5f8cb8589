"""Building blocks of a method's ``report``: markdown tables and comparisons of two runs.

* :func:`markdown_table`: summaries (one row per method) as a GitHub-markdown table.
* :func:`paired_comparison`: two runs' per-image records compared on the images both
  evaluated (:func:`~pica_mi.metrics.stats.paired_bootstrap`).
* :func:`paired_table` and :func:`seed_table`: such comparisons (image-level, and
  seed-level with a t interval over seeds) as markdown tables.

The per-image metrics are gathered by :mod:`.accumulate`, written by :mod:`.results` and drawn
by :mod:`.figures`; the statistics are in :mod:`.stats`.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from pica_mi.metrics.accumulate import _is_number
from pica_mi.metrics.stats import clustered_bootstrap, match_by_name, paired_bootstrap

__all__ = ["markdown_table", "paired_comparison", "paired_table", "seed_table"]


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


# ---------------------------------------------------------------------------- comparisons
def paired_comparison(a: Sequence[Mapping], b: Sequence[Mapping], key: str = "mse",
                      n_boot: int = 2000, seed: int = 0, cluster_of=None) -> dict | None:
    """Run A against run B on the images both evaluated (matched by ``name``).

    ``a``, ``b``: per-image records (``name`` and ``key``); images only one run has, or
    without a value of ``key``, are left out (:func:`~pica_mi.metrics.stats.match_by_name`
    with ``strict=False``). Returns ``key`` and :func:`~pica_mi.metrics.stats.paired_bootstrap`'s
    ``n``, ``mean_diff`` (mean of A - B), ``diff_ci95``, ``ratio`` (mean A / mean B),
    ``ratio_ci95`` (bootstrap over images, the same resamples for both) and ``a_better``
    (share of images with A's value below B's); None when fewer than 2 images are shared.

    ``cluster_of(name)``: the unit that varies (the person an image shows); the intervals
    are then :func:`~pica_mi.metrics.stats.clustered_bootstrap`'s over those units (with
    ``n_clusters`` and ``clustered_by: "cluster"``), where there are two or more."""
    x = match_by_name(a, b, key, strict=False)
    if len(x) < 2:
        return None
    if cluster_of is not None:
        vb = {r["name"]: r.get(key) for r in b}
        names = [r["name"] for r in a
                 if r.get(key) is not None and vb.get(r["name"]) is not None]
        clusters = np.array([str(cluster_of(n)) for n in names])
        if len(set(clusters)) >= 2:
            return {"key": key, "clustered_by": "cluster",
                    **clustered_bootstrap(x[:, 0], x[:, 1], clusters, n_boot=n_boot,
                                          seed=seed)}
    return {"key": key, **paired_bootstrap(x[:, 0], x[:, 1], n_boot=n_boot, seed=seed)}


def _by_cells(c: Mapping, by: Sequence[tuple[str, str]]) -> list[str]:
    return [str(c[k]) for _, k in by]


def paired_table(comparisons: Sequence[Mapping], quantity: str = "MSE",
                 by: Sequence[tuple[str, str]] = (("views", "views"),)) -> str:
    """Image-level comparisons (:func:`paired_comparison` results with ``a`` and ``b``, the
    two runs' labels) as a markdown table: A, B, a column per ``(header, key)`` of ``by``,
    the mean difference of ``quantity`` and its 95% interval (2 decimals, signed), the ratio
    of means and its interval (3 decimals) and the share of images on which A is lower.
    Returns the table text ending with a newline."""
    heads = ["A", "B", *(h for h, _ in by), f"{quantity} A - B", "95% interval",
             f"{quantity} A / B", "95% interval", "A lower on"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for p in comparisons:
        lo, hi = p["diff_ci95"]
        rlo, rhi = p["ratio_ci95"]
        cells = [f"`{p['a']}`", f"`{p['b']}`", *_by_cells(p, by), f"{p['mean_diff']:+.2f}",
                 f"[{lo:+.2f}, {hi:+.2f}]", f"{p['ratio']:.3f}", f"[{rlo:.3f}, {rhi:.3f}]",
                 f"{100 * p['a_better']:.0f}% of {p['n']}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def seed_table(comparisons: Sequence[Mapping],
               by: Sequence[tuple[str, str]] = (("views", "views"),)) -> str:
    """Seed-level comparisons as a markdown table. Each comparison has ``a_runs`` and
    ``b_runs`` (the runs of A and B, one per seed), ``seeds``, ``per_seed_diff`` (each seed's
    mean difference), ``mean_diff`` and ``diff_ci95`` (a t interval over the seeds,
    :func:`~pica_mi.metrics.stats.t_interval`), ``ratio`` and ``ratio_ci95`` and
    ``a_better_seeds``; columns of ``by`` as in :func:`paired_table`. Returns the table text
    ending with a newline."""
    heads = ["A", "B", *(h for h, _ in by), "seeds", "A - B per seed", "mean A - B",
             "95% interval", "A / B", "95% interval", "A lower"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for c in comparisons:
        lo, hi = c["diff_ci95"]
        rlo, rhi = c["ratio_ci95"]
        cells = [", ".join(f"`{x}`" for x in c["a_runs"]),
                 ", ".join(f"`{x}`" for x in c["b_runs"]), *_by_cells(c, by),
                 ", ".join(str(v) for v in c["seeds"]),
                 ", ".join(f"{v:+.2f}" for v in c["per_seed_diff"]),
                 f"{c['mean_diff']:+.2f}", f"[{lo:+.2f}, {hi:+.2f}]", f"{c['ratio']:.3f}",
                 f"[{rlo:.3f}, {rhi:.3f}]", f"{c['a_better_seeds']} of {len(c['seeds'])}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
