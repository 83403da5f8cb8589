"""Image-quality metrics shared by every ``eval``: MSE, PSNR and SSIM on 8-bit sRGB images.

Renders and captures are float32 LINEAR RGB ``(H, W, 3)`` in [0, 1]. As in the PiCA / PVA
papers, the metrics are computed on the 8-bit sRGB images (values 0..255, held as float64)
that one would get by writing the linear images to PNG: :func:`to_255` clips to [0, 1],
encodes with :func:`pica_mi.capture.images.linear_to_srgb` and rounds to the nearest code
value, the same arithmetic as :func:`pica_mi.capture.images.write_image`, so metrics on an
in-memory render equal metrics on its PNG.

Masks are ``(H, W)`` (or ``(H, W, 1)``) floats in [0, 1]; a pixel is foreground where the mask
is > 0.5 (hard threshold; soft edges do not weight pixels).

SSIM (:func:`ssim_255`) reproduces the defaults of
``skimage.metrics.structural_similarity(gt255, pred255, channel_axis=-1, data_range=255)``,
written out here so that its constants are explicit:

* a 7 x 7 uniform (box) window (:data:`SSIM_WIN`), per colour channel;
* ``C1 = (K1 * 255)**2``, ``C2 = (K2 * 255)**2`` with ``K1 = 0.01``, ``K2 = 0.03``;
* sample (co)variances: the window's population moments times ``N / (N - 1)``, ``N = 49``;
* the SSIM map is kept only where the whole window lies inside the image (skimage filters
  the full image with reflected borders and then crops a ``(win - 1) // 2 = 3`` pixel strip;
  inside that crop the padding never enters, so computing the valid windows directly gives
  the same numbers), then averaged over pixels and channels.

The tests compare against scikit-image on random and structured images of several sizes.

LPIPS (:func:`lpips_255`, and ``image_metrics(..., lpips="alex")``) is computed on the same
8-bit sRGB images, divided by 255, with the network of :mod:`pica_mi.metrics.lpips` (its
weights must have been converted once by ``pica-mi assets lpips``). With a mask, ``pred``
is composited over ``gt`` outside the foreground, as for SSIM, and the whole image is
compared, since LPIPS's features see a neighbourhood of every pixel.
"""
from __future__ import annotations

import math

import numpy as np

from pica_mi.capture.images import linear_to_srgb

__all__ = ["SSIM_WIN", "SSIM_K1", "SSIM_K2", "to_255", "mse_255", "mse_regions",
           "psnr_from_mse", "ssim_255", "lpips_255", "image_metrics"]

SSIM_WIN = 7        #: side of the square uniform SSIM window (pixels)
SSIM_K1 = 0.01      #: SSIM luminance constant, C1 = (K1 * data_range)**2
SSIM_K2 = 0.03      #: SSIM contrast constant, C2 = (K2 * data_range)**2
_PEAK = 255.0


# ---------------------------------------------------------------------------- validation
def _as_array(x, what: str) -> np.ndarray:
    if hasattr(x, "detach") and hasattr(x, "cpu"):      # torch.Tensor, without importing torch
        x = x.detach().cpu().numpy()
    try:
        a = np.asarray(x)
    except Exception as exc:  # pragma: no cover - exotic inputs
        raise ValueError(f"{what}: cannot convert {type(x).__name__} to an array ({exc})") from None
    if a.dtype == object or not (np.issubdtype(a.dtype, np.floating)
                                 or np.issubdtype(a.dtype, np.integer)
                                 or a.dtype == np.bool_):
        raise ValueError(f"{what}: expected a numeric array, got dtype {a.dtype}")
    return a


def _check_image(x, what: str) -> np.ndarray:
    a = _as_array(x, what)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"{what} must be an (H, W, 3) RGB image, got shape {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{what} is empty, shape {a.shape}")
    if not np.all(np.isfinite(a)):
        n = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        raise ValueError(f"{what} has {n} non-finite (NaN/inf) values, shape {a.shape}")
    return a


