"""Per-image metrics of one split and their summary.

* :class:`MetricsAccumulator` computes MSE, PSNR, SSIM (and LPIPS) of every image added and
  summarises them (:meth:`MetricsAccumulator.summary`).
* :func:`evenly_spaced` picks at most n items evenly spread over a list (e.g. the images of
  a grid).

Images are LINEAR RGB ``(H, W, 3)`` in [0, 1] throughout, as in :mod:`.image_metrics`.
"""
from __future__ import annotations

import logging
from typing import Sequence

import numpy as np

from pica_mi.metrics.image_metrics import _mse, _prepare, _ssim, psnr_from_mse

log = logging.getLogger("pica_mi.metrics")

__all__ = ["MetricsAccumulator", "evenly_spaced"]

_METRIC_KEYS = ("mse", "psnr", "ssim")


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
