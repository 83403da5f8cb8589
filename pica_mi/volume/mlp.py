"""Multi-layer perceptrons of PVA: one weight layout, three evaluations.

A network is ``MLPSpec(n_in, hidden, n_out, skips)``: ReLU hidden layers, a linear output
layer, and NeRF-style skip connections (hidden layer ``k`` in ``skips`` reads
``[h_{k-1}, x]``). Its weights live in one flat vector, layer by layer ``[W_0 (out, in)
row-major, b_0, W_1, b_1, ...]``, the order of :meth:`MLPParams.flat_weights`.

- :class:`MLPParams`: the trainable torch parameters and the PyTorch evaluation.
- :func:`forward` / :func:`backward`: plain Dr.Jit arithmetic for narrow networks, one point
  per lane. ``backward`` is the hand-written adjoint of one point: it adds that point's
  weight-gradient contributions to per-lane accumulators (registers carried by the caller's
  symbolic loop, so that the weight gradient is reduced over all points of a lane before a
  single scatter) and returns the gradient of the inputs it is asked for.
- :func:`coopvec_network`: the same network as ``drjit.nn`` layers evaluated on cooperative
  vectors, for wide networks (the ``paper`` configuration): differentiated by Dr.Jit's AD.

Plain arithmetic compiles one instruction per weight: keep it below about 2,000 weights
(LLVM's compile time grows quickly with the kernel size; kernels are cached on disk).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class LayerPlan:
    n_out: int
    n_in: int
    offset: int         # first weight of this layer in the flat vector
    relu: bool          # hidden layer (ReLU) or the linear output layer
    skip: bool          # input is [h_{k-1}, x]


@dataclass(frozen=True)
class MLPSpec:
    n_in: int
    hidden: tuple[int, ...]
    n_out: int
    skips: tuple[int, ...] = ()

    def plan(self) -> list[LayerPlan]:
        widths = tuple(self.hidden) + (self.n_out,)
        plan, offset, prev = [], 0, self.n_in
        for k, n_out in enumerate(widths):
            skip = k in self.skips and k > 0
            n_in = prev + (self.n_in if skip else 0)
            plan.append(LayerPlan(n_out, n_in, offset, k < len(widths) - 1, skip))
            offset += n_out * n_in + n_out
            prev = n_out
        return plan

    @property
    def n_weights(self) -> int:
        return sum(l.n_out * l.n_in + l.n_out for l in self.plan())


class MLPParams(nn.Module):
    """Torch parameters of an :class:`MLPSpec` network (PyTorch's default init, zero output
    bias unless ``out_bias`` is given)."""

    def __init__(self, spec: MLPSpec, out_bias=None):
        super().__init__()
        self.spec = spec
        self.layers = nn.ModuleList(nn.Linear(l.n_in, l.n_out) for l in spec.plan())
        with torch.no_grad():
            if out_bias is None:
                self.layers[-1].bias.zero_()
            else:
                self.layers[-1].bias.copy_(torch.as_tensor(out_bias, dtype=torch.float32))

    def flat_weights(self) -> torch.Tensor:
        """(P,) all weights and biases in the flat layout."""
        return torch.cat([t.reshape(-1) for l in self.layers for t in (l.weight, l.bias)])

    def load_flat(self, flat: torch.Tensor) -> None:
        with torch.no_grad():
            k = 0
            for l in self.layers:
                for t in (l.weight, l.bias):
                    t.copy_(flat[k:k + t.numel()].view_as(t))
                    k += t.numel()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (N, n_in) -> (N, n_out)."""
        h = x
        for k, (layer, p) in enumerate(zip(self.layers, self.spec.plan())):
            if p.skip:
                h = torch.cat([h, x], 1)
            h = layer(h)
            if p.relu:
                h = torch.relu(h)
        return h


def torch_forward(flat: torch.Tensor, spec: MLPSpec, x: torch.Tensor) -> torch.Tensor:
    """The network with weights taken from a flat (P,) tensor: x (N, n_in) -> (N, n_out)."""
    h = x
    for p in spec.plan():
        W = flat[p.offset:p.offset + p.n_out * p.n_in].view(p.n_out, p.n_in)
        b = flat[p.offset + p.n_out * p.n_in:p.offset + p.n_out * p.n_in + p.n_out]
        if p.skip:
            h = torch.cat([h, x], 1)
        h = torch.addmm(b, h, W.t())
        if p.relu:
            h = torch.relu(h)
    return h


