"""Image and mask IO: everything in memory is LINEAR RGB float32.

* PNG (8 or 16 bit) and JPEG are taken to be sRGB-encoded: colour channels are decoded with
  the sRGB curve (``colour.cctf_decoding(x, 'sRGB')``, through a lookup table); alpha is
  linear. PNG writes clip to [0, 1], encode with the same curve (:func:`linear_to_srgb`) and
  round to the nearest code value.
* EXR is linear: read as is (half / float / uint channels -> float32), written as half float
  (or float32 with ``bit_depth=32``).
* Masks are never colour transformed: PNG values / (2^bits - 1), EXR as stored.
* Arrays are ``(H, W, 3)`` RGB or ``(H, W, 4)`` RGBA, row 0 at the top of the image;
  grey images read as RGB (grey + alpha as RGBA).

Every write is atomic (a temporary file in the destination folder, then ``os.replace``), so a
reader never sees a half-written file. Every failed read raises
:class:`~pica_mi.capture.errors.CaptureError` naming the path: missing, truncated (checked
against the PNG chunk lengths, CRCs and ``IEND``), undecodable, non-finite values, or a size
other than ``expect_size=(W, H)``.

Pixel limit (decompression bombs): every decode of every format and bit depth (PNG 8-bit via
Pillow, PNG 16-bit via the decoder below, JPEG, EXR) goes through :func:`_decode`, which
reads the size the file's header declares and refuses more than :func:`max_image_pixels`
pixels (default :data:`MAX_PIXELS` = 8192 x 8192; the environment variable
``PICA_MI_MAX_IMAGE_PIXELS`` overrides it) before decompressing anything, with
``CaptureError(path, "declares W x H pixels, above the limit of N pixels ...")``. (Pillow's
own ``Image.MAX_IMAGE_PIXELS`` check still applies to 8-bit PNG and JPEG above it.)

16-bit PNGs are decoded by the small decoder below (Pillow reduces 16-bit RGB to 8 bits).
Rows filtered with PNG's Average or Paeth filters decode in a Python loop, slowly (seconds
for a few megapixels); the files this package writes use the Up filter and decode fast.
"""
from __future__ import annotations

import io
import os
import struct
import zlib
from functools import lru_cache
from pathlib import Path

import numpy as np

from pica_mi.capture.errors import CaptureError
from pica_mi.io import atomic_path, atomic_write_bytes

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
IMAGE_EXTENSIONS = (".png", ".exr", ".jpg", ".jpeg")
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
#: Default largest number of pixels (W * H) an image may declare to be decoded.
MAX_PIXELS = 8192 * 8192
MAX_PIXELS_ENV = "PICA_MI_MAX_IMAGE_PIXELS"


def max_image_pixels() -> int:
    """The pixel limit of every image decode: ``$PICA_MI_MAX_IMAGE_PIXELS`` when set (a
    positive integer), else :data:`MAX_PIXELS`. Read on each call."""
    env = os.environ.get(MAX_PIXELS_ENV)
    if env is None or env.strip() == "":
        return MAX_PIXELS
    try:
        limit = int(env.strip())
    except ValueError:
        limit = 0
    if limit <= 0:
        raise CaptureError(MAX_PIXELS_ENV, f"must be a positive integer, got {env!r}")
    return limit


def _check_pixels(path: Path, size: tuple[int, int]) -> None:
    """The one pixel-limit guard: refuse a declared ``(W, H)`` above :func:`max_image_pixels`."""
    w, h = (int(s) for s in size)
    limit = max_image_pixels()
    if w * h > limit:
        raise CaptureError(path, f"declares {w} x {h} pixels, above the limit of {limit} "
                                 f"pixels (a decompression bomb? set {MAX_PIXELS_ENV} to "
                                 f"allow larger images)")


# ---------------------------------------------------------------------------- sRGB curve
def srgb_to_linear(x) -> np.ndarray:
    """sRGB-encoded values in [0, 1] (any shape) -> linear, float64 (IEC 61966-2-1 curve)."""
    import colour

    return np.asarray(colour.cctf_decoding(np.asarray(x, dtype=np.float64), function="sRGB"),
                      dtype=np.float64)


