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

from pica_mi.drjit_util import BilinearTaps, reduce_mode, weights_as_scalars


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


# sin and cos on [-pi, pi] as near-minimax polynomials (max error 1e-7 and 8e-7), after one
# two-constant reduction by 2 pi: about 12 and 19 operations against Dr.Jit's general
# sin/sincos (about 50 and 57), which dominated the network's instruction count.
_SIN = (0.9999996039110388, -0.166665534454228, 0.008332407586928782,
        -0.00019808739874501357, 2.6998226107154104e-06, -2.036622406599106e-08)
_COS = (0.9999992215456716, -0.4999942680012845, 0.04165982211290394,
        -0.001385891568964011, 2.4204398366294234e-05, -2.1978870819551456e-07)
_TWO_PI_HI, _TWO_PI_LO = 6.28125, 0.001935307179586232  # hi has few mantissa bits: k * hi exact


def _reduce(x):
    import drjit as dr

    k = dr.round(x * (1.0 / (2.0 * math.pi)))
    r = dr.fma(k, -_TWO_PI_HI, x)
    return dr.fma(k, -_TWO_PI_LO, r)


def _poly(r2, coeffs):
    import drjit as dr

    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = dr.fma(acc, r2, c)
    return acc


def fast_sin(x):
    """sin(x) to about 1e-7 (float32 inputs of any magnitude the SIRENs produce)."""
    r = _reduce(x)
    return r * _poly(r * r, _SIN)


def fast_sincos(x):
    """(sin(x), cos(x)) to about 1e-7 and 1e-6."""
    r = _reduce(x)
    r2 = r * r
    return r * _poly(r2, _SIN), _poly(r2, _COS)


def _layer_arrays(w, plan) -> list:
    """Per layer: (rows, cols, b), the weight rows ``W[j, :]`` and columns ``W[:, i]`` and the
    bias as ``ArrayXf`` of width-1 Floats, so that one traced operation covers a whole row or
    column (tracing one scalar operation at a time cost more than running the kernel)."""
    import mitsuba as mi

    layers = []
    for n_out, n_in, off, _, _ in plan:
        W = [w[off + j * n_in:off + (j + 1) * n_in] for j in range(n_out)]
        rows = [mi.ArrayXf(*W[j]) for j in range(n_out)]
        cols = [mi.ArrayXf(*[W[j][i] for j in range(n_out)]) for i in range(n_in)]
        b = mi.ArrayXf(*w[off + n_out * n_in:off + n_out * n_in + n_out])
        layers.append((rows, cols, b))
    return layers


def _forward(layers, uv_code, xyz, expr, plan, keep: bool):
    """Runs the SIRENs on lists of Floats. Returns the output (list of Floats) and, with
    ``keep``, each layer's input (list of Floats) and cos term (``ArrayXf`` or None)."""
    import drjit as dr

    h, saved = list(xyz), []
    for (n_out, n_in, off, omega, starts_main), (rows, cols, b) in zip(plan, layers):
        if starts_main:
            h = list(uv_code) + h + list(expr)
        pre = b
        for i in range(n_in):
            pre = dr.fma(cols[i], h[i], pre)
        if omega is None:
            out, cos = pre, None
        elif keep:
            out, cos = fast_sincos(omega * pre)
        else:
            out, cos = fast_sin(omega * pre), None
        if keep:
            saved.append((h, cos))
        h = [out[j] for j in range(n_out)]
    return h, saved


#: shading points whose weight gradients one lane sums in registers before scattering them
FOLD = 16


def _point_backward(layers, uv_code, xyz, expr, delta, plan, acc):
    """Gradients of one shading point. Adds its weight-gradient contributions to ``acc`` (per
    layer: n_out ``ArrayXf`` rows of n_in, then the bias ``ArrayXf``) and returns the new
    ``acc``, d/d uv code and d/d expr (lists of Floats)."""
    import drjit as dr
    import mitsuba as mi

    _, saved = _forward(layers, uv_code, xyz, expr, plan, True)
    new_acc, k = [None] * len(plan), 0
    for layer, (n_out, *_) in enumerate(plan):
        new_acc[layer] = acc[k:k + n_out + 1]
        k += n_out + 1
    delta = mi.ArrayXf(*delta)
    grad_inputs = None
    for layer in range(len(plan) - 1, -1, -1):
        n_out, n_in, off, omega, starts_main = plan[layer]
        rows = layers[layer][0]
        h, cos = saved[layer]
        if omega is not None:
            delta = delta * (omega * cos)
        h = mi.ArrayXf(*h)
        a = new_acc[layer]
        new_acc[layer] = [dr.fma(h, delta[j], a[j]) for j in range(n_out)] + [a[n_out] + delta]
        if layer == 0:
            break  # the xyz input takes no gradient
        grad_h = rows[0] * delta[0]
        for j in range(1, n_out):
            grad_h = dr.fma(rows[j], delta[j], grad_h)
        if starts_main:
            n_code, n_expr = len(uv_code), len(expr)
            grad_inputs = ([grad_h[i] for i in range(n_code)],
                           [grad_h[i] for i in range(n_in - n_expr, n_in)])
            delta = mi.ArrayXf(*[grad_h[i] for i in range(n_code, n_in - n_expr)])
        else:
            delta = grad_h
    return [a for layer in new_acc for a in layer], grad_inputs[0], grad_inputs[1]