# ----------------------------------------------------------------------------- Dr.Jit
def forward(w: list, x: list, spec: MLPSpec, offset: int = 0, keep: bool = False):
    """The network on one point per lane. ``w`` indexable weights (opaque scalars for the
    fused path, AD-tracked width-1 Floats for Dr.Jit's AD), ``x`` n_in Floats, ``offset``
    where this network starts in ``w``. Returns (n_out Floats, saved layer inputs or None)."""
    import drjit as dr

    h, saved = list(x), []
    for p in spec.plan():
        inp = h + list(x) if p.skip else h
        base = offset + p.offset
        out = []
        for j in range(p.n_out):
            acc = w[base + p.n_out * p.n_in + j]
            row = base + j * p.n_in
            for i in range(p.n_in):
                acc = dr.fma(w[row + i], inp[i], acc)
            out.append(dr.maximum(acc, 0.0) if p.relu else acc)
        if keep:
            saved.append(inp)
        h = out
    return h, (saved if keep else None)


def backward(w: list, saved: list, delta: list, acc: list, spec: MLPSpec, offset: int = 0,
             input_grad=None) -> list:
    """Adjoint of :func:`forward` for one point per lane.

    ``delta`` dL/d(outputs); ``acc`` the per-lane weight-gradient accumulators (P Floats for
    the whole flat vector), updated in place for this network's weights; ``input_grad`` a
    sequence of booleans (which inputs need a gradient; None: all). Returns n_in entries:
    dL/dx_i where asked for, else None.
    """
    import drjit as dr
    import mitsuba as mi

    plan = spec.plan()
    need = [True] * spec.n_in if input_grad is None else list(input_grad)
    grad_x = [None] * spec.n_in

    def add_x(i, v):
        grad_x[i] = v if grad_x[i] is None else grad_x[i] + v

    for k in range(len(plan) - 1, -1, -1):
        p = plan[k]
        inp = saved[k]
        base = offset + p.offset
        n_h = p.n_in - spec.n_in if p.skip else p.n_in
        if k == 0:
            wanted = need
        else:
            wanted = [True] * n_h + (need if p.skip else [])
        grad_in = [mi.Float(0.0) if want else None for want in wanted]
        for j in range(p.n_out):
            b = base + p.n_out * p.n_in + j
            acc[b] = acc[b] + delta[j]
            row = base + j * p.n_in
            for i in range(p.n_in):
                acc[row + i] = dr.fma(delta[j], inp[i], acc[row + i])
                if grad_in[i] is not None:
                    grad_in[i] = dr.fma(w[row + i], delta[j], grad_in[i])
        if k == 0:
            for i, g in enumerate(grad_in):
                if g is not None:
                    add_x(i, g)
            break
        if p.skip:
            for i in range(spec.n_in):
                if grad_in[n_h + i] is not None:
                    add_x(i, grad_in[n_h + i])
        # the previous layer's ReLU: its output is this layer's input
        delta = [dr.select(inp[i] > 0.0, grad_in[i], 0.0) for i in range(n_h)]
    return grad_x


# ----------------------------------------------------------------------------- CoopVec
def coopvec_network(flat, spec: MLPSpec, offset: int = 0):
    """``drjit.nn`` evaluation of the network whose weights sit in ``flat`` (AD-tracked) at
    ``offset``: returns ``f(x: list[Float]) -> list[Float]``. Differentiable by Dr.Jit's AD
    through ``drjit.nn.pack`` (training layout); meant for wide networks, where one
    instruction per weight would not compile."""
    import drjit as dr
    import drjit.nn as dnn
    import mitsuba as mi

    Tensor = mi.TensorXf
    mats = []
    for p in spec.plan():
        base = offset + p.offset
        idx_w = dr.arange(mi.UInt32, p.n_out * p.n_in) + base
        idx_b = dr.arange(mi.UInt32, p.n_out) + base + p.n_out * p.n_in
        mats.append(Tensor(dr.gather(mi.Float, flat, idx_w), (p.n_out, p.n_in)))
        mats.append(Tensor(dr.gather(mi.Float, flat, idx_b), (p.n_out,)))
    packed = dnn.pack(*mats, layout="training")
    plan = spec.plan()

    def run(x: list) -> list:
        # width-1 inputs (a global code) must be broadcast before they enter a cooperative
        # vector: its adjoint does not reduce gradients of broadcast inputs
        n = max(dr.width(v) for v in x)
        x = [v if dr.width(v) == n else v + dr.zeros(mi.Float, n) for v in x]
        h = list(x)
        for k, p in enumerate(plan):
            inp = h + list(x) if p.skip else h
            out = dnn.matvec(packed[2 * k], dnn.CoopVec(inp), packed[2 * k + 1])
            if p.relu:
                out = dr.maximum(out, 0.0)
            h = list(out)
        return h

    return run