def linear_to_srgb(x) -> np.ndarray:
    """Linear values (any shape) -> sRGB-encoded; no clipping (clip before quantising).

    The closed-form IEC 61966-2-1 curve in numpy (float32 in -> float32 out, else float64):
    colour-science's ``cctf_encoding(x, 'sRGB')`` computes the same curve (the tests compare
    them) but is about ten times slower on a full image. Negative values map linearly.
    """
    a = np.asarray(x)
    a = a if a.dtype in (np.float32, np.float64) else a.astype(np.float64)
    low = a * a.dtype.type(12.92)
    high = (a.dtype.type(1.055) * np.power(np.maximum(a, a.dtype.type(0.0031308)),
                                           a.dtype.type(1 / 2.4)) - a.dtype.type(0.055))
    return np.where(a <= 0.0031308, low, high)


@lru_cache(maxsize=2)
def _decode_lut(bits: int) -> np.ndarray:
    maxv = (1 << bits) - 1
    lut = srgb_to_linear(np.arange(maxv + 1, dtype=np.float64) / maxv).astype(np.float32)
    lut.flags.writeable = False
    return lut


# ---------------------------------------------------------------------------- PNG codec
def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise CaptureError(path, "file not found") from None
    except IsADirectoryError:
        raise CaptureError(path, "is a directory, not an image file") from None
    except OSError as exc:
        raise CaptureError(path, f"cannot read ({exc.strerror or exc})") from None


def _png_parse(data: bytes, path: Path) -> tuple[dict, bytes]:
    """Check the chunk structure of a PNG; return (IHDR fields, concatenated IDAT data)."""
    if data[:8] != PNG_SIGNATURE:
        raise CaptureError(path, "not a PNG file (bad signature)" if len(data) >= 8
                           else f"truncated PNG ({len(data)} bytes)")
    pos, n = 8, len(data)
    ihdr: dict | None = None
    idat: list[bytes] = []
    while True:
        if pos + 8 > n:
            raise CaptureError(path, f"truncated PNG (ends at byte {n} before IEND)")
        length, ctype = struct.unpack(">I4s", data[pos:pos + 8])
        end = pos + 12 + length
        if end > n:
            raise CaptureError(path, f"truncated PNG ({ctype.decode('latin-1')} chunk at byte "
                                     f"{pos} needs {end} bytes, file has {n})")
        body = data[pos + 8:pos + 8 + length]
        (crc,) = struct.unpack(">I", data[end - 4:end])
        if zlib.crc32(ctype + body) & 0xFFFFFFFF != crc:
            raise CaptureError(path, f"corrupt PNG (CRC mismatch in {ctype.decode('latin-1')} "
                                     f"chunk at byte {pos})")
        if ctype == b"IHDR":
            if length != 13:
                raise CaptureError(path, "corrupt PNG (bad IHDR length)")
            w, h, bits, color, comp, filt, interlace = struct.unpack(">IIBBBBB", body)
            ihdr = {"width": w, "height": h, "bits": bits, "color": color,
                    "interlace": interlace}
            if color not in _PNG_CHANNELS or comp != 0 or filt != 0 or w == 0 or h == 0:
                raise CaptureError(path, f"unsupported or corrupt PNG header {ihdr}")
        elif ctype == b"IDAT":
            idat.append(body)
        elif ctype == b"IEND":
            break
        pos = end
    if ihdr is None:
        raise CaptureError(path, "corrupt PNG (no IHDR chunk)")
    if not idat:
        raise CaptureError(path, "corrupt PNG (no image data)")
    return ihdr, b"".join(idat)


