"""StyleGAN2's modulated convolution and the synthesis network that turns a W+ latent into
tri-plane features (EG3D's generator, scaled to 2 CPU cores).

:class:`ModulatedConv2d`: a 3x3 (or 1x1) convolution whose input channels are scaled by a
style ``s = A(w) + 1`` (an affine map of the layer's latent), then demodulated (each output
filter rescaled to unit norm), with a bias and a leaky ReLU; batches of latents run as one
grouped convolution. :class:`PlaneSynthesis`: a learned 4 x 4 constant, then per resolution
(8, 16, ... up to the plane resolution) a bilinear 2x upsampling and two modulated 3x3
convolutions, then a modulated 1x1 convolution to ``3 * C`` channels: the planes (B, 3, C, R,
R). Layer ``i`` reads latent ``ws[:, i]``; ``num_ws`` = 2 per resolution + 2 (the constant's
convolution and the output), W+ as in StyleGAN2.
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


class ModulatedConv2d(nn.Module):
    """x (B, C_in, H, W), w (B, latent_dim) -> (B, C_out, H, W)."""

    def __init__(self, c_in: int, c_out: int, latent_dim: int, kernel: int = 3,
                 demodulate: bool = True, activation: bool = True):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(c_out, c_in, kernel, kernel))
        self.bias = nn.Parameter(torch.zeros(c_out))
        self.affine = nn.Linear(latent_dim, c_in)
        nn.init.zeros_(self.affine.weight)
        nn.init.zeros_(self.affine.bias)            # s = 1 at the start
        self.scale = 1.0 / math.sqrt(c_in * kernel * kernel)
        self.demodulate, self.activation, self.padding = demodulate, activation, kernel // 2

    def forward(self, x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        B, C, H, W = x.shape
        s = self.affine(w) + 1.0                                         # (B, C_in)
        weight = self.weight[None] * self.scale * s[:, None, :, None, None]
        if self.demodulate:
            weight = weight * torch.rsqrt(weight.pow(2).sum((2, 3, 4), keepdim=True) + 1e-8)
        out = F.conv2d(x.reshape(1, B * C, H, W), weight.reshape(-1, C, *weight.shape[3:]),
                       padding=self.padding, groups=B)
        out = out.reshape(B, -1, H, W) + self.bias[None, :, None, None]
        return F.leaky_relu(out, 0.2) * math.sqrt(2) if self.activation else out


class PlaneSynthesis(nn.Module):
    """ws (B, num_ws, latent_dim) -> planes (B, 3, channels, resolution, resolution)."""

    def __init__(self, latent_dim: int, resolution: int, channels: int, width: int):
        super().__init__()
        if resolution < 4 or resolution & (resolution - 1):
            raise ValueError(f"plane resolution must be a power of two >= 4, got {resolution}")
        self.channels, self.resolution = channels, resolution
        self.const = nn.Parameter(torch.randn(width, 4, 4))
        self.layers = nn.ModuleList([ModulatedConv2d(width, width, latent_dim)])
        size = 4
        while size < resolution:
            size *= 2
            self.layers.extend([ModulatedConv2d(width, width, latent_dim),
                                ModulatedConv2d(width, width, latent_dim)])
        self.to_planes = ModulatedConv2d(width, 3 * channels, latent_dim, kernel=1,
                                         demodulate=False, activation=False)
        self.num_ws = len(self.layers) + 1

    def forward(self, ws: torch.Tensor) -> torch.Tensor:
        B = ws.shape[0]
        x = self.const[None].expand(B, -1, -1, -1)
        x = self.layers[0](x, ws[:, 0])
        for i in range(1, len(self.layers), 2):
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
            x = self.layers[i + 1](self.layers[i](x, ws[:, i]), ws[:, i + 1])
        planes = self.to_planes(x, ws[:, -1])
        return planes.reshape(B, 3, self.channels, self.resolution, self.resolution)
