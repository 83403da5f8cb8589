"""Reading a video's frames and audio through the ffmpeg that imageio-ffmpeg ships.

:func:`probe` checks a file before anything is written: it must exist, be non-empty, be a
container ffmpeg reads, have a video stream and at least one frame. Each failure is a
ValueError (or FileNotFoundError) whose message starts with the path.
"""
from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

__all__ = ["VideoInfo", "probe", "frames", "read_audio"]


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    width: int
    height: int
    fps: float
    num_frames: int
    has_audio: bool
    codec: str


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    for prefix in ("Could not load meta information:",):
        if text.startswith(prefix):
            text = text[len(prefix):].strip()
    line = text.splitlines()[0] if text else type(exc).__name__
    return line[:200]


def probe(path: str | Path) -> VideoInfo:
    import imageio_ffmpeg

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not a video file")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: empty file (0 bytes), not a video")
    try:
        gen = imageio_ffmpeg.read_frames(str(path))
        meta = next(gen)
        gen.close()
    except (OSError, RuntimeError, StopIteration) as exc:
        raise ValueError(f"{path}: not a video ffmpeg can read ({_first_line(exc)})") from None
    size = meta.get("size")
    if not size or not meta.get("codec"):
        raise ValueError(f"{path}: has no video stream")
    fps = float(meta.get("fps") or 0)
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"{path}: the video stream has no frame rate")
    try:
        n, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    except (OSError, RuntimeError, ValueError) as exc:
        raise ValueError(f"{path}: cannot count the video's frames ({_first_line(exc)})"
                         ) from None
    if n <= 0:
        raise ValueError(f"{path}: zero-length video (no frames)")
    audio = meta.get("audio_codec")
    return VideoInfo(path, int(size[0]), int(size[1]), fps, int(n),
                     bool(audio) and audio != "none", str(meta["codec"]))


def frames(info: VideoInfo) -> Iterator[np.ndarray]:
    """(H, W, 3) uint8 RGB frames in order."""
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(info.path), pix_fmt="rgb24")
    meta = next(gen)
    w, h = meta["size"]
    try:
        for buf in gen:
            yield np.frombuffer(buf, np.uint8).reshape(h, w, 3)
    finally:
        gen.close()


def read_audio(info: VideoInfo, sample_rate: int, num_samples: int) -> np.ndarray:
    """The first audio stream as mono float32 at ``sample_rate``, cut or zero-padded to
    ``num_samples`` (the video's ``num_frames / fps`` seconds)."""
    import imageio_ffmpeg

    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-nostdin", "-v", "error", "-i", str(info.path),
           "-vn", "-map", "0:a:0", "-ac", "1", "-ar", str(int(sample_rate)), "-f", "s16le",
           "-acodec", "pcm_s16le", "-"]
    proc = subprocess.run(cmd, capture_output=True, check=False)
    if proc.returncode != 0:
        msg = proc.stderr.decode("utf-8", "replace").strip().splitlines()
        raise ValueError(f"{info.path}: cannot read its audio ({msg[-1] if msg else 'ffmpeg failed'})")
    pcm = np.frombuffer(proc.stdout, "<i2").astype(np.float32) / 32768.0
    out = np.zeros(num_samples, np.float32)
    out[:min(num_samples, len(pcm))] = pcm[:num_samples]
    return out
