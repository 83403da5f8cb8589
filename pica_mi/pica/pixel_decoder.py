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
from dataclasses import dataclass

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
    uv_init: float = 1.0            # encoding maps start uniform in [-uv_init, uv_init]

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
        a = cfg.uv_init
        self.uv_map = nn.Parameter(torch.empty(S, S, 4).uniform_(-a, a))
        self.uv_u = nn.Parameter(torch.empty(L, 2).uniform_(-a, a))
        self.uv_v = nn.Parameter(torch.empty(L, 2).uniform_(-a, a))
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
def _reduce_mode():
    import drjit as dr
    import mitsuba as mi

    # weight gradients sum over every shading point: per-thread copies (Expand) beat atomics
    # by far on the CPU; the GPU backend has no Expand mode
    return dr.ReduceMode.Expand if mi.variant().startswith("llvm") else dr.ReduceMode.Auto


def weights_as_scalars(flat) -> list:
    """The (P,) weights as P opaque width-1 Floats, without AD.

    Opaque, so that new weights (every training step) reuse the compiled kernel instead of
    being baked into it as literals. Reads the array back: call it outside symbolic calls
    and loops (the shader calls it when its parameters change).
    """
    import drjit as dr
    import mitsuba as mi

    return [dr.opaque(mi.Float, float(v)) for v in dr.detach(flat).numpy()]


def _layer_plan(layer_shapes, cfg):
    """[(n_out, n_in, weight offset, omega or None for linear, starts main net)]."""
    plan, offset = [], 0
    n_xyz = len(cfg.xyz_layers)
    for k, (n_out, n_in) in enumerate(layer_shapes):
        main_k = k - n_xyz
        if k < n_xyz:
            omega = cfg.omega0 if k == 0 else cfg.omega
        else:
            last = k == len(layer_shapes) - 1
            omega = None if last else (cfg.omega0 if main_k == 0 else cfg.omega)
        plan.append((n_out, n_in, offset, omega, k == n_xyz))
        offset += n_out * n_in + n_out
    return plan


def _forward(w, uv_code, xyz, expr, plan, keep: bool):
    """Runs the SIRENs; with ``keep`` also returns each layer's input and sin/cos terms."""
    import drjit as dr

    h, saved = list(xyz), []
    for n_out, n_in, off, omega, starts_main in plan:
        if starts_main:
            h = list(uv_code) + h + list(expr)
        pre = []
        for j in range(n_out):
            acc = w[off + n_out * n_in + j]
            for i in range(n_in):
                acc = dr.fma(w[off + j * n_in + i], h[i], acc)
            pre.append(acc)
        if omega is None:
            out, cos = pre, None
        else:
            sc = [dr.sincos(omega * a) for a in pre]
            out, cos = [v[0] for v in sc], [v[1] for v in sc]
        if keep:
            saved.append((h, cos))
        h = out
    return h, saved


#: shading points whose weight gradients one lane sums in registers before scattering them
FOLD = 16


def _point_backward(w, uv_code, xyz, expr, delta, plan):
    """Gradients of one shading point: per-weight contributions (P,), d/d uv code, d/d expr."""
    import drjit as dr
    import mitsuba as mi

    _, saved = _forward(w, uv_code, xyz, expr, plan, True)
    contrib = [None] * len(w)
    grad_inputs = None
    for layer in range(len(plan) - 1, -1, -1):
        n_out, n_in, off, omega, starts_main = plan[layer]
        h, cos = saved[layer]
        if omega is not None:
            delta = [d * omega * c for d, c in zip(delta, cos)]
        grad_h = [mi.Float(0.0)] * n_in
        for j in range(n_out):
            contrib[off + n_out * n_in + j] = delta[j]
            for i in range(n_in):
                k = off + j * n_in + i
                contrib[k] = delta[j] * h[i]
                grad_h[i] = dr.fma(w[k], delta[j], grad_h[i])
        if starts_main:
            n_code, n_expr = len(uv_code), len(expr)
            grad_inputs = (grad_h[:n_code], grad_h[n_in - n_expr:])
            delta = grad_h[n_code:n_in - n_expr]
        else:
            delta = grad_h
    return contrib, grad_inputs[0], grad_inputs[1]


