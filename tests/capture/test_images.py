"""Image IO: sRGB curve, PNG 8/16-bit and EXR round trips, masks, bad files."""
from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from pica_mi.capture import (CaptureError, linear_to_srgb, read_image, read_mask,
                             srgb_to_linear, write_image, write_mask)
from pica_mi.capture.images import image_size


def test_srgb_curve_known_values():
    assert linear_to_srgb(0.5) == pytest.approx(0.7353569830524495, abs=1e-9)
    assert srgb_to_linear(0.7353569830524495) == pytest.approx(0.5, abs=1e-9)
    assert srgb_to_linear(0.02) == pytest.approx(0.02 / 12.92, abs=1e-12)  # linear toe
    assert srgb_to_linear(0.5) == pytest.approx(((0.5 + 0.055) / 1.055) ** 2.4, abs=1e-12)
    assert linear_to_srgb(0.0031308) == pytest.approx(0.04045, abs=1e-6)
    np.testing.assert_allclose(linear_to_srgb([0.0, 1.0]), [0.0, 1.0], atol=1e-12)
    x = np.linspace(0, 1, 101)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(x)), x, atol=1e-12)


def test_fast_srgb_encoding_matches_colour_science():
    import colour

    x = np.concatenate([np.linspace(0, 1, 5001), [0.0031308, 0.00313, 0.0031316]])
    np.testing.assert_allclose(linear_to_srgb(x), colour.cctf_encoding(x, function="sRGB"),
                               rtol=0, atol=1e-12)
    x32 = x.astype(np.float32)
    assert linear_to_srgb(x32).dtype == np.float32
    np.testing.assert_allclose(linear_to_srgb(x32), colour.cctf_encoding(x32, function="sRGB"),
                               rtol=0, atol=1e-6)


def test_8bit_png_codes_survive_decode_and_encode(tmp_path):
    codes = np.arange(256, dtype=np.uint8).reshape(16, 16)
    from PIL import Image
    Image.fromarray(np.stack([codes] * 3, axis=2)).save(tmp_path / "codes.png")
    again = write_image(tmp_path / "again.png", read_image(tmp_path / "codes.png"))
    np.testing.assert_array_equal(np.asarray(Image.open(again))[:, :, 1], codes)


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("channels", [3, 4])
def test_png_round_trip_to_quantisation_precision(tmp_path, rng, bits, channels):
    img = rng.uniform(size=(13, 17, channels))
    path = write_image(tmp_path / f"a{bits}.png", img, bit_depth=bits)
    back = read_image(path)
    assert back.dtype == np.float32 and back.shape == img.shape
    step = 1.0 / ((1 << bits) - 1)
    enc_back = linear_to_srgb(back[..., :3])
    assert np.max(np.abs(enc_back - linear_to_srgb(img[..., :3]))) <= 0.5 * step + 1e-6
    if channels == 4:  # alpha is stored linearly
        assert np.max(np.abs(back[..., 3] - img[..., 3])) <= 0.5 * step + 1e-6
    assert image_size(path) == (17, 13)
    # the file holds sRGB-encoded values: mid grey is about 188/255, not 128/255
    grey = write_image(tmp_path / "grey.png", np.full((2, 2, 3), 0.5), bit_depth=8)
    from PIL import Image
    assert np.asarray(Image.open(grey))[0, 0, 0] == round(0.7353569830524495 * 255)


def test_png_values_outside_0_1_are_clipped(tmp_path):
    img = np.array([[[-0.5, 0.25, 2.0]]])
    back = read_image(write_image(tmp_path / "c.png", img, bit_depth=16))
    np.testing.assert_allclose(back[0, 0], [0.0, 0.25, 1.0], atol=1e-4)


@pytest.mark.parametrize("bit_depth, tol", [(16, 1e-3), (32, 0.0)])
def test_exr_round_trip_is_linear(tmp_path, rng, bit_depth, tol):
    img = rng.uniform(0, 4, size=(9, 11, 3)).astype(np.float32)
    back = read_image(write_image(tmp_path / "a.exr", img, bit_depth=bit_depth))
    assert back.shape == (9, 11, 3) and back.dtype == np.float32
    np.testing.assert_allclose(back, img, rtol=tol, atol=0)
    assert image_size(tmp_path / "a.exr") == (11, 9)


@pytest.mark.parametrize("name, bits, tol", [("m.png", 8, 0.5 / 255), ("m.png", 16, 0.5 / 65535),
                                             ("m.exr", 16, 1e-3)])
def test_mask_round_trip_without_colour_transform(tmp_path, rng, name, bits, tol):
    mask = rng.uniform(size=(7, 5))
    back = read_mask(write_mask(tmp_path / name, mask, bit_depth=bits))
    assert back.shape == (7, 5) and back.dtype == np.float32
    assert np.max(np.abs(back - mask)) <= tol + 1e-7


