"""A radiance field conditioned on one global code vector: NeRF + a code, PVA's cNeRF baseline
(section 4.2), and the second implementation of :class:`pica_mi.volume.field.Field` (no
pixel-aligned features: its conditioning is camera independent).

``N([phi(X), z]) -> (rgb, sigma)`` with the same output activations as the pixel-aligned
field. :class:`GlobalCodeParams` holds the torch parameters (the network, and a learnable
default code z used when no code is given); cNeRF computes z with an image encoder, one
vector per set of conditioning images, and passes it to :func:`global_code_inputs`;
:class:`GlobalCodeField` is the Dr.Jit field (``mi.traverse`` names ``weights`` (P,) and
``code`` (K,), both differentiable). With ``mlp_backend="fused"`` it back-propagates by hand
(the code's gradient is summed in per-lane registers like the weights'), otherwise Dr.Jit's
AD differentiates :meth:`GlobalCodeField.eval`.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from pica_mi.volume.config import GlobalCodeFieldConfig
from pica_mi.volume.encoding import encode_drjit, encoded_size
from pica_mi.volume.field import (Field, FieldAdjoint, FieldKind, output_activations,
                                  output_adjoint, register_field_kind)
from pica_mi.drjit_util import reduce_lanes, weights_as_ad_scalars, weights_as_scalars
from pica_mi.volume.mlp import MLPParams, backward, coopvec_network, forward


class GlobalCodeParams(nn.Module):
    def __init__(self, cfg: GlobalCodeFieldConfig):
        super().__init__()
        self.cfg = cfg
        self.radiance = MLPParams(cfg.radiance_spec(), out_bias=[0.0, 0.0, 0.0, cfg.density_init])
        self.code = nn.Parameter(torch.randn(cfg.code_size) * 0.1)

    def flat_weights(self) -> torch.Tensor:
        return self.radiance.flat_weights()


class GlobalCodeField(Field):
    def __init__(self, cfg: GlobalCodeFieldConfig, fused_backward: bool = True):
        import mitsuba as mi

        self.cfg = cfg
        self.fused_backward = fused_backward
        self.spec = cfg.radiance_spec()
        self.n_pos = encoded_size(cfg.n_frequencies, cfg.include_input)
        self.weights = mi.Float(np.zeros(self.spec.n_weights, np.float32))
        self.code = mi.Float(np.zeros(cfg.code_size, np.float32))
        self.parameters_changed([])

    def traverse(self, callback) -> None:
        import mitsuba as mi

        callback.put("weights", self.weights, mi.ParamFlags.Differentiable)
        callback.put("code", self.code, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys=()) -> None:
        import drjit as dr

        if dr.width(self.weights) != self.spec.n_weights:
            raise ValueError(f"global-code field: {dr.width(self.weights)} weights given, the "
                             f"configuration needs {self.spec.n_weights}")
        if dr.width(self.code) != self.cfg.code_size:
            raise ValueError(f"global-code field: the code must have {self.cfg.code_size} "
                             f"entries, got {dr.width(self.code)}")
        fused = self.cfg.mlp_backend == "fused"
        self._scalars = weights_as_scalars(self.weights) if fused else None
        self._code = weights_as_scalars(self.code) if fused else None
        # packed here, outside any loop, and differentiably: gradients reach `weights`
        self._net = coopvec_network(self.weights, self.spec) if not fused else None

    def _evaluate(self, x, w, code, keep: bool, net=None):
        cfg = self.cfg
        inp = encode_drjit([x.x, x.y, x.z], cfg.n_frequencies, cfg.include_input) + list(code)
        if net is not None:
            raw, saved = net(inp), None
        else:
            raw, saved = forward(w, inp, self.spec, 0, keep)
        sigma, rgb = output_activations(raw, cfg.density_activation, cfg.density_bias,
                                        cfg.density_scale)
        return sigma, rgb, (saved, raw, rgb)

    def eval(self, x, d, active=True):
        import drjit as dr
        import mitsuba as mi

        code = [dr.gather(mi.Float, self.code, k) for k in range(self.cfg.code_size)]
        if self._net is not None:
            sigma, rgb, _ = self._evaluate(x, None, code, False, self._net)
        else:
            sigma, rgb, _ = self._evaluate(x, weights_as_ad_scalars(self.weights), code, False)
        return sigma, mi.Color3f(*rgb)

    def eval_primal(self, x, d, active=True):
        import mitsuba as mi

        if self._scalars is None:
            return super().eval_primal(x, d, active)
        sigma, rgb, _ = self._evaluate(x, self._scalars, self._code, False)
        return sigma, mi.Color3f(*rgb)

    def adjoint(self):
        if self._scalars is None or not self.fused_backward:
            return None
        return _GlobalCodeAdjoint(self)


class _GlobalCodeAdjoint(FieldAdjoint):
    def __init__(self, field: GlobalCodeField):
        self.field = field
        K = field.cfg.code_size
        self.need = [False] * field.n_pos + [True] * K
        self.n_w = field.spec.n_weights

    def begin(self, n: int) -> list:
        import drjit as dr
        import mitsuba as mi

        return [dr.zeros(mi.Float, n) for _ in range(self.n_w + self.field.cfg.code_size)]

    def eval_saved(self, x, d, active):
        import mitsuba as mi

        f = self.field
        sigma, rgb, saved = f._evaluate(x, f._scalars, f._code, True)
        return sigma, mi.Color3f(*rgb), saved

    def backward(self, saved, d_sigma, d_rgb, acc: list, active) -> list:
        f, cfg = self.field, self.field.cfg
        mlp_saved, raw, rgb = saved
        acc = list(acc)
        delta = output_adjoint(raw, rgb, d_sigma, [d_rgb.x, d_rgb.y, d_rgb.z],
                               cfg.density_activation, cfg.density_bias, cfg.density_scale)
        g_in = backward(f._scalars, mlp_saved, delta, acc, f.spec, 0, self.need)
        for k in range(cfg.code_size):
            acc[self.n_w + k] = acc[self.n_w + k] + g_in[f.n_pos + k]
        return acc

    def end(self, acc: list) -> None:
        import drjit as dr
        import mitsuba as mi

        f = self.field
        total = reduce_lanes(acc)
        idx_w = dr.arange(mi.UInt32, self.n_w)
        with dr.resume_grad():
            if dr.grad_enabled(f.weights):
                dr.accum_grad(f.weights, dr.gather(mi.Float, total, idx_w))
            if dr.grad_enabled(f.code):
                idx_z = dr.arange(mi.UInt32, f.cfg.code_size) + self.n_w
                dr.accum_grad(f.code, dr.gather(mi.Float, total, idx_z))


def global_code_inputs(params, code: torch.Tensor | None = None):
    """(differentiable torch inputs, constant inputs) of a :class:`GlobalCodeField`."""
    return {"weights": params.flat_weights(), "code": params.code if code is None else code}, {}


register_field_kind(FieldKind(
    "global_code", GlobalCodeFieldConfig, GlobalCodeParams, GlobalCodeField,
    global_code_inputs, "one code vector per input set (cNeRF)"))