def _flatten_contrib(acc, plan) -> list:
    """The accumulated contributions (as :func:`_point_backward` orders them) in the
    flat-weight order of :meth:`PixelDecoderParams.flat_weights`."""
    flat, k = [], 0
    for n_out, n_in, *_ in plan:
        for j in range(n_out):
            flat += [acc[k + j][i] for i in range(n_in)]
        flat += [acc[k + n_out][j] for j in range(n_out)]
        k += n_out + 1
    return flat


# ------------------------------------------------------------------- map lookups (Dr.Jit)
def _map_taps(u, v, maps) -> list:
    """Taps of the four maps (uv_map, uv_u, uv_v, expression map) at texture coordinates
    (u, v) in [0, 1] (u along a map's width, v = 0 on its row 0; texel centres at
    (k + 0.5) / res, as Dr.Jit's ``Linear`` / ``Clamp`` textures)."""
    import drjit as dr

    uv_map, uv_u, uv_v, expr = maps
    taps = []
    for m, coords in ((uv_map, (u, v)), (uv_u, (u,)), (uv_v, (v,)), (expr, (u, v))):
        res = tuple(int(r) for r in m.shape[:-1][::-1])          # (W, H) or (L,)
        texel = [dr.fma(c, float(r), -0.5) for c, r in zip(coords, res)]
        taps.append(BilinearTaps(texel, res, int(m.shape[-1])))
    return taps


def _lookup(taps, maps, active=True):
    """(uv code (8 Floats), expression code (C Floats), corners of each map)."""
    corners = [t.corners(m.array, active) for t, m in zip(taps, maps)]
    values = [t.value(c) for t, c in zip(taps, corners)]
    return values[0] + values[1] + values[2], values[3], corners


