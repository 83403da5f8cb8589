"""pica_mi.metrics: the accumulator (.accumulate), metrics JSON (.results), markdown tables
(.report), heatmaps, image grids and turntables (.figures)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pica_mi.capture.images import linear_to_srgb, srgb_to_linear, write_image
from pica_mi.metrics import (MetricsAccumulator, error_heatmap, image_grid, image_metrics,
                             markdown_table, per_image_path, psnr_from_mse, read_metrics_json,
                             turntable, write_metrics_json)


def _pair(seed: int, noise: float, shape=(24, 32, 3)):
    rng = np.random.default_rng(seed)
    gt = rng.random(shape).astype(np.float32)
    pred = np.clip(gt + rng.normal(0, noise, shape), 0, 1).astype(np.float32)
    return pred, gt


def _strict_json(text: str):
    def bad(c):
        raise AssertionError(f"non-standard JSON constant {c}")
    return json.loads(text, parse_constant=bad)


def _no_temp_files(folder):
    return [p.name for p in folder.iterdir() if p.name.startswith(".") or ".tmp" in p.name]


# ---------------------------------------------------------------------------- accumulator
def test_accumulator_summary_and_per_image():
    acc = MetricsAccumulator()
    pairs = [_pair(i, n) for i, n in enumerate((0.01, 0.05, 0.2))]
    expected = [image_metrics(p, g) for p, g in pairs]
    for i, (p, g) in enumerate(pairs):
        rec = acc.add(f"img{i}", p, g, lpips=0.1 * (i + 1), camera=f"cam{i}")
        assert rec["mse"] == expected[i]["mse"]
    assert len(acc) == 3
    s = acc.summary()
    assert s["n_images"] == 3
    assert s["mse"] == pytest.approx(np.mean([e["mse"] for e in expected]))
    assert s["psnr"] == pytest.approx(np.mean([e["psnr"] for e in expected]))
    assert s["ssim"] == pytest.approx(np.mean([e["ssim"] for e in expected]))
    assert s["psnr_of_mean_mse"] == pytest.approx(psnr_from_mse(s["mse"]))
    assert s["psnr_of_mean_mse"] < s["psnr"]          # Jensen: errors differ a lot
    assert s["lpips"] == pytest.approx(0.2)
    assert "camera" not in s
    per = acc.per_image()
    assert [r["name"] for r in per] == ["img0", "img1", "img2"]
    assert per[2]["camera"] == "cam2" and per[2]["ssim"] == expected[2]["ssim"]
    per[0]["mse"] = -1                                  # copies, not the stored records
    assert acc.per_image()[0]["mse"] == expected[0]["mse"]


def test_accumulator_mask_and_errors():
    pred, gt = _pair(0, 0.1)
    mask = np.zeros(gt.shape[:2])
    mask[5:15, 5:20] = 1
    acc = MetricsAccumulator()
    acc.add("m", pred, gt, mask)
    assert acc.per_image()[0] == {"name": "m", **image_metrics(pred, gt, mask)}
    with pytest.raises(ValueError, match="already added"):
        acc.add("m", pred, gt)
    with pytest.raises(ValueError, match="overwrite"):
        acc.add("n", pred, gt, ssim=1.0)
    with pytest.raises(ValueError, match="mask has no foreground"):
        acc.add("e", pred, gt, np.zeros(gt.shape[:2]))
    assert len(acc) == 1
    with pytest.raises(ValueError, match="no images"):
        MetricsAccumulator().summary()


def test_accumulator_psnr_inf_when_identical():
    pred, gt = _pair(1, 0.05)
    acc = MetricsAccumulator()
    acc.add("same", gt, gt)
    acc.add("diff", pred, gt)
    s = acc.summary()
    assert s["psnr"] == float("inf")
    assert math.isfinite(s["psnr_of_mean_mse"])


# ---------------------------------------------------------------------------- JSON
def test_metrics_json_round_trip_and_merge(tmp_path):
    path = tmp_path / "eval" / "metrics.json"
    acc = MetricsAccumulator()
    acc.add("a", *_pair(0, 0.05))
    acc.add("b", *_pair(1, 0.02))
    test = acc.summary()
    write_metrics_json(path, {"test": test}, per_image={"test": acc.per_image()})
    data = _strict_json(path.read_text())
    assert set(data) == {"test"}
    for k in ("mse", "psnr", "ssim", "psnr_of_mean_mse"):
        assert data["test"][k] == pytest.approx(test[k], rel=1e-5)
    assert data["test"]["n_images"] == 2 and isinstance(data["test"]["n_images"], int)
    assert len(repr(data["test"]["mse"])) <= 12                 # rounded
    per_path = per_image_path(path)
    assert per_path == tmp_path / "eval" / "metrics_per_image.json"
    per = _strict_json(per_path.read_text())
    assert [r["name"] for r in per["test"]] == ["a", "b"]

    # A second split merges in; the first is kept.
    write_metrics_json(path, {"val": {"mse": 1.5, "psnr": 46.37, "ssim": 0.99, "n_images": 1}},
                       per_image={"val": [{"name": "c", "mse": 1.5}]})
    data = read_metrics_json(path)
    assert set(data) == {"test", "val"}
    assert data["val"]["mse"] == 1.5
    assert data["test"]["ssim"] == pytest.approx(test["ssim"], rel=1e-5)
    assert set(_strict_json(per_path.read_text())) == {"test", "val"}

    # Rewriting a split replaces it; other splits stay.
    write_metrics_json(path, {"test": {"mse": 2.0, "psnr": 45.0, "ssim": 0.5, "n_images": 7}})
    data = read_metrics_json(path)
    assert data["test"] == {"mse": 2.0, "psnr": 45.0, "ssim": 0.5, "n_images": 7}
    assert data["val"]["n_images"] == 1
    assert _no_temp_files(tmp_path / "eval") == []


def test_metrics_json_inf_is_strict_json(tmp_path):
    path = tmp_path / "metrics.json"
    write_metrics_json(path, {"train": {"mse": 0.0, "psnr": float("inf"), "ssim": 1.0,
                                        "n_images": np.int64(3)}})
    raw = _strict_json(path.read_text())
    assert raw["train"]["psnr"] is None and raw["train"]["n_images"] == 3
    assert read_metrics_json(path)["train"]["psnr"] == float("inf")


def test_metrics_json_refuses_to_clobber_bad_file(tmp_path):
    path = tmp_path / "metrics.json"
    path.write_text("[1, 2")
    with pytest.raises(ValueError, match="not valid JSON"):
        write_metrics_json(path, {"test": {"mse": 1.0}})
    assert path.read_text() == "[1, 2"
    path.write_text("[1, 2]")
    with pytest.raises(ValueError, match="expected an object"):
        write_metrics_json(path, {"test": {"mse": 1.0}})


# ---------------------------------------------------------------------------- markdown
def test_markdown_table():
    results = {"PiCA": {"mse": 12.3456, "psnr": 31.98765, "ssim": 0.912345, "n_images": 4},
               "PVA|x": {"mse": 20.0, "psnr": 29.1, "ssim": 0.8, "lpips": 0.123456},
               "exact": {"mse": 0.0, "psnr": float("inf"), "ssim": 1.0}}
    md = markdown_table(results)
    lines = md.strip().split("\n")
    assert len(lines) == 2 + 3
    assert lines[0] == "| method | MSE | PSNR (dB) | SSIM | LPIPS |"
    assert set(lines[1]) <= set("|:-")
    assert lines[2] == "| PiCA | 12.35 | 31.99 | 0.9123 | – |"
    assert lines[3] == "| PVA\\|x | 20.00 | 29.10 | 0.8000 | 0.1235 |"
    assert lines[4] == "| exact | 0.00 | inf | 1.0000 | – |"
    # Columns absent from every row are skipped.
    md2 = markdown_table({"a": {"psnr": 30.0, "ssim": 0.9}})
    assert md2.split("\n")[0] == "| method | PSNR (dB) | SSIM |"
    assert "LPIPS" not in md2 and "MSE" not in md2
    md3 = markdown_table(results, columns=("ssim", "n_images"))
    assert md3.split("\n")[2] == "| PiCA | 0.9123 | 4 |"


# ---------------------------------------------------------------------------- heatmap
def _luma(linear_rgb):
    return linear_rgb @ np.array([0.2126, 0.7152, 0.0722])


def test_error_heatmap_brighter_where_error_larger(tmp_path):
    from matplotlib import colormaps

    gt = np.full((8, 40, 3), 0.2, np.float32)
    pred = gt.copy()
    pred[:, 10:20] = 0.25
    pred[:, 20:30] = 0.5
    pred[:, 30:] = 1.0
    hm = error_heatmap(pred, gt)
    assert hm.shape == (8, 40, 3) and hm.dtype == np.float32
    assert np.all(np.isfinite(hm)) and hm.min() >= 0 and hm.max() <= 1
    y = _luma(hm)
    assert y[4, 5] < y[4, 15] < y[4, 25] < y[4, 35]
    # The largest error sits at the top of the colormap; written as sRGB PNG the colours
    # are the colormap's own.
    top = np.asarray(colormaps["inferno"](1.0)[:3])
    bottom = np.asarray(colormaps["inferno"](0.0)[:3])
    np.testing.assert_allclose(linear_to_srgb(hm[4, 35].astype(np.float64)), top, atol=1e-4)
    np.testing.assert_allclose(linear_to_srgb(hm[4, 5].astype(np.float64)), bottom, atol=1e-4)
    from PIL import Image
    write_image(tmp_path / "hm.png", hm)
    png = np.asarray(Image.open(tmp_path / "hm.png"), dtype=np.float64)
    assert np.abs(png[4, 35] - np.round(top * 255)).max() <= 1
    # A fixed vmax: the same error is darker on a larger scale.
    assert _luma(error_heatmap(pred, gt, vmax=1000.0))[4, 35] < y[4, 35]
    # Masked: background shows zero error.
    mask = np.zeros((8, 40))
    mask[:, :25] = 1
    ym = _luma(error_heatmap(pred, gt, mask))
    assert ym[4, 35] == pytest.approx(y[4, 5]) and ym[4, 15] > ym[4, 5]
    with pytest.raises(ValueError, match="vmax"):
        error_heatmap(pred, gt, vmax=0.0)
    with pytest.raises(ValueError, match="shape mismatch"):
        error_heatmap(pred[:, :5], gt)


# ---------------------------------------------------------------------------- grid
def test_image_grid_grows_with_rows(tmp_path):
    from PIL import Image

    rows = [tuple(reversed(_pair(i, 0.1, (30, 40, 3)))) for i in range(3)]  # (gt, pred)
    one = image_grid(rows[:1], tmp_path / "one.png", labels=["first"], title="Test split")
    three = image_grid(rows, tmp_path / "three.png", labels=["a", "b", "c"],
                       masks=[None, np.ones((30, 40)), None])
    assert one == tmp_path / "one.png"
    with Image.open(one) as a, Image.open(three) as b:
        assert a.format == b.format == "PNG"
        (w1, h1), (w3, h3) = a.size, b.size
        px = np.asarray(b.convert("RGB"))
    assert h3 > 2 * h1 * 0.9 and h3 > h1
    assert abs(w3 - w1) <= 0.1 * w1
    assert px.std() > 10                        # not blank
    assert _no_temp_files(tmp_path) == []
    with pytest.raises(ValueError, match="labels"):
        image_grid(rows, tmp_path / "bad.png", labels=["x"])
    with pytest.raises(ValueError, match="at least one"):
        image_grid([], tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_image_grid_does_not_touch_pyplot(tmp_path):
    import matplotlib

    backend = matplotlib.get_backend()
    image_grid([(np.zeros((10, 10, 3)), np.ones((10, 10, 3)))], tmp_path / "g.png")
    assert matplotlib.get_backend() == backend
    import sys
    if "matplotlib.pyplot" in sys.modules:
        assert sys.modules["matplotlib.pyplot"].get_fignums() == []


# ---------------------------------------------------------------------------- turntable
def _frames(n, h=20, w=28):
    return [np.full((h, w, 3), srgb_to_linear((20 + 40 * i) / 255), np.float32)
            for i in range(n)]


def test_turntable_gif_frames(tmp_path):
    import imageio.v3 as iio

    frames = _frames(5)
    frames[2][5:10, 5:10] = [1.0, 0.0, 0.0]
    out = turntable(frames, tmp_path / "spin.gif", fps=10)
    assert out == tmp_path / "spin.gif"
    data = iio.imread(out, index=None)
    assert data.shape[:3] == (5, 20, 28)
    assert abs(float(data[3, 0, 0, 0]) - (20 + 40 * 3)) <= 8        # palette quantisation
    assert data[2, 7, 7, 0] > 200 and data[2, 7, 7, 1] < 60
    assert _no_temp_files(tmp_path) == []
    with pytest.raises(ValueError, match="frame 1 has shape"):
        turntable([frames[0], frames[1][:10]], tmp_path / "bad.gif")
    with pytest.raises(ValueError, match=".gif or .mp4"):
        turntable(frames, tmp_path / "spin.avi")
    with pytest.raises(ValueError, match="at least one frame"):
        turntable([], tmp_path / "bad.gif")
    assert not (tmp_path / "bad.gif").exists()


def test_turntable_mp4_padded(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v3 as iio

    out = turntable(_frames(4, 20, 28), tmp_path / "spin.mp4", fps=12)
    data = iio.imread(out, index=None, plugin="FFMPEG")
    assert data.shape[0] == 4
    assert data.shape[1:3] == (32, 32)
    assert abs(float(data[1, 10, 10].mean()) - 60) <= 6
    assert abs(float(data[1, 30, 30].mean()) - 60) <= 6            # padding repeats the edge


def test_turntable_writes_as_render_does(tmp_path):
    """turntable checks the frames and leaves the file to render's write_animation."""
    import imageio.v3 as iio

    from pica_mi.render.outputs import write_animation

    frames = _frames(3)
    frames[1][2:6, 3:9] = [0.0, 1.0, 0.0]
    a = turntable(frames, tmp_path / "t.gif", fps=8)
    b = write_animation(tmp_path / "w.gif", frames, fps=8)
    assert a.read_bytes() == b.read_bytes()
    assert iio.imread(a, index=None)[1, 4, 5, 1] > 200
    bad = [frames[0], np.full_like(frames[0], np.nan)]
    with pytest.raises(ValueError, match="frame 1 has non-finite"):
        turntable(bad, tmp_path / "nan.gif")
    with pytest.raises(ValueError, match="fps must be > 0"):
        turntable(frames, tmp_path / "t.gif", fps=0)
