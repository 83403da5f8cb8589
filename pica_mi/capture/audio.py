"""Audio of a capture (``audio/<segment>.wav``, as Multiface stores it) and the per-frame
log-mel features an audio driver reads.

WAV files are 16-bit PCM mono (other channel counts are averaged), read and written with
the standard library's :mod:`wave`; writes are atomic.

**Log-mel features** (:func:`log_mel`): the short-time Fourier transform by
:func:`torch.stft` (Hann window of :data:`WIN_LENGTH` = 400 samples = 25 ms, hop
:data:`HOP_LENGTH` = 160 samples = 10 ms, :data:`N_FFT` = 512, frames centred: frame ``j``
is centred on ``j * 10 ms``, the signal zero-padded at both ends), the power spectrum
through a bank of :data:`N_MELS` = 80 triangular mel filters from 0 Hz to half the sample
rate (Slaney's mel scale, linear below 1 kHz and logarithmic above, each filter normalised
to unit area: the same filters as librosa's ``filters.mel`` default), then
``10 log10(max(mel, 1e-10))`` dB. The signal is at 16 kHz (:data:`SAMPLE_RATE`; other
rates are resampled).

**Per-frame windows** (:func:`frame_features`): video frame ``i`` at ``fps`` shows time
``t_i = i / fps``; its window is the :data:`CONTEXT` = 32 mel frames (320 ms, the span of
AD-NeRF's 16 speech-feature windows) centred on ``t_i``, mel frames ``j`` with
``round(t_i * 100) - 16 <= j < round(t_i * 100) + 16``; frames before the start or after
the end of the audio are silence (-100 dB). Result: ``(num_frames, CONTEXT, N_MELS)``
float32.

Why torch and not a dedicated audio library: torchaudio has no release for the pinned
torch (its releases pin one torch version each and it is in maintenance), and librosa
brings numba and llvmlite (a second LLVM next to Dr.Jit's), scikit-learn and a downloader
(pooch) for a few lines of signal processing; :func:`torch.stft` is PyTorch's own,
well-kept transform and the mel bank is a dozen lines (checked against librosa's to
float precision when written).
"""
from __future__ import annotations

import os
import wave
from pathlib import Path

import numpy as np

from pica_mi.capture.errors import CaptureError
from pica_mi.io import atomic_path

__all__ = ["SAMPLE_RATE", "N_FFT", "WIN_LENGTH", "HOP_LENGTH", "N_MELS", "CONTEXT",
           "read_wav", "write_wav", "mel_filterbank", "log_mel", "frame_features",
           "feature_description", "clip_audio"]

SAMPLE_RATE = 16000
N_FFT = 512
WIN_LENGTH = 400
HOP_LENGTH = 160
N_MELS = 80
CONTEXT = 32
SILENCE_DB = -100.0


def write_wav(path: str | os.PathLike, samples: np.ndarray, sample_rate: int) -> Path:
    """Write mono float samples in [-1, 1] as 16-bit PCM WAV, atomically."""
    path = Path(path)
    pcm = np.round(np.clip(np.asarray(samples, np.float64), -1, 1) * 32767).astype("<i2")
    with atomic_path(path) as tmp:
        with wave.open(str(tmp), "wb") as w:
            w.setnchannels(1)
            w.setsampwidth(2)
            w.setframerate(int(sample_rate))
            w.writeframes(pcm.tobytes())
    return path


