"""PiCA's pixel decoder (supplemental B.1): the network evaluated at every visible pixel.

Inputs at a pixel: its uv, its 3D position ``xyz`` (head-local, normalized) and the local
expression code ``e`` (4 channels) sampled from the decoded expression-code map at uv.

- uv encoding: a learned 2D map (S x S x 4) plus two learned 1D maps over u and over v
  (L x 2 each), sampled bilinearly at uv and concatenated into an 8-dim code; entries are
  initialized uniformly in [-1, 1];
- ``xyz`` goes through a 2-layer SIREN with 4 and 4 outputs;
- [uv code (8), xyz code (4), e (4)] = 16 inputs to a 4-layer SIREN with 8, 8, 8, 3 outputs
  (the last layer linear), giving RGB.

All parameters live in :class:`PixelDecoderParams` (a ``torch.nn.Module``, so one torch
optimizer trains everything); :func:`evaluate_drjit` is the network in plain Dr.Jit arithmetic
(what the ``pica_pixel_decoder`` shader runs), :func:`evaluate_torch` the same network in
PyTorch (the reference for tests and benchmarks).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn


@dataclass
class PixelDecoderConfig:
    uv_map_size: int = 256          # S of the 2D uv encoding map (S, S, 4)
    uv_line_size: int = 256         # L of each 1D uv encoding map (L, 2)
    expression_channels: int = 4
    xyz_layers: tuple = (4, 4)
    layers: tuple = (8, 8, 8, 3)
    omega0: float = 30.0            # SIREN frequency of the first layer of each SIREN
    omega: float = 30.0             # frequency of later layers (init divides by it)
    xyz_scale_mm: float = 120.0     # xyz input = head-local position / this

    @property
    def in_features(self) -> int:
        return 8 + self.xyz_layers[-1] + self.expression_channels


def _siren_init(layer: nn.Linear, first: bool, omega0: float) -> None:
    fan_in = layer.in_features
    bound = 1.0 / fan_in if first else math.sqrt(6.0 / fan_in) / omega0
    with torch.no_grad():
        layer.weight.uniform_(-bound, bound)
        layer.bias.uniform_(-1.0 / math.sqrt(fan_in), 1.0 / math.sqrt(fan_in))


class PixelDecoderParams(nn.Module):
    """Trainable parameters of the pixel decoder (evaluated in Dr.Jit or in torch)."""

    def __init__(self, cfg: PixelDecoderConfig):
        super().__init__()
        self.cfg = cfg
        S, L = cfg.uv_map_size, cfg.uv_line_size
        self.uv_map = nn.Parameter(torch.empty(S, S, 4).uniform_(-1, 1))
        self.uv_u = nn.Parameter(torch.empty(L, 2).uniform_(-1, 1))
        self.uv_v = nn.Parameter(torch.empty(L, 2).uniform_(-1, 1))
        dims = (3,) + tuple(cfg.xyz_layers)
        self.xyz_net = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        dims = (cfg.in_features,) + tuple(cfg.layers)
        self.net = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        for net in (self.xyz_net, self.net):
            for k, layer in enumerate(net):
                _siren_init(layer, k == 0, cfg.omega0)
        with torch.no_grad():
            self.net[-1].bias.fill_(0.3)  # start near a mid-grey linear colour

    def linear_layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """[(W (out, in), b (out,)), ...]: the xyz SIREN's layers, then the main SIREN's."""
        return [(l.weight, l.bias) for l in list(self.xyz_net) + list(self.net)]

    def flat_weights(self) -> torch.Tensor:
        """(P,) all layer weights and biases, in the order :func:`evaluate_drjit` reads them."""
        return torch.cat([t.reshape(-1) for w, b in self.linear_layers() for t in (w, b)])

    def layer_shapes(self) -> list[tuple[int, int]]:
        return [(w.shape[0], w.shape[1]) for w, _ in self.linear_layers()]


# ----------------------------------------------------------------------------- Dr.Jit
def _dense_drjit(x: list, flat, offset: int, n_out: int, n_in: int, activation):
    import drjit as dr
    import mitsuba as mi

    def weight(k):
        return dr.gather(mi.Float, flat, mi.UInt32(k))

    out = []
    for j in range(n_out):
        acc = weight(offset + n_out * n_in + j)  # bias
        for i in range(n_in):
            acc = dr.fma(weight(offset + j * n_in + i), x[i], acc)
        out.append(activation(acc))
    return out, offset + n_out * n_in + n_out


def evaluate_drjit(uv_code: list, xyz: list, expr: list, flat, layer_shapes, cfg: PixelDecoderConfig):
    """The SIRENs in Dr.Jit. ``uv_code`` (8 Floats), ``xyz`` (3 Floats, already normalized),
    ``expr`` (4 Floats); ``flat`` the (P,) Float of :meth:`PixelDecoderParams.flat_weights`.
    Returns 3 Floats (linear RGB)."""
    import drjit as dr

    n_xyz = len(cfg.xyz_layers)
    offset = 0
    h = list(xyz)
    for k, (n_out, n_in) in enumerate(layer_shapes[:n_xyz]):
        w0 = cfg.omega0 if k == 0 else cfg.omega
        h, offset = _dense_drjit(h, flat, offset, n_out, n_in, lambda a, w0=w0: dr.sin(w0 * a))
    h = list(uv_code) + h + list(expr)
    main = layer_shapes[n_xyz:]
    for k, (n_out, n_in) in enumerate(main):
        last = k == len(main) - 1
        w0 = cfg.omega0 if k == 0 else cfg.omega
        act = (lambda a: a) if last else (lambda a, w0=w0: dr.sin(w0 * a))
        h, offset = _dense_drjit(h, flat, offset, n_out, n_in, act)
    return h


def uv_code_drjit(uv, uv_map_tex, uv_u_tex, uv_v_tex) -> list:
    """8 Floats: the 2D map (4 channels) and the 1D maps over u and v (2 each) at ``uv``
    (Mitsuba uv: v = 0 at the top row of the maps)."""
    import mitsuba as mi

    code = list(uv_map_tex.eval(uv))
    code += list(uv_u_tex.eval(mi.Point1f(uv.x)))
    code += list(uv_v_tex.eval(mi.Point1f(uv.y)))
    return code


# ----------------------------------------------------------------------------- PyTorch
def _bilinear_torch(grid: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """grid (S, S, C), uv (N, 2) in [0, 1] (x = column, y = row; texel centres at (k+0.5)/S),
    clamped at the border like Dr.Jit's textures. Returns (N, C)."""
    S_y, S_x = grid.shape[:2]
    x = (uv[:, 0] * S_x - 0.5).clamp(0, S_x - 1)
    y = (uv[:, 1] * S_y - 0.5).clamp(0, S_y - 1)
    x0, y0 = x.floor().long().clamp(max=S_x - 2), y.floor().long().clamp(max=S_y - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    g = grid
    return ((1 - fx) * (1 - fy) * g[y0, x0] + fx * (1 - fy) * g[y0, x0 + 1]
            + (1 - fx) * fy * g[y0 + 1, x0] + fx * fy * g[y0 + 1, x0 + 1])


def _linear1d_torch(line: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    L = line.shape[0]
    x = (t * L - 0.5).clamp(0, L - 1)
    x0 = x.floor().long().clamp(max=L - 2)
    f = (x - x0)[:, None]
    return (1 - f) * line[x0] + f * line[x0 + 1]


def evaluate_torch(params: PixelDecoderParams, uv: torch.Tensor, xyz: torch.Tensor,
                   expr: torch.Tensor) -> torch.Tensor:
    """uv (N, 2) Mitsuba convention, xyz (N, 3) normalized, expr (N, 4) -> RGB (N, 3)."""
    cfg = params.cfg
    code = torch.cat([_bilinear_torch(params.uv_map, uv), _linear1d_torch(params.uv_u, uv[:, 0]),
                      _linear1d_torch(params.uv_v, uv[:, 1])], 1)
    h = xyz
    for k, layer in enumerate(params.xyz_net):
        h = torch.sin((cfg.omega0 if k == 0 else cfg.omega) * layer(h))
    h = torch.cat([code, h, expr], 1)
    for k, layer in enumerate(params.net):
        h = layer(h)
        if k < len(params.net) - 1:
            h = torch.sin((cfg.omega0 if k == 0 else cfg.omega) * h)
    return h