def _unfilter(raw: bytes, height: int, stride: int, bpp: int, path: Path) -> np.ndarray:
    """Undo PNG scanline filters: (H * (1 + stride),) bytes -> (H, stride) uint8."""
    expected = height * (stride + 1)
    if len(raw) < expected:
        raise CaptureError(path, f"truncated PNG image data ({len(raw)} of {expected} bytes)")
    rows = np.frombuffer(raw, dtype=np.uint8, count=expected).reshape(height, stride + 1)
    ftypes = rows[:, 0]
    out = rows[:, 1:].copy()
    if np.any(ftypes > 4):
        raise CaptureError(path, f"corrupt PNG (filter type {int(ftypes.max())})")
    if np.all(ftypes[1:] == 2) and ftypes[0] in (0, 2):
        return np.cumsum(out, axis=0, dtype=np.uint8)
    zero = np.zeros(stride, dtype=np.uint8)
    for r in range(height):
        f = ftypes[r]
        line = out[r]
        prior = out[r - 1] if r else zero
        if f == 1:
            pix = line.reshape(-1, bpp)
            np.cumsum(pix, axis=0, dtype=np.uint8, out=pix)
        elif f == 2:
            line += prior
        elif f in (3, 4):
            cur = line.tolist()
            up = prior.tolist()
            for i in range(stride):
                a = cur[i - bpp] if i >= bpp else 0
                b = up[i]
                if f == 3:
                    cur[i] = (cur[i] + ((a + b) >> 1)) & 0xFF
                else:
                    c = up[i - bpp] if i >= bpp else 0
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                    cur[i] = (cur[i] + pred) & 0xFF
            line[:] = cur
    return out


def _decode_png16(ihdr: dict, idat: bytes, path: Path) -> np.ndarray:
    if ihdr["interlace"]:
        raise CaptureError(path, "interlaced 16-bit PNG is not supported")
    w, h, ch = ihdr["width"], ihdr["height"], _PNG_CHANNELS[ihdr["color"]]
    stride = w * ch * 2
    try:  # never inflate more than the declared image needs
        raw = zlib.decompressobj().decompress(idat, h * (stride + 1))
    except zlib.error as exc:
        raise CaptureError(path, f"corrupt PNG image data ({exc})") from None
    data = _unfilter(raw, h, stride, ch * 2, path)
    return data.view(">u2").reshape(h, w, ch).astype(np.uint16)


def _encode_png(arr: np.ndarray) -> bytes:
    """(H, W) or (H, W, C) uint8 / uint16 -> PNG bytes, every row with the Up filter."""
    if arr.ndim == 2:
        arr = arr[:, :, None]
    h, w, ch = arr.shape
    color = {1: 0, 2: 4, 3: 2, 4: 6}[ch]
    bits = 16 if arr.dtype == np.uint16 else 8
    data = np.ascontiguousarray(arr.astype(">u2") if bits == 16 else arr).view(np.uint8)
    data = data.reshape(h, w * ch * (bits // 8))
    filtered = np.empty((h, data.shape[1] + 1), dtype=np.uint8)
    filtered[:, 0] = 2
    filtered[0, 1:] = data[0]
    np.subtract(data[1:], data[:-1], out=filtered[1:, 1:])

    def chunk(ctype: bytes, body: bytes) -> bytes:
        return (struct.pack(">I", len(body)) + ctype + body
                + struct.pack(">I", zlib.crc32(ctype + body) & 0xFFFFFFFF))

    return b"".join([
        PNG_SIGNATURE,
        chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, color, 0, 0, 0)),
        chunk(b"IDAT", zlib.compress(filtered.tobytes(), 6)),
        chunk(b"IEND", b""),
    ])


def _open_png(path: Path, want: str):
    """Header of a PNG: ``((W, H), decode)``, ``decode()`` giving the stored integer samples
    (H, W, C) and the bit depth (8 or 16). The chunk structure and CRCs are checked here."""
    data = _read_bytes(path)
    ihdr, idat = _png_parse(data, path)
    if ihdr["bits"] == 16:
        return (ihdr["width"], ihdr["height"]), lambda: (_decode_png16(ihdr, idat, path), 16)
    return (ihdr["width"], ihdr["height"]), lambda: (_decode_pil(data, path, "PNG"), 8)


