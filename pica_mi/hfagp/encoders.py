"""HFA-GP's drivers: encoders from a frame's RGB image, its expression coefficients (3DMM) or
its speech to the K coefficients ``alpha`` of the personalized basis.

The supplemental's layer counts are kept; the public code's FC stacks have no activation
between their layers (each stack is one linear map), these have LeakyReLU(0.2) between
every two layers. The last layer of every encoder starts at zero weight, so a fit starts
from ``alpha = 0``, the basis offset ``delta`` (the person's mean latent when the basis is
initialised from inversions).

* :class:`RGBEncoder` ``(N, 3, S, S)`` sRGB in [-1, 1] -> ``(N, K)``: a 3x3 stem, six
  residual blocks, each halving the resolution until it is 4 x 4 (S = 256 halves six times),
  four FC layers, an FC to K.
* :class:`ExpressionEncoder` ``(N, E)`` blendshape weights -> ``(N, K)``: six FC layers.
* :class:`AudioEncoder` ``(N, W, T, M)`` log-mel windows of the W frames around each frame
  -> ``(N, K)``, after AD-NeRF: per frame four strided 1-D convolutions over the T mel
  frames (channels: the M mel bands) and an FC give a code; an attention filter of five 1-D
  convolutions over the W codes and a softmax weighs them; an FC maps the weighted code to
  K. Inputs are dB, scaled as ``(dB + 50) / 50``.
"""
from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["RGBEncoder", "ExpressionEncoder", "AudioEncoder", "DRIVERS", "make_encoder"]

DRIVERS = ("rgb", "3dmm", "audio")


def _act():
    return nn.LeakyReLU(0.2)


def _zero_last(layer: nn.Linear) -> nn.Linear:
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for k in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2:
            layers.append(_act())
    _zero_last(layers[-1])
    return nn.Sequential(*layers)


class ResBlock(nn.Module):
    """Two 3x3 convolutions with a 1x1 (strided) shortcut, summed and scaled by 1/sqrt(2)."""

    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1), _act(),
                                  nn.Conv2d(c_out, c_out, 3, 1, 1), _act())
        self.skip = nn.Conv2d(c_in, c_out, 1, stride) if (stride != 1 or c_in != c_out) \
            else nn.Identity()

    def forward(self, x):
        return (self.body(x) + self.skip(x)) / math.sqrt(2.0)


class RGBEncoder(nn.Module):
    """Args: ``k`` outputs; ``size`` S the input's side, a power of two in [4, 256];
    ``width`` the stem's channels (doubling per block up to ``max_width``); ``hidden`` the FC
    layers' width."""

    def __init__(self, k: int, size: int = 128, width: int = 16, max_width: int = 128,
                 hidden: int = 256, n_blocks: int = 6, n_fc: int = 4):
        super().__init__()
        if size < 4 or size > 4 * 2 ** n_blocks or size & (size - 1):
            raise ValueError(f"RGB encoder: the input size must be a power of two in "
                             f"[4, {4 * 2 ** n_blocks}], got {size}")
        self.size = size
        blocks, res, c = [], size, width
        for _ in range(n_blocks):
            stride = 2 if res > 4 else 1
            c_out = min(c * 2, max_width)
            blocks.append(ResBlock(c, c_out, stride))
            res, c = res // stride, c_out
        self.stem = nn.Sequential(nn.Conv2d(3, width, 3, 1, 1), _act())
        self.blocks = nn.Sequential(*blocks)
        self.fc = _mlp([c * 16] + [hidden] * n_fc + [k])

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if image.ndim != 4 or image.shape[1:] != (3, self.size, self.size):
            raise ValueError(f"RGB encoder: images must be (N, 3, {self.size}, {self.size}), "
                             f"got {tuple(image.shape)}")
        return self.fc(self.blocks(self.stem(image)).flatten(1))


class ExpressionEncoder(nn.Module):
    """Args: ``n_coefficients`` E, ``k`` outputs, ``hidden`` width, ``n_layers`` (six)."""

    def __init__(self, n_coefficients: int, k: int, hidden: int = 256, n_layers: int = 6):
        super().__init__()
        self.n_coefficients = n_coefficients
        self.net = _mlp([n_coefficients] + [hidden] * (n_layers - 1) + [k])

    def forward(self, coefficients: torch.Tensor) -> torch.Tensor:
        if coefficients.ndim != 2 or coefficients.shape[1] != self.n_coefficients:
            raise ValueError(f"3DMM encoder: coefficients must be (N, {self.n_coefficients}), "
                             f"got {tuple(coefficients.shape)}")
        return self.net(coefficients)


class AudioEncoder(nn.Module):
    """Args: ``k`` outputs; ``n_mels`` M and ``context`` T of the per-frame windows;
    ``window`` W frames the attention filter weighs; ``code`` the per-frame code's width."""

    def __init__(self, k: int, n_mels: int = 80, context: int = 32, window: int = 8,
                 code: int = 64):
        super().__init__()
        self.n_mels, self.context, self.window = n_mels, context, window
        chans = [n_mels, 64, 64, 64, 64]
        convs: list[nn.Module] = []
        t = context
        for a, b in zip(chans[:-1], chans[1:]):
            convs += [nn.Conv1d(a, b, 3, 2, 1), _act()]
            t = (t + 1) // 2
        self.frame_net = nn.Sequential(*convs, nn.Flatten(1), nn.Linear(chans[-1] * t, code),
                                       _act())
        att = [code, 16, 8, 4, 2, 1]
        layers: list[nn.Module] = []
        for a, b in zip(att[:-1], att[1:]):
            layers += [nn.Conv1d(a, b, 3, 1, 1), _act()]
        self.attention = nn.Sequential(*layers)
        self.attention_fc = nn.Linear(window, window)
        self.out = _zero_last(nn.Linear(code, k))

    def forward(self, mel: torch.Tensor) -> torch.Tensor:
        shape = (self.window, self.context, self.n_mels)
        if mel.ndim != 4 or tuple(mel.shape[1:]) != shape:
            raise ValueError(f"audio encoder: windows must be (N, {', '.join(map(str, shape))}),"
                             f" got {tuple(mel.shape)}")
        n = len(mel)
        x = (mel.reshape(n * self.window, self.context, self.n_mels) + 50.0) / 50.0
        codes = self.frame_net(x.transpose(1, 2)).reshape(n, self.window, -1)   # (N, W, C)
        score = self.attention(codes.transpose(1, 2)).squeeze(1)                 # (N, W)
        weights = torch.softmax(self.attention_fc(score), dim=1)
        return self.out((weights[:, :, None] * codes).sum(1))


def make_encoder(driver: str, k: int, cfg, n_coefficients: int = 0) -> nn.Module:
    """The encoder of ``driver`` (one of :data:`DRIVERS`) for a :class:`MonocularConfig`."""
    if driver == "rgb":
        return RGBEncoder(k, size=cfg.encoder_size, width=cfg.encoder_width)
    if driver == "3dmm":
        if n_coefficients < 1:
            raise ValueError("3DMM driver: the video's frames carry no expression "
                             "coefficients (manifest.json frames.<segment>.<frame>.expression)")
        return ExpressionEncoder(n_coefficients, k)
    if driver == "audio":
        return AudioEncoder(k, window=cfg.audio_window)
    raise ValueError(f"unknown driver {driver!r}; choose one of {', '.join(DRIVERS)}")
