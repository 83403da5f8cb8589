"""Plain PyTorch reference of PVA's fields and volume renderer (pixelNeRF style: project,
``grid_sample`` the feature maps, run the MLP on every sample, alpha-composite).

It follows the same definitions as the Dr.Jit code (:mod:`pica_mi.volume.pixel_aligned`,
:mod:`pica_mi.volume.global_code`, :mod:`pica_mi.volume.triplane`,
``plugins/volume_integrator.py``) and autograd differentiates everything, keeping every
sample's activations: the reference for tests and benchmarks.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from pica_mi.volume.aggregation import aggregate_torch
from pica_mi.volume.encoding import encode_torch
from pica_mi.volume.mlp import torch_forward
from pica_mi.volume.sampling import box_span_torch, sample_positions_torch


def output_activations_torch(raw: torch.Tensor, density_activation: str, density_bias: float,
                             density_scale: float = 1.0):
    """raw (N, 4) -> sigma (N,), rgb (N, 3)."""
    rgb = torch.sigmoid(raw[:, :3])
    a = raw[:, 3] + density_bias
    sigma = torch.relu(a) if density_activation == "relu" else F.softplus(a)
    return sigma * density_scale, rgb


def sample_features_torch(features: torch.Tensor, projections: torch.Tensor,
                          x: torch.Tensor) -> torch.Tensor:
    """features (n, C, h, w), projections (n, 3, 4) volume -> feature-map pixels, x (N, 3)
    -> (N, n, C): bilinear, OpenCV pixel centres, border clamped."""
    n, _, h, w = features.shape
    xh = torch.cat([x, torch.ones_like(x[:, :1])], 1)
    q = torch.einsum("nc,vrc->vnr", xh, projections)                    # (n, N, 3)
    z = q[..., 2].clamp(min=1e-6)
    u, vv = q[..., 0] / z, q[..., 1] / z
    grid = torch.stack([(2 * u + 1) / w - 1, (2 * vv + 1) / h - 1], -1)  # (n, N, 2)
    # one grid_sample over every view (batch n): its CPU backward runs on all threads
    s = F.grid_sample(features, grid[:, :, None], mode="bilinear", padding_mode="border",
                      align_corners=False)                               # (n, C, N, 1)
    return s[..., 0].permute(2, 0, 1)


def view_depths_torch(projections: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """projections (n, 3, 4), x (N, 3) -> (N, n): each point's depth along each view's axis
    relative to the volume centre, in volume units (N_cf's input with ``cf_depth``)."""
    axis = projections[:, 2, :3]
    return (x @ axis.t()) / axis.norm(dim=1)


def pixel_aligned_field_torch(params, x: torch.Tensor, d: torch.Tensor, features: torch.Tensor,
                              projections: torch.Tensor, camera_codes: torch.Tensor | None = None,
                              flat: torch.Tensor | None = None):
    """The pixel-aligned field. ``params`` a :class:`PixelAlignedParams`, x (N, 3) volume
    points, d (N, 3) unit directions, features (n, C, h, w), projections (n, 3, 4),
    camera_codes (n, 7); ``flat`` optionally replaces the weights (P,). Returns sigma (N,),
    rgb (N, 3)."""
    cfg = params.cfg
    flat = params.flat_weights() if flat is None else flat
    spec, cf_spec = cfg.radiance_spec(), cfg.cf_spec()
    f = sample_features_torch(features, projections, x)
    cf_flat = flat[spec.n_weights:] if cf_spec is not None else None
    depths = view_depths_torch(projections, x) if cfg.cf_depth else None
    f_x = aggregate_torch(cfg.aggregation, f, camera_codes, cf_flat, cf_spec, cfg.cf_residual,
                          depths)
    parts = [encode_torch(x, cfg.n_frequencies, cfg.include_input), f_x]
    if cfg.view_dependent:
        parts.append(encode_torch(d, cfg.n_dir_frequencies))
    raw = torch_forward(flat[:spec.n_weights], spec, torch.cat(parts, 1))
    return output_activations_torch(raw, cfg.density_activation, cfg.density_bias,
                                    cfg.density_scale)


def global_code_field_torch(params, x: torch.Tensor, d: torch.Tensor,
                            code: torch.Tensor | None = None):
    """cNeRF: x (N, 3), code (K,) (default: ``params.code``) -> sigma (N,), rgb (N, 3)."""
    cfg = params.cfg
    code = params.code if code is None else code
    inp = torch.cat([encode_torch(x, cfg.n_frequencies, cfg.include_input),
                     code[None].expand(x.shape[0], -1)], 1)
    raw = params.radiance(inp)
    return output_activations_torch(raw, cfg.density_activation, cfg.density_bias,
                                    cfg.density_scale)


def triplane_features_torch(planes: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """planes (3, C, R, R) (xy, xz, yz), x (N, 3) volume points -> the mean of the three
    bilinear reads (N, C) (``grid_sample``, ``align_corners=False``, border padding)."""
    pairs = ((0, 1), (0, 2), (1, 2))
    grid = torch.stack([x[:, list(p)] for p in pairs])[:, None]          # (3, 1, N, 2)
    read = F.grid_sample(planes, grid, mode="bilinear",
                         padding_mode="border", align_corners=False)
    return read[:, :, 0].mean(0).t()                                     # (N, C)


def triplane_field_torch(params, x: torch.Tensor, d: torch.Tensor,
                         planes: torch.Tensor | None = None, flat: torch.Tensor | None = None):
    """The tri-plane field: x (N, 3), planes (3, C, R, R) (default ``params.planes``), ``flat``
    optionally replaces the weights (P,) -> sigma (N,), rgb (N, 3)."""
    cfg = params.cfg
    planes = params.planes if planes is None else planes
    flat = params.flat_weights() if flat is None else flat
    inp = torch.cat([encode_torch(x, cfg.n_frequencies, cfg.include_input),
                     triplane_features_torch(planes, x)], 1)
    raw = torch_forward(flat, cfg.radiance_spec(), inp)
    return output_activations_torch(raw, cfg.density_activation, cfg.density_bias,
                                    cfg.density_scale)


def render_rays_torch(field_fn, origins: torch.Tensor, directions: torch.Tensor, u: torch.Tensor,
                      background: torch.Tensor | None = None, gain: torch.Tensor | None = None,
                      bias: torch.Tensor | None = None, background_gain: bool = False):
    """Volume rendering of rays in the volume frame. ``field_fn(x (M, 3), d (M, 3)) ->
    (sigma (M,), rgb (M, 3))``; origins, directions (R, 3); u (R, n_s) jitter in [0, 1);
    background (R, 3). Returns (R, 4): ``gain I_rgb + I_alpha bias + (1 - I_alpha) bg``
    (``background_gain``: ``gain (I_rgb + (1 - I_alpha) bg) + bias``) and ``I_alpha``."""
    R, n = u.shape
    t0, t1, hit = box_span_torch(origins, directions)
    t0 = torch.where(hit, t0, torch.zeros_like(t0))
    t1 = torch.where(hit, t1, torch.zeros_like(t1))
    t, delta = sample_positions_torch(t0, t1, u)
    x = origins[:, None] + t[..., None] * directions[:, None]
    dirs = directions[:, None].expand(R, n, 3)
    sigma, rgb = field_fn(x.reshape(-1, 3), dirs.reshape(-1, 3))
    sigma = sigma.reshape(R, n) * hit[:, None]
    rgb = rgb.reshape(R, n, 3)
    trans = torch.exp(-sigma * delta)
    T = torch.cumprod(torch.cat([torch.ones_like(trans[:, :1]), trans[:, :-1]], 1), 1)
    w = T * (1 - trans)
    I_rgb = (w[..., None] * rgb).sum(1)
    I_alpha = 1 - T[:, -1] * trans[:, -1]
    bg = torch.zeros(R, 3, device=u.device) if background is None else background
    gain = torch.ones(3, device=u.device) if gain is None else gain
    bias = torch.zeros(3, device=u.device) if bias is None else bias
    if background_gain:
        L = gain * (I_rgb + (1 - I_alpha)[:, None] * bg) + bias
    else:
        L = gain * I_rgb + I_alpha[:, None] * bias + (1 - I_alpha)[:, None] * bg
    return torch.cat([L, I_alpha[:, None]], 1)
