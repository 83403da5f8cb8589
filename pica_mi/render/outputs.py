"""Writing rendered views: PNG (sRGB), EXR (linear), animated GIF and MP4."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pica_mi.capture.images import linear_to_srgb, write_image
from pica_mi.io import atomic_path


def to_uint8(linear_rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) linear -> (H, W, 3) uint8 sRGB."""
    return np.round(np.clip(linear_to_srgb(np.clip(linear_rgb, 0, 1)), 0, 1) * 255).astype(np.uint8)


def write_views(out: Path, names, images, formats) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, img in zip(names, images):
        for fmt in formats:
            written.append(write_image(out / f"{name}.{fmt}", img))
    return written


def write_animation(path: Path, images, fps: float = 12.0) -> Path:
    """Animated GIF or MP4 (by extension) of (H, W, 3) linear frames, written atomically."""
    import imageio.v3 as iio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = np.stack([to_uint8(im) for im in images])
    with atomic_path(path) as tmp:
        if path.suffix == ".gif":
            iio.imwrite(tmp, frames, extension=".gif", duration=1000.0 / fps, loop=0)
        elif path.suffix == ".mp4":
            h, w = frames.shape[1:3]
            pad = ((0, 0), (0, (-h) % 16), (0, (-w) % 16), (0, 0))
            iio.imwrite(tmp, np.pad(frames, pad, mode="edge"), extension=".mp4",
                        plugin="FFMPEG", fps=fps, codec="libx264")
        else:
            raise ValueError(f"{path}: animations are .gif or .mp4")
    return path


def write_video(path, frames, fps: float, audio=None) -> Path:
    """An MP4 (H.264, and AAC from the WAV file ``audio`` when given, cut to the shorter of
    the two) of ``frames``, an iterable of (H, W, 3) uint8 sRGB images of one size, by the
    ffmpeg that imageio-ffmpeg ships; written atomically."""
    import imageio_ffmpeg

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = iter(frames)
    first = np.ascontiguousarray(next(frames))
    h, w = first.shape[:2]
    extra = {"audio_path": str(audio), "audio_codec": "aac",
             "output_params": ["-shortest"]} if audio is not None else {}
    with atomic_path(path) as tmp:
        gen = imageio_ffmpeg.write_frames(
            str(tmp), (w, h), fps=fps, codec="libx264", quality=7, macro_block_size=1,
            pix_fmt_out="yuv420p" if w % 2 == 0 and h % 2 == 0 else "yuv444p",
            ffmpeg_log_level="error", **extra)
        gen.send(None)
        gen.send(first)
        for frame in frames:
            gen.send(np.ascontiguousarray(frame))
        gen.close()
    return path


def parse_formats(text: str) -> list[str]:
    """``png,gif`` -> ['png', 'gif']; ValueError on an unknown format."""
    formats = [f.strip() for f in text.split(",") if f.strip()]
    bad = [f for f in formats if f not in ("png", "exr", "gif", "mp4")]
    if bad:
        raise ValueError(f"unknown output format(s) {bad}; choose from png, exr, gif, mp4")
    return formats


def write_outputs(out, names, images, formats, animation_name, fps) -> list:
    """One file per view and format (png, exr) and one animation per format (gif, mp4)."""
    written = write_views(out, names, images, [f for f in formats if f in ("png", "exr")])
    for fmt in ("gif", "mp4"):
        if fmt in formats:
            written.append(write_animation(out / f"{animation_name}.{fmt}", images, fps=fps))
    return written