def _backward_folded(uv_code, xyz, expr, delta, flat, w, plan):
    """The custom op's backward. Each lane walks FOLD shading points in a symbolic loop and
    sums their weight-gradient contributions in registers, so the (P,) weight gradient takes
    N / FOLD scatter-adds per weight instead of N."""
    import drjit as dr
    import mitsuba as mi

    inputs = [mi.Float(v) for v in list(uv_code) + list(xyz) + list(expr) + list(delta)]
    n = max(dr.width(v) for v in inputs)
    inputs = [v + dr.zeros(mi.Float, n) if dr.width(v) != n else v for v in inputs]
    dr.eval(inputs)
    n_code, n_xyz, n_expr = len(uv_code), len(xyz), len(expr)
    lanes = (n + FOLD - 1) // FOLD
    lane = dr.arange(mi.UInt32, lanes)
    g_code = [dr.zeros(mi.Float, n) for _ in range(n_code)]
    g_expr = [dr.zeros(mi.Float, n) for _ in range(n_expr)]
    acc = [dr.zeros(mi.Float, lanes) for _ in range(len(w))]

    def body(g, acc):
        idx = lane + g * lanes
        valid = idx < n
        x = [dr.gather(mi.Float, v, idx, valid) for v in inputs]
        code, pos = x[:n_code], x[n_code:n_code + n_xyz]
        ex = x[n_code + n_xyz:n_code + n_xyz + n_expr]
        d = x[n_code + n_xyz + n_expr:]
        contrib, gc, ge = _point_backward(w, code, pos, ex, d, plan)
        for target, value in zip(g_code + g_expr, gc + ge):
            dr.scatter(target, value, idx, valid)
        return g + 1, [a + c for a, c in zip(acc, contrib)]

    _, acc = dr.while_loop((mi.UInt32(0), acc), lambda g, acc: g < FOLD, body,
                           labels=("g", "acc"), mode="symbolic")
    grad_w = dr.zeros(mi.Float, dr.width(flat))
    mode = _reduce_mode()
    zeros = dr.zeros(mi.UInt32, lanes)
    for k, a in enumerate(acc):
        dr.scatter_add(grad_w, a, zeros + k, mode=mode)
    return grad_w, g_code, g_expr


class PixelDecoderOp:
    """Factory of the Dr.Jit custom op (created lazily: it subclasses ``dr.CustomOp``)."""

    _cls = None

    @classmethod
    def get(cls):
        if cls._cls is None:
            import drjit as dr

            class _Op(dr.CustomOp):
                """RGB = SIRENs(uv code, xyz, expr; weights), with a hand-written backward
                that computes every gradient of a shading point in one fused kernel: the
                weight gradients are scatter-added (Expand mode on the CPU) instead of being
                reduced one weight at a time by generic AD."""

                def eval(self, uv_code, xyz, expr, flat, scalars, plan):
                    self.args = (uv_code, xyz, expr, flat, scalars, plan)
                    out, _ = _forward(scalars, uv_code, xyz, expr, plan, False)
                    return out

                def backward(self):
                    uv_code, xyz, expr, flat, w, plan = self.args
                    grad_w, g_code, g_expr = _backward_folded(
                        uv_code, xyz, expr, list(self.grad_out()), flat, w, plan)
                    self.set_grad_in("uv_code", g_code)
                    self.set_grad_in("expr", g_expr)
                    self.set_grad_in("flat", grad_w)

                def name(self):
                    return "PixelDecoder"

            cls._cls = _Op
        return cls._cls


def evaluate_drjit(uv_code: list, xyz: list, expr: list, flat, layer_shapes,
                   cfg: PixelDecoderConfig, scalars: list | None = None):
    """The SIRENs in Dr.Jit. ``uv_code`` (8 Floats), ``xyz`` (3 Floats, already normalized,
    no gradient: PiCA B.3), ``expr`` (4 Floats); ``flat`` the (P,) Float of
    :meth:`PixelDecoderParams.flat_weights` and ``scalars`` its
    :func:`weights_as_scalars` (computed here when not given). Returns 3 Floats (linear
    RGB), differentiable w.r.t. ``uv_code``, ``expr`` and ``flat``."""
    import drjit as dr

    plan = _layer_plan(layer_shapes, cfg)
    if scalars is None:
        scalars = weights_as_scalars(flat)
    return list(dr.custom(PixelDecoderOp.get(), list(uv_code), [dr.detach(v) for v in xyz],
                          list(expr), flat, scalars, plan))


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
