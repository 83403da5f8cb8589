"""pica_mi.metrics.image_metrics: 8-bit conversion, MSE / PSNR, SSIM against scikit-image,
masks and input validation."""
from __future__ import annotations

import math

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from pica_mi.capture.images import srgb_to_linear, write_image
from pica_mi.metrics import (image_metrics, mse_255, mse_regions, psnr_from_mse, ssim_255,
                             to_255)

SIZES = [(7, 7), (8, 13), (37, 53), (53, 37), (64, 64), (100, 31)]


def _skimage_ssim(pred, gt) -> float:
    return float(structural_similarity(to_255(gt), to_255(pred), channel_axis=-1,
                                       data_range=255))


def _structured(h: int, w: int, kind: str, rng) -> tuple[np.ndarray, np.ndarray]:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    yy /= max(h - 1, 1)
    xx /= max(w - 1, 1)
    if kind == "gradient_gain":
        gt = np.stack([xx, yy, 0.5 * (xx + yy)], -1)
        pred = 0.8 * gt + 0.05
    elif kind == "checker_shift":
        c = ((np.floor(xx * w / 4) + np.floor(yy * h / 4)) % 2)
        gt = np.stack([c, 1 - c, 0.25 + 0.5 * c], -1)
        pred = np.roll(gt, 1, axis=1)
    elif kind == "sine_noise":
        s = 0.5 + 0.4 * np.sin(12 * xx + 5 * yy)
        gt = np.stack([s, s ** 2, 1 - s], -1)
        pred = gt + rng.normal(0, 0.05, gt.shape)
    elif kind == "constant_vs_texture":
        gt = np.full((h, w, 3), 0.3)
        pred = gt + 0.2 * rng.random((h, w, 3))
    elif kind == "saturated":
        gt = np.clip(2.0 * np.stack([xx, yy, xx * yy], -1) - 0.5, -0.2, 1.3)  # clips both ends
        pred = gt[::-1, ::-1].copy()
    else:  # pragma: no cover
        raise AssertionError(kind)
    return pred.astype(np.float32), gt.astype(np.float32)


