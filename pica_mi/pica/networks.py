"""PiCA's encoder and per-object decoder (supplemental B.1), in PyTorch.

Encoder: tex-head (2 x conv k4 s2 + LeakyReLU 0.2) on the view-averaged unwrapped texture,
geom-head (conv k1 + LeakyReLU) on the tracked mesh's position map, concatenation,
tex-geom-encoder (n x conv k4 s2 + LeakyReLU), then two 1x1 convs for the mean and the log
variance of the 8 x 8 x 4 latent.

Decoder building block (main paper, Fig. 3b; as we read it): a transposed conv k4 s2 that
doubles the resolution, followed by a per-channel, per-location ("untied") bias, LeakyReLU
0.2, a conv k3, and LeakyReLU except after the last block. The geometry decoder maps the
latent to the w x w x 3 position map; the expression decoder maps the latent concatenated
with the view direction (8 x 8 x 7) to the w x w x 4 local expression-code map.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

LEAK = 0.2


class UntiedBias(nn.Module):
    """A learned bias per channel and per location: (C, H, W)."""

    def __init__(self, channels: int, size: int):
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(1, channels, size, size))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.bias


class DecoderBlock(nn.Module):
    """(B, C_in, s, s) -> (B, C_out, 2s, 2s)."""

    def __init__(self, c_in: int, c_out: int, out_size: int, last: bool = False):
        super().__init__()
        self.up = nn.ConvTranspose2d(c_in, c_out, 4, stride=2, padding=1, bias=False)
        self.bias = UntiedBias(c_out, out_size)
        self.conv = nn.Conv2d(c_out, c_out, 3, padding=1)
        self.last = last

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.leaky_relu(self.bias(self.up(x)), LEAK)
        x = self.conv(x)
        return x if self.last else F.leaky_relu(x, LEAK)


class Decoder(nn.Module):
    """Latent (B, C_z, 8, 8) -> map (B, channels[-1], 8 * 2^n, 8 * 2^n)."""

    def __init__(self, c_in: int, channels: tuple, latent_size: int = 8):
        super().__init__()
        blocks, c, s = [], c_in, latent_size
        for k, c_out in enumerate(channels):
            s *= 2
            blocks.append(DecoderBlock(c, c_out, s, last=k == len(channels) - 1))
            c = c_out
        self.blocks = nn.Sequential(*blocks)
        self.out_size = s

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.blocks(z)


class Encoder(nn.Module):
    """(texture (B, 3, T, T), position map (B, 3, w, w)) -> (mean, logvar), each (B, 4, 8, 8).

    T = 4 w: the tex-head's two stride-2 convs bring the texture to the position map's size.
    """

    def __init__(self, tex_channels: tuple = (512, 256), geom_channels: int = 256,
                 channels: tuple = (128, 64, 32, 16, 8), latent_channels: int = 4):
        super().__init__()
        c0, c1 = tex_channels
        self.tex_head = nn.Sequential(
            nn.Conv2d(3, c0, 4, stride=2, padding=1), nn.LeakyReLU(LEAK),
            nn.Conv2d(c0, c1, 4, stride=2, padding=1), nn.LeakyReLU(LEAK))
        self.geom_head = nn.Sequential(nn.Conv2d(3, geom_channels, 1), nn.LeakyReLU(LEAK))
        layers, c = [], c1 + geom_channels
        for c_out in channels:
            layers += [nn.Conv2d(c, c_out, 4, stride=2, padding=1), nn.LeakyReLU(LEAK)]
            c = c_out
        self.tex_geom = nn.Sequential(*layers)
        self.mean = nn.Conv2d(c, latent_channels, 1)
        self.logvar = nn.Conv2d(c, latent_channels, 1)

    def forward(self, texture: torch.Tensor, position_map: torch.Tensor):
        t = self.tex_head(texture)
        g = self.geom_head(position_map)
        if t.shape[-2:] != g.shape[-2:]:
            raise ValueError(f"texture features {tuple(t.shape[-2:])} and position-map features "
                             f"{tuple(g.shape[-2:])} differ: the texture must be 4x the "
                             f"position map's size")
        h = self.tex_geom(torch.cat([t, g], 1))
        return self.mean(h), self.logvar(h)