def read_wav(path: str | os.PathLike) -> tuple[np.ndarray, int]:
    """(float32 mono samples in [-1, 1], sample rate) of a 16-bit PCM WAV file; CaptureError
    naming the file when it is missing or not such a WAV."""
    path = Path(path)
    try:
        with wave.open(str(path), "rb") as w:
            channels, width, rate = w.getnchannels(), w.getsampwidth(), w.getframerate()
            data = w.readframes(w.getnframes())
    except FileNotFoundError:
        raise CaptureError(path, "file not found") from None
    except (OSError, EOFError, wave.Error) as exc:
        raise CaptureError(path, f"not a readable WAV file ({exc})") from None
    if width != 2:
        raise CaptureError(path, f"WAV with {8 * width}-bit samples; 16-bit PCM expected")
    x = np.frombuffer(data, "<i2").astype(np.float32) / 32768.0
    if channels > 1:
        x = x[: len(x) // channels * channels].reshape(-1, channels).mean(1)
    return x, int(rate)


def _hz_to_mel(f):
    f = np.asarray(f, np.float64)
    lin = f / (200.0 / 3)
    logstep = np.log(6.4) / 27.0
    return np.where(f >= 1000.0, 15.0 + np.log(np.maximum(f, 1e-10) / 1000.0) / logstep, lin)


def _mel_to_hz(m):
    m = np.asarray(m, np.float64)
    logstep = np.log(6.4) / 27.0
    return np.where(m >= 15.0, 1000.0 * np.exp(logstep * (m - 15.0)), m * (200.0 / 3))


def mel_filterbank(sample_rate: int = SAMPLE_RATE, n_fft: int = N_FFT, n_mels: int = N_MELS,
                   fmin: float = 0.0, fmax: float | None = None) -> np.ndarray:
    """(n_mels, n_fft // 2 + 1) triangular filters on Slaney's mel scale, area-normalised."""
    fmax = sample_rate / 2 if fmax is None else fmax
    freqs = np.linspace(0, sample_rate / 2, n_fft // 2 + 1)
    edges = _mel_to_hz(np.linspace(_hz_to_mel(fmin), _hz_to_mel(fmax), n_mels + 2))
    diff = np.diff(edges)
    ramps = edges[:, None] - freqs[None, :]
    lower = -ramps[:-2] / diff[:-1, None]
    upper = ramps[2:] / diff[1:, None]
    weights = np.maximum(0.0, np.minimum(lower, upper))
    weights *= (2.0 / (edges[2:] - edges[:-2]))[:, None]
    return weights.astype(np.float32)


def _resample(samples: np.ndarray, rate: int) -> np.ndarray:
    if rate == SAMPLE_RATE:
        return np.asarray(samples, np.float32)
    from scipy.signal import resample_poly

    g = np.gcd(SAMPLE_RATE, int(rate))
    return resample_poly(samples, SAMPLE_RATE // g, int(rate) // g).astype(np.float32)


def log_mel(samples: np.ndarray, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """(num_mel_frames, N_MELS) float32 log-mel spectrogram in dB, one row per 10 ms
    (module docstring)."""
    import torch

    x = torch.from_numpy(np.ascontiguousarray(_resample(samples, sample_rate), np.float32))
    if x.numel() == 0:
        return np.zeros((0, N_MELS), np.float32)
    spec = torch.stft(x, n_fft=N_FFT, hop_length=HOP_LENGTH, win_length=WIN_LENGTH,
                      window=torch.hann_window(WIN_LENGTH), center=True, pad_mode="constant",
                      return_complex=True)
    power = spec.real ** 2 + spec.imag ** 2  # (freq, frames)
    mel = torch.from_numpy(mel_filterbank()) @ power
    db = 10.0 * torch.log10(torch.clamp(mel, min=1e-10))
    return db.T.contiguous().numpy().astype(np.float32)


def frame_features(samples: np.ndarray, sample_rate: int, num_frames: int,
                   fps: float = 25.0, context: int = CONTEXT) -> np.ndarray:
    """(num_frames, context, N_MELS) log-mel windows, one per video frame, centred on the
    frame's time (module docstring)."""
    mel = log_mel(samples, sample_rate)
    per_second = SAMPLE_RATE / HOP_LENGTH
    centres = np.round(np.arange(num_frames) / fps * per_second).astype(np.int64)
    idx = centres[:, None] + np.arange(context)[None, :] - context // 2
    padded = np.concatenate([mel, np.full((1, N_MELS), SILENCE_DB, np.float32)])
    idx = np.where((idx >= 0) & (idx < len(mel)), idx, len(mel))
    return padded[idx]


def feature_description(fps: float = 25.0) -> dict:
    """The log-mel parameters, as a capture's manifest records them."""
    return {"library": "torch.stft", "sample_rate": SAMPLE_RATE, "n_fft": N_FFT,
            "win_length": WIN_LENGTH, "hop_length": HOP_LENGTH, "window": "hann",
            "n_mels": N_MELS, "fmin": 0.0, "fmax": SAMPLE_RATE / 2, "mel_scale": "slaney",
            "mel_norm": "slaney", "log": "10*log10(max(mel, 1e-10))", "context": CONTEXT,
            "frame_centre": "mel frame round(i / fps * 100) for video frame i", "fps": fps}


def clip_audio(root: str | os.PathLike, segment: str) -> tuple[np.ndarray, int]:
    """The audio of a capture's clip (``manifest.json``'s ``clips.<segment>.audio``, else
    ``audio/<segment>.wav``) for audio-driven training. A clip tracked from a video without
    sound has ``audio: null``: CaptureError saying so, in one line."""
    import json

    root = Path(root)
    rel = f"audio/{segment}.wav"
    try:
        clips = json.loads((root / "manifest.json").read_text(encoding="utf-8")).get("clips")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        clips = None
    if isinstance(clips, dict) and isinstance(clips.get(segment), dict) \
            and "audio" in clips[segment]:
        rel = clips[segment]["audio"]
        if rel is None:
            raise CaptureError(root, f"clip {segment!r} has no audio (its video had no sound "
                                     "track); audio-driven training needs a clip with audio")
    path = root / rel
    if not path.is_file():
        raise CaptureError(path, f"clip {segment!r} has no audio file; audio-driven training "
                                 "needs one")
    return read_wav(path)
