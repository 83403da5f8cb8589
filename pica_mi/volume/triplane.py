"""Field kind ``triplane``: a radiance field on three axis-aligned feature planes (EG3D's
tri-plane, Chan et al. 2022), the representation a 3D-aware generator writes.

A point X = (x, y, z) of the volume ([-1, 1]^3) reads the planes ``xy`` (columns from x,
rows from y), ``xz`` and ``yz`` bilinearly (texel ``k``'s centre at ``(k + 0.5) / R`` of the
plane's [-1, 1] span, the border repeating: ``grid_sample(align_corners=False,
padding_mode="border")``); the mean of the three reads, F (C,), and the positional encoding
phi(X) feed the radiance network: ``N([phi(X), F]) -> (rgb, sigma)``, with the output
activations of the other fields.

:class:`TriplaneParams` holds the torch weights (the network and a learnable default set of
planes, used when a generator supplies none); :class:`TriplaneField` is the Dr.Jit field
(``mi.traverse`` names ``weights`` (P,) and ``planes`` (3, R, R, C), both differentiable).
Its gradients go through Dr.Jit's AD (the integrator's generic backward): the plane
gradients scatter into the planes' texels. :func:`triplane_field_torch` in
:mod:`pica_mi.volume.reference_torch` is the PyTorch reference the tests compare it with.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from pica_mi.drjit_util import BilinearTaps, weights_as_ad_scalars, weights_as_scalars
from pica_mi.volume.config import TriplaneFieldConfig
from pica_mi.volume.encoding import encode_drjit, encoded_size
from pica_mi.volume.field import Field, FieldKind, output_activations, register_field_kind
from pica_mi.volume.mlp import MLPParams, coopvec_network, forward

#: the planes in storage order and the point coordinates (column, row) each one reads
PLANES = (("xy", (0, 1)), ("xz", (0, 2)), ("yz", (1, 2)))


class TriplaneParams(nn.Module):
    """The radiance network and a default set of planes (3, C, R, R), torch layout."""

    def __init__(self, cfg: TriplaneFieldConfig):
        super().__init__()
        self.cfg = cfg
        self.radiance = MLPParams(cfg.radiance_spec(), out_bias=[0.0, 0.0, 0.0, cfg.density_init])
        self.planes = nn.Parameter(torch.randn(3, cfg.channels, cfg.resolution,
                                               cfg.resolution) * 0.1)

    def flat_weights(self) -> torch.Tensor:
        return self.radiance.flat_weights()


class TriplaneField(Field):
    """Tri-plane radiance field; see the module docstring for its parameters."""

    def __init__(self, cfg: TriplaneFieldConfig, fused_backward: bool = True):
        import mitsuba as mi

        self.cfg = cfg
        self.spec = cfg.radiance_spec()
        self.n_pos = encoded_size(cfg.n_frequencies, cfg.include_input)
        self.weights = mi.Float(np.zeros(self.spec.n_weights, np.float32))
        self.planes = mi.TensorXf(np.zeros((3, cfg.resolution, cfg.resolution, cfg.channels),
                                           np.float32))
        self.parameters_changed([])

    def traverse(self, callback) -> None:
        import mitsuba as mi

        diff = mi.ParamFlags.Differentiable
        callback.put("weights", self.weights, diff)
        callback.put("planes", self.planes, diff)

    def parameters_changed(self, keys=()) -> None:
        import drjit as dr

        cfg = self.cfg
        shape = tuple(self.planes.shape)
        if len(shape) != 4 or shape[0] != 3 or shape[3] != cfg.channels or min(shape[1:3]) < 2:
            raise ValueError(f"tri-plane field: planes must be (3, R, R, {cfg.channels}) with "
                             f"R >= 2, got {shape}")
        if dr.width(self.weights) != self.spec.n_weights:
            raise ValueError(f"tri-plane field: {dr.width(self.weights)} weights given, the "
                             f"configuration needs {self.spec.n_weights}")
        self.map_h, self.map_w = shape[1], shape[2]
        fused = cfg.mlp_backend == "fused"
        self._scalars = weights_as_scalars(self.weights) if fused else None
        self._net = coopvec_network(self.weights, self.spec) if not fused else None

    def features(self, x, active=True) -> list:
        """The C averaged plane features (Floats) at volume points ``x`` (mi.Point3f)."""
        coords = [x.x, x.y, x.z]
        W, H = self.map_w, self.map_h
        total = None
        for p, (_, (a, b)) in enumerate(PLANES):
            taps = BilinearTaps(((coords[a] + 1.0) * (0.5 * W) - 0.5,
                                 (coords[b] + 1.0) * (0.5 * H) - 0.5), (W, H),
                                self.cfg.channels, offset=p * W * H)
            read = taps.value(taps.corners(self.planes.array, active))
            total = read if total is None else [s + r for s, r in zip(total, read)]
        return [v * (1.0 / 3.0) for v in total]

    def _evaluate(self, x, w, active):
        cfg = self.cfg
        inp = encode_drjit([x.x, x.y, x.z], cfg.n_frequencies, cfg.include_input) \
            + self.features(x, active)
        raw = self._net(inp) if self._net is not None else forward(w, inp, self.spec, 0,
                                                                    False)[0]
        return output_activations(raw, cfg.density_activation, cfg.density_bias,
                                  cfg.density_scale)

    def eval(self, x, d, active=True):
        import mitsuba as mi

        w = None if self._net is not None else weights_as_ad_scalars(self.weights)
        sigma, rgb = self._evaluate(x, w, active)
        return sigma, mi.Color3f(*rgb)

    def eval_primal(self, x, d, active=True):
        import drjit as dr
        import mitsuba as mi

        if self._scalars is None:
            return super().eval_primal(x, d, active)
        with dr.suspend_grad():
            sigma, rgb = self._evaluate(x, self._scalars, active)
        return sigma, mi.Color3f(*rgb)


def triplane_inputs(params, planes: torch.Tensor | None = None):
    """(differentiable torch inputs, constant inputs) of a :class:`TriplaneField`.
    ``planes`` (3, C, R, R), torch layout (a generator's output; default ``params.planes``)."""
    planes = params.planes if planes is None else planes
    if planes.ndim != 4 or planes.shape[0] != 3 or planes.shape[1] != params.cfg.channels:
        raise ValueError(f"tri-plane inputs: planes must be (3, {params.cfg.channels}, R, R), "
                         f"got {tuple(planes.shape)}")
    return {"weights": params.flat_weights(),
            "planes": planes.permute(0, 2, 3, 1).contiguous()}, {}


register_field_kind(FieldKind(
    "triplane", TriplaneFieldConfig, TriplaneParams, TriplaneField, triplane_inputs,
    "three axis-aligned feature planes (EG3D's tri-plane, a generator's output)"))
