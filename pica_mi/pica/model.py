"""The PiCA model (what holds every trainable parameter) and its decoding of one view."""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from pica_mi.pica.config import PiCAModelConfig
from pica_mi.pica.networks import Decoder, Encoder
from pica_mi.pica.pixel_decoder import PixelDecoderParams


class PiCAModel(nn.Module):
    """Encoder, per-object decoder and pixel decoder of PiCA, plus normalization statistics.

    ``g_mean`` (3, w, w): mean position map of the training frames (mm, head-local) that the
    geometry decoder offsets; ``tex_mean`` (3, T, T) and the scalar ``tex_std``/``pos_std``
    normalize the encoder inputs.
    """

    def __init__(self, cfg: PiCAModelConfig, g_mean: np.ndarray, tex_mean: np.ndarray,
                 tex_std: float, pos_std: float):
        super().__init__()
        self.cfg = cfg
        w = cfg.position_map_size
        self.encoder = Encoder(cfg.tex_channels, cfg.geom_channels, cfg.encoder_channels,
                               cfg.latent_channels)
        self.geometry_decoder = Decoder(cfg.latent_channels, cfg.geometry_channels)
        self.expression_decoder = Decoder(cfg.latent_channels + 3, cfg.expression_channels)
        for dec, what in ((self.geometry_decoder, "geometry"), (self.expression_decoder, "expression")):
            if dec.out_size != w:
                raise ValueError(f"the {what} decoder outputs {dec.out_size}x{dec.out_size} maps "
                                 f"but position_map_size is {w}: use log2(w/8) blocks")
        self.pixel_decoder = PixelDecoderParams(cfg.pixel_decoder)
        self.register_buffer("g_mean", torch.as_tensor(g_mean, dtype=torch.float32)[None])
        self.register_buffer("tex_mean", torch.as_tensor(tex_mean, dtype=torch.float32)[None])
        self.register_buffer("tex_std", torch.tensor(float(tex_std)))
        self.register_buffer("pos_std", torch.tensor(float(pos_std)))

    def encode(self, texture: torch.Tensor, position_map: torch.Tensor):
        """texture (B, 3, T, T) linear, position_map (B, 3, w, w) mm -> mean, logvar (B, 4, 8, 8)."""
        t = (texture - self.tex_mean) / self.tex_std
        g = (position_map - self.g_mean) / self.pos_std
        return self.encoder(t, g)

    def decode(self, z: torch.Tensor, view_dir: torch.Tensor):
        """z (B, 4, 8, 8), view_dir (B, 3) unit, head-local -> G (B, 3, w, w) mm, E (B, 4, w, w)."""
        G = self.g_mean + self.cfg.geometry_scale_mm * self.geometry_decoder(z)
        v = view_dir[:, :, None, None].expand(-1, -1, z.shape[2], z.shape[3])
        E = self.expression_decoder(torch.cat([z, v], 1))
        return G, E

    @staticmethod
    def kl(mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        return -0.5 * torch.mean(1 + logvar - mean.pow(2) - logvar.exp())