# ---------------------------------------------------------------------------- to_255
def test_to_255_equals_png_code_values(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(1)
    img = rng.uniform(-0.1, 1.1, (9, 11, 3)).astype(np.float32)
    img[0, 0] = [np.float32(srgb_to_linear(k / 255)) for k in (0, 128, 255)]
    write_image(tmp_path / "x.png", img)
    png = np.asarray(Image.open(tmp_path / "x.png"), dtype=np.float64)
    got = to_255(img)
    assert got.dtype == np.float64 and got.shape == img.shape
    np.testing.assert_array_equal(got, png)
    np.testing.assert_array_equal(got[0, 0], [0, 128, 255])
    assert got.min() >= 0 and got.max() <= 255 and np.all(got == np.round(got))


# ---------------------------------------------------------------------------- MSE / PSNR
def test_known_mse_and_psnr():
    gt = np.zeros((16, 20, 3), np.float32)
    pred = np.full_like(gt, np.float32(srgb_to_linear(10 / 255)))
    np.testing.assert_array_equal(to_255(pred), 10.0)
    assert mse_255(pred, gt) == pytest.approx(100.0, abs=1e-12)
    m = image_metrics(pred, gt)
    assert m["mse"] == pytest.approx(100.0, abs=1e-12)
    assert m["psnr"] == pytest.approx(28.1308, abs=1e-4)
    assert m["psnr"] == pytest.approx(10 * math.log10(255 ** 2 / 100))


def test_psnr_from_mse():
    assert psnr_from_mse(0.0) == float("inf")
    assert psnr_from_mse(255.0 ** 2) == pytest.approx(0.0)
    assert psnr_from_mse(1.0, peak=1.0) == pytest.approx(0.0)
    assert psnr_from_mse(1.0) == pytest.approx(48.1308, abs=1e-4)
    with pytest.raises(ValueError, match="mse"):
        psnr_from_mse(-1.0)
    with pytest.raises(ValueError, match="mse"):
        psnr_from_mse(float("nan"))


def test_identical_images():
    rng = np.random.default_rng(2)
    img = rng.random((37, 53, 3)).astype(np.float32)
    m = image_metrics(img, img.copy())
    assert m == {"mse": 0.0, "psnr": float("inf"), "ssim": 1.0}
    assert ssim_255(img, img) == 1.0
    mask = np.zeros((37, 53), np.float32)
    mask[5:20, 10:40] = 1
    assert image_metrics(img, img, mask) == {"mse": 0.0, "psnr": float("inf"), "ssim": 1.0}


def test_masked_mse_ignores_background():
    gt = np.full((20, 30, 3), 0.2, np.float32)
    pred = gt.copy()
    pred[:, 15:] = 0.9                    # big error on the right half only
    mask = np.zeros((20, 30), np.float32)
    mask[:, :15] = 1.0
    assert mse_255(pred, gt) > 1000
    assert mse_255(pred, gt, mask) == 0.0
    # Soft masks are thresholded at 0.5.
    soft = mask.copy()
    soft[:, 15:] = 0.4
    assert mse_255(pred, gt, soft) == 0.0
    soft[:, 15:] = 0.6
    assert mse_255(pred, gt, soft) == pytest.approx(mse_255(pred, gt))
    # Only foreground pixels enter the mean: one differing pixel among 4 foreground pixels.
    pred2 = gt.copy()
    pred2[0, 0] = np.float32(srgb_to_linear((to_255(gt)[0, 0, 0] + 6) / 255))
    m4 = np.zeros((20, 30), np.float32)
    m4[0, 0:4] = 1
    assert mse_255(pred2, gt, m4) == pytest.approx(36.0 / 4)
    assert mse_255(pred2, gt, m4) > mse_255(pred2, gt)


def test_mse_regions_split_the_error_by_distance_to_the_outline():
    gt = np.full((30, 30, 3), 0.2, np.float32)
    mask = np.zeros((30, 30), np.float32)
    mask[10:20, 10:20] = 1.0                       # a 10 x 10 head
    hit = np.float32(srgb_to_linear((to_255(gt)[0, 0, 0] + 10) / 255))  # +10 code values
    parts = {}
    for where, (y, x) in {"head": (15, 15), "silhouette": (10, 12), "outside": (8, 15),
                          "background": (2, 2)}.items():
        pred = gt.copy()
        pred[y, x] = hit
        parts[where] = mse_regions(pred, gt, mask)
        total = sum(parts[where].values())
        assert total == pytest.approx(mse_255(pred, gt), rel=1e-12)
        assert total == pytest.approx(100.0 / 900)
    assert parts["head"]["head"] > 0 and parts["head"]["silhouette"] == 0
    # on the outline, and 2 pixels outside it: both in the band
    assert parts["silhouette"]["silhouette"] > 0 and parts["outside"]["silhouette"] > 0
    assert parts["background"]["background"] > 0 and parts["background"]["silhouette"] == 0
    # the band is 2 pixels wide on either side: 4 rings of a 10 x 10 square
    band_px = 14 * 14 - 6 * 6
    all_wrong = np.full_like(gt, hit)
    r = mse_regions(all_wrong, gt, mask)
    assert r["silhouette"] == pytest.approx(100.0 * band_px / 900)
    assert r["head"] == pytest.approx(100.0 * 36 / 900)
    # a head cut off by the image's edge has no outline there
    edge = np.zeros((30, 30), np.float32)
    edge[:, :10] = 1.0
    assert mse_regions(all_wrong, gt, edge)["silhouette"] == pytest.approx(100.0 * 4 * 30 / 900)
    with pytest.raises(ValueError, match="band_px"):
        mse_regions(gt, gt, mask, band_px=0)
    with pytest.raises(ValueError, match="no foreground"):
        mse_regions(gt, gt, np.zeros((30, 30), np.float32))


# ---------------------------------------------------------------------------- SSIM
@pytest.mark.parametrize("h,w", SIZES)
def test_ssim_matches_skimage_random(h, w):
    rng = np.random.default_rng(h * 1000 + w)
    gt = rng.random((h, w, 3)).astype(np.float32)
    for noise in (0.02, 0.2):
        pred = np.clip(gt + rng.normal(0, noise, gt.shape), 0, 1).astype(np.float32)
        ref = _skimage_ssim(pred, gt)
        got = ssim_255(pred, gt)
        assert abs(got - ref) < 1e-6, (h, w, noise, got, ref)
    unrelated = rng.random((h, w, 3)).astype(np.float32)
    assert abs(ssim_255(unrelated, gt) - _skimage_ssim(unrelated, gt)) < 1e-6


@pytest.mark.parametrize("kind", ["gradient_gain", "checker_shift", "sine_noise",
                                  "constant_vs_texture", "saturated"])
@pytest.mark.parametrize("h,w", [(37, 53), (64, 48), (9, 120)])
def test_ssim_matches_skimage_structured(kind, h, w):
    pred, gt = _structured(h, w, kind, np.random.default_rng(7))
    ref = _skimage_ssim(pred, gt)
    got = ssim_255(pred, gt)
    assert abs(got - ref) < 1e-6, (kind, got, ref)
    assert got < 1.0
    assert image_metrics(pred, gt)["ssim"] == got


def test_ssim_is_symmetric_and_ordered():
    rng = np.random.default_rng(3)
    gt = rng.random((40, 40, 3)).astype(np.float32)
    small = np.clip(gt + rng.normal(0, 0.02, gt.shape), 0, 1).astype(np.float32)
    large = np.clip(gt + rng.normal(0, 0.2, gt.shape), 0, 1).astype(np.float32)
    assert ssim_255(small, gt) == pytest.approx(ssim_255(gt, small), abs=1e-12)
    assert 1.0 > ssim_255(small, gt) > ssim_255(large, gt)


def test_masked_ssim_composites_and_uses_bounding_box():
    h, w, pad = 40, 50, 3
    rng = np.random.default_rng(4)
    gt = rng.random((h, w, 3)).astype(np.float32)
    pred = np.clip(gt + rng.normal(0, 0.1, gt.shape), 0, 1).astype(np.float32)
    mask = np.zeros((h, w), np.float32)
    mask[10:25, 1:30] = 1.0               # touches the left border strip: box gets clamped

    # Errors outside the mask do not count.
    pred_bg_only = np.where(mask[..., None] > 0.5, gt, pred)
    assert ssim_255(pred_bg_only, gt, mask) == 1.0
    assert ssim_255(pred_bg_only, gt) < 0.99

    # Documented definition: skimage's full SSIM map of (gt, composite), averaged over the
    # window centres inside the mask's bounding box, clamped to the valid region.
    comp = np.where(mask[..., None] > 0.5, pred, gt)
    _, smap = structural_similarity(to_255(gt), to_255(comp), channel_axis=-1,
                                    data_range=255, full=True)
    r0, r1, c0, c1 = max(10, pad), min(24, h - 1 - pad), max(1, pad), min(29, w - 1 - pad)
    ref = float(smap[r0:r1 + 1, c0:c1 + 1].mean())
    got = ssim_255(pred, gt, mask)
    assert abs(got - ref) < 1e-6
    assert got < 1.0
    # The box average is lower than the whole-image average of the composite, which
    # would be inflated by perfect background.
    assert got < ssim_255(comp, gt)
    # A mask covering everything is the unmasked SSIM.
    assert ssim_255(pred, gt, np.ones((h, w))) == pytest.approx(ssim_255(pred, gt), abs=1e-12)
    # A single-pixel mask in a corner still gives a finite value from the nearest window.
    corner = np.zeros((h, w))
    corner[0, 0] = 1
    v = ssim_255(pred, gt, corner)
    assert math.isfinite(v) and v < 1.0


def test_accepts_float64_and_torch():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(5)
    gt = rng.random((16, 16, 3))
    pred = np.clip(gt + 0.05, 0, 1)
    a = image_metrics(pred, gt)
    b = image_metrics(torch.tensor(pred, requires_grad=True), torch.tensor(gt))
    assert a["mse"] > 0
    assert a == pytest.approx(b, rel=1e-6)


# ---------------------------------------------------------------------------- validation
@pytest.mark.parametrize("fn", [mse_255, ssim_255, image_metrics])
def test_shape_mismatch(fn):
    a = np.zeros((10, 12, 3), np.float32)
    b = np.zeros((12, 10, 3), np.float32)
    with pytest.raises(ValueError, match=r"shape mismatch.*\(10, 12, 3\).*\(12, 10, 3\)"):
        fn(a, b)


@pytest.mark.parametrize("fn", [mse_255, ssim_255, image_metrics])
def test_non_finite(fn):
    a = np.zeros((10, 10, 3), np.float32)
    b = a.copy()
    b[3, 4, 1] = np.nan
    with pytest.raises(ValueError, match=r"gt has 1 non-finite"):
        fn(a, b)
    b[3, 4, 1] = np.inf
    with pytest.raises(ValueError, match=r"pred has 1 non-finite"):
        fn(b, a)


def test_wrong_channels():
    with pytest.raises(ValueError, match=r"pred must be an \(H, W, 3\).*\(8, 8, 4\)"):
        mse_255(np.zeros((8, 8, 4)), np.zeros((8, 8, 4)))
    with pytest.raises(ValueError, match=r"gt must be an \(H, W, 3\).*\(8, 8\)"):
        mse_255(np.zeros((8, 8, 3)), np.zeros((8, 8)))


def test_bad_masks():
    a = np.zeros((10, 10, 3), np.float32)
    with pytest.raises(ValueError, match="mask has no foreground"):
        mse_255(a, a, np.zeros((10, 10)))
    with pytest.raises(ValueError, match="mask has no foreground"):
        ssim_255(a, a, np.full((10, 10), 0.5))
    with pytest.raises(ValueError, match=r"mask must have shape.*\(10, 10\).*\(10, 9\)"):
        image_metrics(a, a, np.ones((10, 9)))
    with pytest.raises(ValueError, match="mask has non-finite"):
        mse_255(a, a, np.full((10, 10), np.nan))
    # (H, W, 1) masks are accepted.
    assert mse_255(a, a, np.ones((10, 10, 1))) == 0.0


def test_ssim_too_small():
    a = np.zeros((6, 20, 3), np.float32)
    with pytest.raises(ValueError, match=r"at least 7 x 7.*\(6, 20, 3\)"):
        ssim_255(a, a)
    assert mse_255(a, a) == 0.0            # MSE has no size limit