def _backward_folded(uv, xyz, maps, delta, flat, w, plan, need):
    """The custom op's backward, one kernel. Each lane walks FOLD shading points in a
    symbolic loop: it looks the maps up again, reruns the SIRENs, sums the weight-gradient
    contributions in registers (so the (P,) weight gradient takes N / FOLD scatter-adds per
    weight instead of N), scatter-adds the map gradients to the bilinear corner texels and
    writes d/d uv. ``need`` says which of (uv, maps, weights) want gradients."""
    import drjit as dr
    import mitsuba as mi

    inputs = [mi.Float(v) for v in list(uv) + list(xyz) + list(delta)]
    n = max(dr.width(v) for v in inputs)
    inputs = [v + dr.zeros(mi.Float, n) if dr.width(v) != n else v for v in inputs]
    dr.eval(inputs)
    # 16 neighbouring lanes read 16 neighbouring points per step (one cache line per
    # gather), and walk FOLD such rows: a block of 16 * FOLD points per 16 lanes
    lanes = (n + 16 * FOLD - 1) // (16 * FOLD) * 16
    lane = dr.arange(mi.UInt32, lanes)
    base = (lane // 16) * (16 * FOLD) + lane % 16
    mode = reduce_mode()
    grad_maps = [dr.zeros(mi.Float, dr.width(m.array)) for m in maps]
    grad_uv = [dr.empty(mi.Float, n) for _ in range(2)]  # every entry is written below
    layers = _layer_arrays(w, plan)
    acc = []
    for n_out, n_in, *_ in plan:
        acc += [dr.zeros(mi.ArrayXf, (n_in, lanes)) for _ in range(n_out)]
        acc.append(dr.zeros(mi.ArrayXf, (n_out, lanes)))
    n_code = 8

    def body(g, acc):
        idx = base + g * 16
        valid = idx < n
        x = [dr.gather(mi.Float, v, idx, valid) for v in inputs]
        u, v, pos, d = x[0], x[1], x[2:5], x[5:]
        taps = _map_taps(u, v, maps)
        code, ex, corners = _lookup(taps, maps, valid)
        new_acc, g_code, g_expr = _point_backward(layers, code, pos, ex, d, plan, acc)
        grads = [g_code[:4], g_code[4:6], g_code[6:n_code], g_expr]
        if need[1]:
            for t, target, gm in zip(taps, grad_maps, grads):
                t.scatter_grad(target, gm, valid, mode)
        if need[0]:
            gu, gv = mi.Float(0.0), mi.Float(0.0)
            for t, c, gm in zip(taps, corners, grads):
                cg = [g * r for g, r in zip(t.coord_grad(c, gm), t.res)]  # per texel -> per uv
                if len(cg) == 2:
                    gu, gv = gu + cg[0], gv + cg[1]
                elif t is taps[1]:
                    gu = gu + cg[0]
                else:
                    gv = gv + cg[0]
            dr.scatter(grad_uv[0], gu, idx, valid)
            dr.scatter(grad_uv[1], gv, idx, valid)
        return g + 1, new_acc if need[2] else acc

    _, acc = dr.while_loop((mi.UInt32(0), acc), lambda g, acc: g < FOLD, body,
                           labels=("g", "acc"), mode="symbolic")
    grad_w = dr.zeros(mi.Float, dr.width(flat))
    if need[2]:
        zeros = dr.zeros(mi.UInt32, lanes)
        for k, a in enumerate(_flatten_contrib(acc, plan)):
            dr.scatter_add(grad_w, a, zeros + k, mode=mode)
    grad_maps = [mi.TensorXf(gm, m.shape) for gm, m in zip(grad_maps, maps)]
    return grad_w, grad_maps, grad_uv


class PixelDecoderOp:
    """Factory of the Dr.Jit custom op (created lazily: it subclasses ``dr.CustomOp``)."""

    _cls = None

    @classmethod
    def get(cls):
        if cls._cls is None:
            import drjit as dr

            class _Op(dr.CustomOp):
                """RGB = SIRENs(maps at uv, xyz; weights), with a hand-written backward that
                computes every gradient of a shading point (uv, maps, weights) in one fused
                kernel: map gradients go straight to the corner texels and weight gradients
                are summed per lane before being scatter-added (Expand mode on the CPU)."""

                def eval(self, uv, xyz, maps, flat, scalars, plan, need):
                    self.args = (uv, xyz, maps, flat, scalars, plan, need)
                    taps = _map_taps(uv[0], uv[1], maps)
                    code, ex, _ = _lookup(taps, maps)
                    out, _ = _forward(_layer_arrays(scalars, plan), code, xyz, ex, plan, False)
                    return out

                def backward(self):
                    uv, xyz, maps, flat, w, plan, need = self.args
                    grad_w, grad_maps, grad_uv = _backward_folded(
                        uv, xyz, maps, list(self.grad_out()), flat, w, plan, need)
                    if need[0]:
                        self.set_grad_in("uv", grad_uv)
                    if need[1]:
                        self.set_grad_in("maps", grad_maps)
                    if need[2]:
                        self.set_grad_in("flat", grad_w)

                def name(self):
                    return "PixelDecoder"

            cls._cls = _Op
        return cls._cls


def evaluate_drjit(uv, xyz: list, maps: list, flat, layer_shapes, cfg: PixelDecoderConfig,
                   scalars: list | None = None):
    """The pixel decoder in Dr.Jit at N shading points. ``uv`` (Point2f, Mitsuba uv),
    ``xyz`` (3 Floats, already normalized; its gradient is stopped: PiCA B.3), ``maps`` the
    TensorXf list [uv_map (S, S, 4), uv_u (L, 2), uv_v (L, 2), expression code (S', S', C)],
    ``flat`` the (P,) Float of :meth:`PixelDecoderParams.flat_weights` and ``scalars`` its
    :func:`weights_as_scalars` (computed here when not given). Returns 3 Floats (linear RGB),
    differentiable w.r.t. ``uv``, ``maps`` and ``flat``."""
    import drjit as dr

    plan = _layer_plan(layer_shapes, cfg)
    if scalars is None:
        scalars = weights_as_scalars(flat)
    if maps[0].shape[-1] + maps[1].shape[-1] + maps[2].shape[-1] != 8:
        raise ValueError("the uv encoding maps must give 4 + 2 + 2 channels, got "
                         f"{[tuple(m.shape) for m in maps[:3]]}")
    uv, maps = [uv[0], uv[1]], list(maps)
    need = (dr.grad_enabled(uv), dr.grad_enabled(maps), dr.grad_enabled(flat))
    return list(dr.custom(PixelDecoderOp.get(), uv, [dr.detach(v) for v in xyz], maps, flat,
                          scalars, plan, need))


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