def _decode_pil(data: bytes, path: Path, what: str) -> np.ndarray:
    """Pillow decode of 8-bit PNG / JPEG bytes to (H, W, C) uint8."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            if im.mode == "P":
                im = im.convert("RGBA" if "transparency" in im.info else "RGB")
            elif im.mode == "1":
                im = im.convert("L")
            elif im.mode not in ("L", "LA", "RGB", "RGBA"):
                im = im.convert("RGBA" if "A" in im.getbands() else "RGB")
            arr = np.asarray(im)
    except Exception as exc:  # Pillow raises OSError, SyntaxError, ValueError, zlib.error
        raise CaptureError(path, f"cannot decode {what} ({exc})") from None
    if arr.ndim == 2:
        arr = arr[:, :, None]
    return arr.astype(np.uint8, copy=False)


def _open_pil(path: Path, want: str):
    """Header of a JPEG (any Pillow format): ``((W, H), decode)`` as :func:`_open_png`."""
    from PIL import Image

    data = _read_bytes(path)
    try:
        with Image.open(io.BytesIO(data)) as im:  # lazy: reads the header only
            size = im.size
    except Exception as exc:
        raise CaptureError(path, f"cannot decode image ({exc})") from None
    return size, lambda: (_decode_pil(data, path, "image"), 8)


# ---------------------------------------------------------------------------- EXR
def _read_exr(path: Path) -> dict[str, np.ndarray]:
    import OpenEXR

    if not path.is_file():
        raise CaptureError(path, "file not found" if not path.exists() else "not a file")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            return {name: np.asarray(ch.pixels) for name, ch in f.channels().items()}
    except Exception as exc:  # OpenEXR raises RuntimeError for truncated / corrupt files
        raise CaptureError(path, f"cannot read EXR ({exc})") from None


def _exr_size(path: Path) -> tuple[int, int]:
    import OpenEXR

    if not path.is_file():
        raise CaptureError(path, "file not found" if not path.exists() else "not a file")
    try:
        with OpenEXR.File(str(path), header_only=True) as f:
            (x0, y0), (x1, y1) = f.header()["dataWindow"]
    except Exception as exc:
        raise CaptureError(path, f"cannot read EXR header ({exc})") from None
    return int(x1 - x0 + 1), int(y1 - y0 + 1)


def _open_exr(path: Path, want: str):
    """Header of an EXR: ``((W, H), decode)``, ``decode()`` giving float32 (H, W, C)."""
    return _exr_size(path), lambda: _exr_channels(path, _read_exr(path), want)


def _decode(path: Path, expect_size, want: str):
    """Every image decode: the size the header declares is checked against the pixel limit
    (:func:`_check_pixels`) and ``expect_size`` before anything is decompressed. Returns
    float32 (H, W, C) for EXR, else ``(integer samples (H, W, C), bits)``."""
    ext = _ext(path)
    opener = _open_png if ext == ".png" else _open_exr if ext == ".exr" else _open_pil
    size, decode = opener(path, want)
    _check_pixels(path, size)
    _check_size(path, size, expect_size)
    return decode()


def _exr_channels(path: Path, channels: dict[str, np.ndarray], want: str) -> np.ndarray:
    names = set(channels)
    if want == "mask":
        order = next(([n] for n in ("Y", "A", "R") if n in names), None)
    elif {"R", "G", "B"} <= names:
        order = ["R", "G", "B"] + (["A"] if "A" in names else [])
    elif "Y" in names:
        order = ["Y", "Y", "Y"] + (["A"] if "A" in names else [])
    else:
        order = None
    if order is None:
        raise CaptureError(path, f"EXR has no usable channels (has {sorted(names)})")
    arr = np.stack([channels[n].astype(np.float32) for n in order], axis=-1)
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise CaptureError(path, f"{bad} non-finite (NaN/inf) values")
    return arr


def _write_exr(path: Path, channels: dict[str, np.ndarray], bit_depth: int) -> None:
    import OpenEXR

    dtype = np.float32 if bit_depth == 32 else np.float16
    out = {}
    for name, arr in channels.items():
        with np.errstate(over="ignore"):
            a = np.ascontiguousarray(arr.astype(dtype))
        if not np.all(np.isfinite(a)):
            raise CaptureError(path, "values exceed the half-float range (use bit_depth=32)")
        out[name] = a
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, out) as f:
            f.write(str(tmp))


# ---------------------------------------------------------------------------- public API
def _check_size(path: Path, size: tuple[int, int], expect_size) -> None:
    if expect_size is not None and tuple(int(s) for s in expect_size) != tuple(size):
        ew, eh = (int(s) for s in expect_size)
        raise CaptureError(path, f"image is {size[0]}x{size[1]}, expected {ew}x{eh} (WxH)")


def _ext(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in IMAGE_EXTENSIONS:
        raise CaptureError(path, f"unsupported image extension {path.suffix!r} "
                                 f"(use one of {', '.join(IMAGE_EXTENSIONS)})")
    return ext


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """``(width, height)`` of an image from its header only (PNG, EXR, JPEG)."""
    path = Path(path)
    ext = _ext(path)
    if ext == ".png":
        try:
            with open(path, "rb") as f:
                head = f.read(33)
        except FileNotFoundError:
            raise CaptureError(path, "file not found") from None
        except OSError as exc:
            raise CaptureError(path, f"cannot read ({exc.strerror or exc})") from None
        if len(head) < 24 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
            raise CaptureError(path, "not a PNG file or truncated header")
        return struct.unpack(">II", head[16:24])
    if ext == ".exr":
        return _exr_size(path)
    from PIL import Image

    try:
        with Image.open(path) as im:
            return im.size
    except FileNotFoundError:
        raise CaptureError(path, "file not found") from None
    except Exception as exc:
        raise CaptureError(path, f"cannot read image header ({exc})") from None


def read_image(path: str | os.PathLike, expect_size: tuple[int, int] | None = None
               ) -> np.ndarray:
    """Read an image as LINEAR float32 ``(H, W, 3)`` RGB or ``(H, W, 4)`` RGBA.

    PNG / JPEG colour channels are sRGB-decoded, alpha is linear; EXR is read as stored.
    ``expect_size=(W, H)`` raises CaptureError on any other size, and so does an image
    declaring more than :func:`max_image_pixels` pixels (checked from the header).
    """
    path = Path(path)
    if _ext(path) == ".exr":
        return _decode(path, expect_size, "image")
    raw, bits = _decode(path, expect_size, "image")
    lut = _decode_lut(bits)
    ch = raw.shape[2]
    colour_ch = 1 if ch <= 2 else 3
    rgb = lut[raw[:, :, :colour_ch]]
    if colour_ch == 1:
        rgb = np.repeat(rgb, 3, axis=2)
    if ch in (2, 4):
        alpha = raw[:, :, -1:].astype(np.float32) / np.float32((1 << bits) - 1)
        rgb = np.concatenate([rgb, alpha], axis=2)
    return np.ascontiguousarray(rgb, dtype=np.float32)


def read_mask(path: str | os.PathLike, expect_size: tuple[int, int] | None = None
              ) -> np.ndarray:
    """Read a mask as float32 ``(H, W)`` in [0, 1] (first channel; no colour transform).
    EXR masks use channel Y, else A, else R, and are clipped to [0, 1]."""
    path = Path(path)
    if _ext(path) == ".exr":
        return np.clip(_decode(path, expect_size, "mask")[:, :, 0], 0.0, 1.0)
    raw, bits = _decode(path, expect_size, "mask")
    return raw[:, :, 0].astype(np.float32) / np.float32((1 << bits) - 1)


def _as_image_array(path: Path, arr, what: str) -> np.ndarray:
    a = np.asarray(arr)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4) or a.shape[0] == 0 or a.shape[1] == 0:
        raise CaptureError(path, f"{what} must have shape (H, W), (H, W, 3) or (H, W, 4), "
                                 f"got {np.shape(arr)}")
    a = a.astype(np.float64 if a.dtype == np.float64 else np.float32, copy=False)
    if not np.all(np.isfinite(a)):
        raise CaptureError(path, f"{what} has non-finite (NaN/inf) values")
    return a


def write_image(path: str | os.PathLike, linear_rgb: np.ndarray, bit_depth: int = 8) -> Path:
    """Write LINEAR ``(H, W, 3)`` RGB / ``(H, W, 4)`` RGBA (or ``(H, W)`` grey), atomically.

    ``.png``: clipped to [0, 1], sRGB-encoded (alpha linear), 8 or 16 bit. ``.exr``: linear
    half float (``bit_depth=32``: float32). Returns the path.
    """
    path = Path(path)
    ext = _ext(path)
    a = _as_image_array(path, linear_rgb, "image")
    if ext == ".exr":
        names = {1: ["Y"], 2: ["Y", "A"], 3: ["R", "G", "B"], 4: ["R", "G", "B", "A"]}
        _write_exr(path, {n: a[:, :, i] for i, n in enumerate(names[a.shape[2]])}, bit_depth)
        return path
    if ext != ".png":
        raise CaptureError(path, "only .png and .exr can be written")
    if bit_depth not in (8, 16):
        raise CaptureError(path, f"PNG bit_depth must be 8 or 16, got {bit_depth}")
    enc = np.clip(a, 0.0, 1.0)
    colour_ch = 1 if enc.shape[2] <= 2 else 3
    enc[:, :, :colour_ch] = linear_to_srgb(enc[:, :, :colour_ch])
    return _write_png_quantised(path, enc, bit_depth)


def _write_png_quantised(path: Path, values01: np.ndarray, bit_depth: int) -> Path:
    maxv = (1 << bit_depth) - 1
    q = np.rint(np.clip(values01, 0.0, 1.0) * maxv)
    q = q.astype(np.uint16 if bit_depth == 16 else np.uint8)
    if q.ndim == 3 and q.shape[2] == 1:
        q = q[:, :, 0]
    if bit_depth == 16:
        data = _encode_png(q)
    else:
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(q).save(buf, format="PNG", compress_level=3)
        data = buf.getvalue()
    return atomic_write_bytes(path, data)


def write_mask(path: str | os.PathLike, mask: np.ndarray, bit_depth: int = 8) -> Path:
    """Write a ``(H, W)`` mask in [0, 1] (clipped) atomically: single-channel PNG (8 / 16 bit)
    or EXR channel Y (half; ``bit_depth=32``: float32). Returns the path."""
    path = Path(path)
    ext = _ext(path)
    m = np.asarray(mask)
    if m.ndim == 3 and m.shape[2] == 1:
        m = m[:, :, 0]
    if m.ndim != 2:
        raise CaptureError(path, f"mask must have shape (H, W), got {np.shape(mask)}")
    m = _as_image_array(path, m, "mask")[:, :, 0]
    m = np.clip(m, 0.0, 1.0)
    if ext == ".exr":
        _write_exr(path, {"Y": m}, bit_depth)
        return path
    if ext != ".png":
        raise CaptureError(path, "only .png and .exr can be written")
    if bit_depth not in (8, 16):
        raise CaptureError(path, f"PNG bit_depth must be 8 or 16, got {bit_depth}")
    return _write_png_quantised(path, m, bit_depth)


def srgb_torch(linear):
    """The sRGB encoding of a torch tensor of LINEAR values in [0, 1] (clamped, as an 8-bit
    image is), differentiable: what the losses on the metrics' scale take."""
    import torch

    x = linear.clamp(0.0, 1.0)
    return torch.where(x <= 0.0031308, 12.92 * x,
                       1.055 * x.clamp_min(0.0031308) ** (1.0 / 2.4) - 0.055)
