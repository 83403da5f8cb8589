"""Evaluation metrics and reports shared by every method's ``eval``.

Metrics are computed, as in the PiCA / PVA papers, on 8-bit sRGB versions (0..255) of the
LINEAR RGB renders and captures: :mod:`.image_metrics` (MSE, PSNR, SSIM matching
scikit-image's defaults, and LPIPS), :mod:`.lpips` (the LPIPS AlexNet / VGG16 network, its
weights converted once from PyPI packages by ``pica-mi assets lpips``), :mod:`.accumulate`
(per-image results of a split and their summary; ``MetricsAccumulator(lpips="alex")`` adds
LPIPS to every image), :mod:`.results` (metrics JSON), :mod:`.figures` (error heatmaps, image
grids, turntable videos), :mod:`.stats` (paired and clustered bootstraps, t intervals over
seeds) and :mod:`.report` (markdown tables and comparisons of runs for a method's ``report``).
"""
from __future__ import annotations

from pica_mi.metrics.image_metrics import (SSIM_K1, SSIM_K2, SSIM_WIN, image_metrics,
                                           lpips_255, mse_255, mse_regions,
                                           psnr_from_mse, ssim_255, to_255)
from pica_mi.metrics.lpips import (LPIPS, LPIPSWeightsMissing, default_lpips_cache,
                                   fetch_lpips_weights, lpips_distance)
from pica_mi.metrics.accumulate import MetricsAccumulator, evenly_spaced
from pica_mi.metrics.figures import error_heatmap, image_grid, image_table, turntable
from pica_mi.metrics.report import markdown_table
from pica_mi.metrics.results import per_image_path, read_metrics_json, write_metrics_json

__all__ = ["to_255", "mse_255", "mse_regions", "psnr_from_mse", "ssim_255", "image_metrics",
           "SSIM_WIN", "SSIM_K1", "SSIM_K2", "lpips_255",
           "LPIPS", "lpips_distance", "LPIPSWeightsMissing", "fetch_lpips_weights",
           "default_lpips_cache",
           "MetricsAccumulator", "write_metrics_json", "read_metrics_json", "per_image_path",
           "markdown_table", "error_heatmap", "image_grid", "image_table", "turntable",
           "evenly_spaced"]