def _png_with_filters(raw: np.ndarray) -> bytes:
    """16-bit RGB PNG using filter type (row % 5) on each row (reference encoder)."""
    h, w, ch = raw.shape
    data = raw.astype(">u2").view(np.uint8).reshape(h, w * ch * 2).astype(int)
    bpp = ch * 2
    out = bytearray()
    for r in range(h):
        ftype = r % 5
        line, prior = data[r], (data[r - 1] if r else np.zeros_like(data[r]))
        out.append(ftype)
        for i in range(len(line)):
            a = line[i - bpp] if i >= bpp else 0
            b = prior[i]
            c = prior[i - bpp] if i >= bpp else 0
            if ftype == 0:
                pred = 0
            elif ftype == 1:
                pred = a
            elif ftype == 2:
                pred = b
            elif ftype == 3:
                pred = (a + b) // 2
            else:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            out.append((line[i] - pred) & 0xFF)

    def chunk(t, body):
        return struct.pack(">I", len(body)) + t + body + struct.pack(">I", zlib.crc32(t + body))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(bytes(out))) + chunk(b"IEND", b""))


def test_16bit_png_decoder_handles_every_filter_type(tmp_path, rng):
    raw = rng.integers(0, 65536, size=(10, 6, 3), dtype=np.uint16)
    path = tmp_path / "filters.png"
    path.write_bytes(_png_with_filters(raw))
    back = read_image(path)
    np.testing.assert_allclose(back, srgb_to_linear(raw / 65535.0), atol=1e-6)


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("keep", [0.5, "no-iend", 20])
def test_truncated_png_raises_naming_the_file(tmp_path, rng, bits, keep):
    good = write_image(tmp_path / "good.png", rng.uniform(size=(20, 20, 3)), bit_depth=bits)
    data = good.read_bytes()
    n = int(len(data) * keep) if isinstance(keep, float) else (len(data) - 12 if keep ==
                                                                "no-iend" else keep)
    bad = tmp_path / f"cut_{bits}.png"
    bad.write_bytes(data[:n])
    with pytest.raises(CaptureError, match="truncated") as info:
        read_image(bad)
    assert bad.name in str(info.value)
    with pytest.raises(CaptureError) as info:
        read_mask(bad)
    assert bad.name in str(info.value)


def test_corrupt_png_byte_is_caught_by_crc(tmp_path, rng):
    good = write_image(tmp_path / "good.png", rng.uniform(size=(20, 20, 3)))
    data = bytearray(good.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad = tmp_path / "flipped.png"
    bad.write_bytes(bytes(data))
    with pytest.raises(CaptureError, match="flipped.png"):
        read_image(bad)


def test_missing_and_non_image_files(tmp_path):
    with pytest.raises(CaptureError, match="nope.png.*not found"):
        read_image(tmp_path / "nope.png")
    with pytest.raises(CaptureError, match="nope.exr"):
        read_image(tmp_path / "nope.exr")
    text = tmp_path / "text.png"
    text.write_text("not an image at all")
    with pytest.raises(CaptureError, match="text.png.*not a PNG"):
        read_image(text)
    with pytest.raises(CaptureError, match="img.tif.*unsupported"):
        read_image(tmp_path / "img.tif")


def test_nan_pixels_in_exr_raise(tmp_path):
    import OpenEXR

    img = np.ones((4, 4, 3), np.float16)
    img[1, 2, 0] = np.nan
    path = tmp_path / "nan.exr"
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                      {"RGB": img}) as f:
        f.write(str(path))
    with pytest.raises(CaptureError, match="non-finite") as info:
        read_image(path)
    assert "nan.exr" in str(info.value)


def test_truncated_exr_raises(tmp_path, rng):
    good = write_image(tmp_path / "g.exr", rng.uniform(size=(16, 16, 3)))
    bad = tmp_path / "cut.exr"
    bad.write_bytes(good.read_bytes()[:200])
    with pytest.raises(CaptureError, match="cut.exr"):
        read_image(bad)


@pytest.mark.parametrize("name", ["s.png", "s.exr"])
def test_expect_size_names_path_and_both_sizes(tmp_path, rng, name):
    path = write_image(tmp_path / name, rng.uniform(size=(6, 8, 3)))
    assert read_image(path, expect_size=(8, 6)).shape == (6, 8, 3)
    with pytest.raises(CaptureError) as info:
        read_image(path, expect_size=(10, 6))
    msg = str(info.value)
    assert name in msg and "8x6" in msg and "10x6" in msg


def test_writes_are_atomic_and_refuse_bad_data(tmp_path, rng):
    write_image(tmp_path / "a.png", rng.uniform(size=(4, 4, 3)))
    write_image(tmp_path / "a.png", rng.uniform(size=(4, 4, 3)))  # overwrite in place
    bad = np.zeros((4, 4, 3))
    bad[0, 0, 0] = np.nan
    with pytest.raises(CaptureError, match="b.png"):
        write_image(tmp_path / "b.png", bad)
    with pytest.raises(CaptureError, match="c.exr"):
        write_image(tmp_path / "c.exr", np.full((2, 2, 3), 1e6))  # beyond half range
    with pytest.raises(CaptureError, match="shape"):
        write_image(tmp_path / "d.png", np.zeros((4, 4, 5)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]