def _check_pair(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    p = _check_image(pred, "pred")
    g = _check_image(gt, "gt")
    if p.shape != g.shape:
        raise ValueError(f"shape mismatch: pred has shape {p.shape}, gt has shape {g.shape}")
    return p, g


def _check_mask(mask, shape_hw: tuple[int, int]) -> np.ndarray:
    """Mask -> boolean (H, W) foreground (> 0.5); ValueError if malformed or empty."""
    m = _as_array(mask, "mask")
    if m.ndim == 3 and m.shape[2] == 1:
        m = m[:, :, 0]
    if m.ndim != 2 or m.shape != tuple(shape_hw):
        raise ValueError(f"mask must have shape (H, W) = {tuple(shape_hw)} matching the "
                         f"images, got shape {np.shape(mask)}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"mask has non-finite (NaN/inf) values, shape {m.shape}")
    fg = m > 0.5
    if not fg.any():
        raise ValueError(f"mask has no foreground (no pixel > 0.5), shape {m.shape}")
    return fg


def _prepare(pred, gt, mask):
    """Validated (pred255, gt255, foreground-or-None)."""
    p, g = _check_pair(pred, gt)
    fg = None if mask is None else _check_mask(mask, p.shape[:2])
    return to_255(p), to_255(g), fg


# ---------------------------------------------------------------------------- conversion
def to_255(linear) -> np.ndarray:
    """LINEAR RGB in [0, 1] -> 8-bit sRGB code values 0..255 as float64 (same shape).

    ``round(clip(linear_to_srgb(clip(x, 0, 1)), 0, 1) * 255)``, computed in float32 for
    float32 input (float64 otherwise) exactly as :func:`~pica_mi.capture.images.write_image`
    quantises a PNG, so the result equals the PNG's code values.
    """
    a = _as_array(linear, "image")
    a = a.astype(np.float64 if a.dtype == np.float64 else np.float32, copy=False)
    enc = linear_to_srgb(np.clip(a, 0.0, 1.0))
    return np.rint(np.clip(enc, 0.0, 1.0) * 255).astype(np.float64)


# ---------------------------------------------------------------------------- MSE / PSNR
def _mse(p255: np.ndarray, g255: np.ndarray, fg: np.ndarray | None) -> float:
    d = p255 - g255
    sq = d * d
    if fg is not None:
        sq = sq[fg]                          # (n_fg, 3)
    return float(np.mean(sq, dtype=np.float64))


def mse_255(pred, gt, mask=None) -> float:
    """Mean squared error over pixels and channels of the 0..255 sRGB images.

    With ``mask``, only foreground pixels (mask > 0.5) count; ValueError if there are none.
    """
    p255, g255, fg = _prepare(pred, gt, mask)
    return _mse(p255, g255, fg)


def mse_regions(pred, gt, mask, band_px: int = 2) -> dict:
    """Where an image's MSE comes from: ``{"silhouette": ..., "head": ..., "background": ...}``,
    the squared error summed over each region and divided by the number of ALL pixels (and
    channels), so that the three add up to :func:`mse_255` of the whole image.

    ``silhouette`` is the band of pixels within ``band_px`` of the mask's outline (on either
    side; distance max(|dx|, |dy|); the image's edge is no outline), ``head`` the foreground
    inside it, ``background`` the rest."""
    from scipy import ndimage

    if band_px < 1:
        raise ValueError(f"band_px must be >= 1, got {band_px}")
    p255, g255, fg = _prepare(pred, gt, mask)
    sq = ((p255 - g255) ** 2).mean(-1)                       # (H, W)
    square = np.ones((3, 3), bool)                          # distance: max(|dx|, |dy|)
    band = ndimage.binary_dilation(fg, square, iterations=band_px) & \
        ~ndimage.binary_erosion(fg, square, iterations=band_px, border_value=1)
    n = sq.size
    return {"silhouette": float(sq[band].sum() / n), "head": float(sq[fg & ~band].sum() / n),
            "background": float(sq[~fg & ~band].sum() / n)}


def psnr_from_mse(mse: float, peak: float = _PEAK) -> float:
    """``10 log10(peak**2 / mse)`` in dB; ``inf`` for ``mse == 0``."""
    mse = float(mse)
    if not math.isfinite(mse) or mse < 0:
        raise ValueError(f"mse must be finite and >= 0, got {mse}")
    if mse == 0.0:
        return float("inf")
    return float(10.0 * math.log10(float(peak) ** 2 / mse))


# ---------------------------------------------------------------------------- SSIM
def _box_mean_valid(x: np.ndarray, win: int) -> np.ndarray:
    """Mean over every win x win window lying fully inside ``x`` (axes 0, 1):
    (H, W, ...) -> (H - win + 1, W - win + 1, ...). Separable running sums in float64."""
    out = x
    for axis in (0, 1):
        pad_width = [(0, 0)] * out.ndim
        pad_width[axis] = (1, 0)
        c = np.pad(np.cumsum(out, axis=axis, dtype=np.float64), pad_width)
        hi = [slice(None)] * out.ndim
        lo = [slice(None)] * out.ndim
        hi[axis] = slice(win, None)
        lo[axis] = slice(0, c.shape[axis] - win)
        out = c[tuple(hi)] - c[tuple(lo)]
    return out / float(win * win)


def _ssim_map(x: np.ndarray, y: np.ndarray, data_range: float = _PEAK,
              win: int = SSIM_WIN) -> np.ndarray:
    """SSIM map of two (H, W, C) float64 images over the valid windows:
    (H - win + 1, W - win + 1, C); entry (i, j) is the window centred on pixel
    (i + (win - 1) // 2, j + (win - 1) // 2)."""
    h, w = x.shape[:2]
    if h < win or w < win:
        raise ValueError(f"images must be at least {win} x {win} pixels for SSIM "
                         f"(the window size), got shape {x.shape}")
    n = win * win
    cov_norm = n / (n - 1.0)                          # sample covariance, as skimage
    c1 = (SSIM_K1 * data_range) ** 2
    c2 = (SSIM_K2 * data_range) ** 2
    ux = _box_mean_valid(x, win)
    uy = _box_mean_valid(y, win)
    vx = cov_norm * (_box_mean_valid(x * x, win) - ux * ux)
    vy = cov_norm * (_box_mean_valid(y * y, win) - uy * uy)
    vxy = cov_norm * (_box_mean_valid(x * y, win) - ux * uy)
    num = (2.0 * ux * uy + c1) * (2.0 * vxy + c2)
    den = (ux * ux + uy * uy + c1) * (vx + vy + c2)
    return num / den


def _ssim(p255: np.ndarray, g255: np.ndarray, fg: np.ndarray | None) -> float:
    if fg is None:
        return float(np.mean(_ssim_map(g255, p255), dtype=np.float64))
    # Background does not count as error: take the ground truth there.
    comp = np.where(fg[:, :, None], p255, g255)
    smap = _ssim_map(g255, comp)
    pad = (SSIM_WIN - 1) // 2
    h, w = fg.shape
    rows = np.flatnonzero(fg.any(axis=1))
    cols = np.flatnonzero(fg.any(axis=0))
    # Bounding box in pixel coordinates -> window-centre indices of the map, clamped to the
    # centres whose window lies inside the image (never empty: the range is monotone).
    r0 = min(max(rows[0], pad), h - 1 - pad) - pad
    r1 = min(max(rows[-1], pad), h - 1 - pad) - pad
    c0 = min(max(cols[0], pad), w - 1 - pad) - pad
    c1 = min(max(cols[-1], pad), w - 1 - pad) - pad
    return float(np.mean(smap[r0:r1 + 1, c0:c1 + 1], dtype=np.float64))


def ssim_255(pred, gt, mask=None) -> float:
    """Mean SSIM of the 0..255 sRGB images (skimage's defaults; see the module docstring).

    Equals ``skimage.metrics.structural_similarity(to_255(gt), to_255(pred),
    channel_axis=-1, data_range=255)`` to float rounding. Needs H, W >= 7.

    With ``mask``: ``pred`` is composited over ``gt`` outside the foreground (mask > 0.5),
    so background pixels are identical and carry no error, and the SSIM map is averaged
    over the foreground's bounding box (window centres in the box, clamped to the centres
    whose 7 x 7 window lies inside the image) rather than the whole image, so that the
    trivially perfect background far from the subject does not inflate the score. Windows
    straddling the silhouette still see the (identical) background inside the box.
    """
    p255, g255, fg = _prepare(pred, gt, mask)
    return _ssim(p255, g255, fg)


# ---------------------------------------------------------------------------- LPIPS
def _lpips_model(lpips, cache=None):
    """An :class:`pica_mi.metrics.lpips.LPIPS` from a network name or an instance."""
    from pica_mi.metrics.lpips import LPIPS

    return lpips if isinstance(lpips, LPIPS) else LPIPS(lpips, cache=cache)


def _lpips(p255: np.ndarray, g255: np.ndarray, fg: np.ndarray | None, model) -> float:
    import torch

    if fg is not None:
        p255 = np.where(fg[:, :, None], p255, g255)

    def nchw(a255):                                 # (H, W, 3) 0..255 -> (1, 3, H, W) [0, 1]
        return torch.from_numpy((a255 / 255.0).astype(np.float32)).permute(2, 0, 1)[None]

    with torch.no_grad():
        return float(model(nchw(g255), nchw(p255))[0])


def lpips_255(pred, gt, mask=None, net="alex", cache=None) -> float:
    """LPIPS distance of the 8-bit sRGB images (lower is more similar; 0 when equal).

    ``pred``, ``gt``: LINEAR RGB (H, W, 3) in [0, 1], converted with :func:`to_255` and
    divided by 255; ``net``: ``"alex"``, ``"vgg"`` or a :class:`pica_mi.metrics.lpips.LPIPS`
    (reuse one across calls); ``cache``: the weights folder (see
    :func:`pica_mi.metrics.lpips.default_lpips_cache`). With ``mask``, ``pred`` is
    composited over ``gt`` outside the foreground (mask > 0.5). Raises
    :class:`pica_mi.metrics.lpips.LPIPSWeightsMissing` if the weights were never converted.
    """
    model = _lpips_model(net, cache)
    p255, g255, fg = _prepare(pred, gt, mask)
    return _lpips(p255, g255, fg, model)


# ---------------------------------------------------------------------------- all together
def image_metrics(pred, gt, mask=None, lpips=None) -> dict:
    """``{"mse": ..., "psnr": ..., "ssim": ...}`` (floats) for one image pair; see
    :func:`mse_255`, :func:`psnr_from_mse` and :func:`ssim_255` for the definitions.

    ``lpips="alex"`` / ``"vgg"`` / an LPIPS instance adds ``"lpips"`` (:func:`lpips_255`;
    LPIPSWeightsMissing if its weights are not in the default cache)."""
    model = None if lpips is None else _lpips_model(lpips)
    p255, g255, fg = _prepare(pred, gt, mask)
    mse = _mse(p255, g255, fg)
    out = {"mse": mse, "psnr": psnr_from_mse(mse), "ssim": _ssim(p255, g255, fg)}
    if model is not None:
        out["lpips"] = _lpips(p255, g255, fg, model)
    return out
