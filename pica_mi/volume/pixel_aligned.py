"""The pixel-aligned radiance field (PVA section 3.1, eqs. 2-4).

For a volume point X: project it into every conditioning view (eq. 3,
:func:`pica_mi.volume.cameras.volume_projection`), sample that view's feature map bilinearly at
the projection (eq. 4; OpenCV pixel centres, clamped to the border like ``grid_sample``'s
``padding_mode="border"``), aggregate the views (:mod:`pica_mi.volume.aggregation`) and run the
radiance network N on ``[phi(X), f_X]`` (plus ``phi_dir(d)`` when view dependent):
``rgb = sigmoid(N_0..2)``, ``sigma = density_scale * softplus(N_3 + density_bias)`` (or ReLU).

- :class:`PixelAlignedParams`: the torch parameters (N, and N_cf for ``camera_summarized``);
  flat layout ``[N's weights, N_cf's weights]``.
- :class:`PixelAlignedField`: the Dr.Jit field the ``pica_volume`` integrator evaluates. Its
  parameters (``mi.traverse`` names under ``integrator.field.``): ``weights`` (P,),
  ``features`` (n, h, w, C) (both differentiable), ``projections`` (n * 12,) row-major
  (3, 4) matrices, ``camera_codes`` (n * 7,). With ``mlp_backend="fused"`` the backward is
  hand-written (:meth:`PixelAlignedField.adjoint`); with ``"coopvec"`` (or ``fused_backward=False``)
  Dr.Jit's AD differentiates :meth:`PixelAlignedField.eval`.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from pica_mi.volume.aggregation import aggregate_backward, aggregate_drjit
from pica_mi.volume.cameras import camera_code, volume_projection
from pica_mi.volume.config import CAMERA_CODE_SIZE, PixelAlignedFieldConfig, VolumeConfig
from pica_mi.volume.encoding import encode_drjit
from pica_mi.drjit_util import (BilinearTaps, reduce_lanes, weights_as_ad_scalars,
                                weights_as_scalars)
from pica_mi.volume.field import (Field, FieldAdjoint, FieldKind, output_activations,
                                  output_adjoint, register_field_kind)
from pica_mi.volume.mlp import MLPParams, backward, coopvec_network, forward


class PixelAlignedParams(nn.Module):
    """Trainable weights of the pixel-aligned field (the feature extractor is separate)."""

    def __init__(self, cfg: PixelAlignedFieldConfig):
        super().__init__()
        self.cfg = cfg
        self.radiance = MLPParams(cfg.radiance_spec(), out_bias=[0.0, 0.0, 0.0, cfg.density_init])
        cf = cfg.cf_spec()
        self.cf = MLPParams(cf) if cf is not None else None
        if self.cf is not None and cfg.cf_residual:
            with torch.no_grad():
                self.cf.layers[-1].weight.zero_()   # starts as mean pooling

    def flat_weights(self) -> torch.Tensor:
        parts = [self.radiance.flat_weights()]
        if self.cf is not None:
            parts.append(self.cf.flat_weights())
        return torch.cat(parts)


class PixelAlignedField(Field):
    """Pixel-aligned radiance field; see the module docstring for its parameters."""

    def __init__(self, cfg: PixelAlignedFieldConfig, fused_backward: bool = True):
        import mitsuba as mi

        self.cfg = cfg
        self.fused_backward = fused_backward  # False: Dr.Jit's AD even for "fused" networks
        self.spec = cfg.radiance_spec()
        self.cf_spec = cfg.cf_spec()
        self.cf_offset = self.spec.n_weights
        self.weights = mi.Float(np.zeros(cfg.n_weights, np.float32))
        self.features = mi.TensorXf(np.zeros((cfg.n_views, 2, 2, cfg.feature_channels),
                                             np.float32))
        self.projections = mi.Float(np.tile(np.eye(3, 4, dtype=np.float32).ravel(), cfg.n_views))
        self.camera_codes = mi.Float(np.zeros(cfg.n_views * CAMERA_CODE_SIZE, np.float32))
        self.parameters_changed([])

    # ---------------------------------------------------------------- parameters
    def traverse(self, callback) -> None:
        import mitsuba as mi

        diff = mi.ParamFlags.Differentiable
        callback.put("weights", self.weights, diff)
        callback.put("features", self.features, diff)
        callback.put("projections", self.projections, mi.ParamFlags.NonDifferentiable)
        callback.put("camera_codes", self.camera_codes, mi.ParamFlags.NonDifferentiable)

    def parameters_changed(self, keys=()) -> None:
        import drjit as dr

        cfg = self.cfg
        shape = tuple(self.features.shape)
        if len(shape) != 4 or shape[3] != cfg.feature_channels or shape[1] < 2 or shape[2] < 2:
            raise ValueError(f"pixel-aligned field: features must be (n, h, w, "
                             f"{cfg.feature_channels}) with h, w >= 2, got {shape}")
        n = shape[0]
        if cfg.aggregation == "concat" and n != cfg.n_views:
            raise ValueError(f"pixel-aligned field: concat aggregation needs exactly "
                             f"{cfg.n_views} views, got {n}")
        if dr.width(self.projections) != 12 * n:
            raise ValueError(f"pixel-aligned field: {n} views need {12 * n} projection "
                             f"entries, got {dr.width(self.projections)}")
        if cfg.aggregation == "camera_summarized" and dr.width(self.camera_codes) != 7 * n:
            raise ValueError(f"pixel-aligned field: {n} views need {7 * n} camera-code "
                             f"entries, got {dr.width(self.camera_codes)}")
        if dr.width(self.weights) != cfg.n_weights:
            raise ValueError(f"pixel-aligned field: {dr.width(self.weights)} weights given, "
                             f"the configuration needs {cfg.n_weights}")
        self.n_views, self.map_h, self.map_w = n, shape[1], shape[2]
        self._proj = weights_as_scalars(self.projections)
        self._cams = weights_as_scalars(self.camera_codes) \
            if cfg.aggregation == "camera_summarized" else []
        self._scalars = weights_as_scalars(self.weights) if cfg.mlp_backend == "fused" else None
        self._nets = None
        if cfg.mlp_backend == "coopvec":
            # packed here, outside any loop, and differentiably: gradients reach `weights`
            cf_net = coopvec_network(self.weights, self.cf_spec, self.cf_offset) \
                if self.cf_spec is not None else None
            self._nets = (coopvec_network(self.weights, self.spec), cf_net)

    # ---------------------------------------------------------------- evaluation
    def _taps(self, x) -> tuple[list, list]:
        """The bilinear taps of X in every view, and X's depth along every view's axis
        relative to the volume centre, in volume units (``cf_depth``; else Nones)."""
        import drjit as dr

        taps, depths = [], []
        for v in range(self.n_views):
            P = self._proj[12 * v:12 * v + 12]
            X = dr.fma(P[0], x.x, dr.fma(P[1], x.y, dr.fma(P[2], x.z, P[3])))
            Y = dr.fma(P[4], x.x, dr.fma(P[5], x.y, dr.fma(P[6], x.z, P[7])))
            Z = dr.fma(P[8], x.x, dr.fma(P[9], x.y, dr.fma(P[10], x.z, P[11])))
            iz = dr.rcp(dr.maximum(Z, 1e-6))
            taps.append(BilinearTaps((X * iz, Y * iz), (self.map_w, self.map_h),
                                     self.cfg.feature_channels, v * self.map_h * self.map_w))
            # K's last row is (0, 0, 1): Z is the camera-frame depth, (P8, P9, P10) the
            # viewing axis scaled by the volume's half extent
            depths.append((Z - P[11]) * dr.rsqrt(P[8] * P[8] + P[9] * P[9] + P[10] * P[10])
                          if self.cfg.cf_depth else None)
        return taps, depths

    def _cam_lists(self, depths: list) -> list:
        """N_cf's inputs beyond the feature, per view: the camera code (and X's depth)."""
        if not self._cams:
            return [None] * self.n_views
        cams = [list(self._cams[7 * v:7 * v + 7]) for v in range(self.n_views)]
        if self.cfg.cf_depth:
            cams = [c + [z] for c, z in zip(cams, depths)]
        return cams

    def _inputs(self, x, d, f_x) -> list:
        cfg = self.cfg
        inp = encode_drjit([x.x, x.y, x.z], cfg.n_frequencies, cfg.include_input) + list(f_x)
        if cfg.view_dependent:
            inp += encode_drjit([d.x, d.y, d.z], cfg.n_dir_frequencies)
        return inp

    def _evaluate(self, x, d, w, features, keep: bool, cf_net=None, net=None):
        cfg = self.cfg
        taps, depths = self._taps(x)
        feats = [t.sample(features) for t in taps]
        f_x, agg_saved = aggregate_drjit(cfg.aggregation, feats, self._cam_lists(depths), w,
                                         self.cf_spec, self.cf_offset, keep, cf_net,
                                         cfg.cf_residual)
        inp = self._inputs(x, d, f_x)
        if net is not None:
            raw, mlp_saved = net(inp), None
        else:
            raw, mlp_saved = forward(w, inp, self.spec, 0, keep)
        sigma, rgb = output_activations(raw, cfg.density_activation, cfg.density_bias,
                                        cfg.density_scale)
        saved = (taps, agg_saved, mlp_saved, raw, rgb) if keep else None
        return sigma, rgb, saved

    def eval(self, x, d, active=True):
        """Differentiable by Dr.Jit's AD w.r.t. ``weights`` and ``features``."""
        import mitsuba as mi

        cf_net = net = w = None
        if self._nets is not None:
            net, cf_net = self._nets
        else:
            w = weights_as_ad_scalars(self.weights)
        sigma, rgb, _ = self._evaluate(x, d, w, self.features.array, False, cf_net, net)
        return sigma, mi.Color3f(*rgb)

    def eval_primal(self, x, d, active=True):
        import drjit as dr
        import mitsuba as mi

        if self._scalars is None:
            return super().eval_primal(x, d, active)
        sigma, rgb, _ = self._evaluate(x, d, self._scalars, dr.detach(self.features.array), False)
        return sigma, mi.Color3f(*rgb)

    def adjoint(self):
        if self._scalars is None or not self.fused_backward:
            return None
        return _PixelAlignedAdjoint(self)


class _PixelAlignedAdjoint(FieldAdjoint):
    """Fused backward: the radiance network, N_cf and the bilinear taps by hand; weight
    gradients in per-lane accumulators, feature-map gradients scattered per sample."""

    def __init__(self, field: PixelAlignedField):
        import drjit as dr
        import mitsuba as mi

        self.field = field
        self.features = dr.detach(field.features.array)
        self.grad_features = dr.zeros(mi.Float, dr.width(self.features))
        cfg = field.cfg
        n_pos, n_feat = cfg.position_size, cfg.feature_size
        self.need = [False] * n_pos + [True] * n_feat + [False] * cfg.direction_size
        self.n_pos, self.n_feat = n_pos, n_feat

    def begin(self, n: int) -> list:
        import drjit as dr
        import mitsuba as mi

        return [dr.zeros(mi.Float, n) for _ in range(self.field.cfg.n_weights)]

    def eval_saved(self, x, d, active):
        import mitsuba as mi

        f = self.field
        sigma, rgb, saved = f._evaluate(x, d, f._scalars, self.features, True)
        return sigma, mi.Color3f(*rgb), saved

    def backward(self, saved, d_sigma, d_rgb, acc: list, active) -> list:
        f, cfg = self.field, self.field.cfg
        taps, agg_saved, mlp_saved, raw, rgb = saved
        acc = list(acc)
        delta = output_adjoint(raw, rgb, d_sigma, [d_rgb.x, d_rgb.y, d_rgb.z],
                               cfg.density_activation, cfg.density_bias, cfg.density_scale)
        g_in = backward(f._scalars, mlp_saved, delta, acc, f.spec, 0, self.need)
        g_f = g_in[self.n_pos:self.n_pos + self.n_feat]
        per_view = aggregate_backward(cfg.aggregation, g_f, agg_saved, f._scalars, acc,
                                      f.cf_spec, f.cf_offset, f.n_views, cfg.feature_channels,
                                      cfg.cf_residual)
        for t, g in zip(taps, per_view):
            t.scatter_grad(self.grad_features, g, active)
        return acc

    def end(self, acc: list) -> None:
        import drjit as dr
        import mitsuba as mi

        f = self.field
        grad_w = reduce_lanes(acc)
        with dr.resume_grad():
            if dr.grad_enabled(f.weights):
                dr.accum_grad(f.weights, grad_w)
            if dr.grad_enabled(f.features):
                dr.accum_grad(f.features, mi.TensorXf(self.grad_features, f.features.shape))


def pixel_aligned_inputs(params, features: torch.Tensor, cond_cameras, cond_head_pose,
                         volume: VolumeConfig):
    """(differentiable torch inputs, constant numpy inputs) of a :class:`PixelAlignedField`.

    ``params`` :class:`PixelAlignedParams`; ``features`` (n, C, h, w) from the conditioning
    images of ``cond_cameras`` (n capture cameras) taken at head pose ``cond_head_pose``."""
    n, _, h, w = features.shape
    if len(cond_cameras) != n:
        raise ValueError(f"{n} feature maps but {len(cond_cameras)} conditioning cameras")
    proj = np.concatenate([volume_projection(c, cond_head_pose, volume, (w, h)).ravel()
                           for c in cond_cameras])
    codes = np.concatenate([camera_code(c, cond_head_pose, volume) for c in cond_cameras])
    diff = {"weights": params.flat_weights(),
            "features": features.permute(0, 2, 3, 1).contiguous()}
    return diff, {"projections": proj.astype(np.float32), "camera_codes": codes.astype(np.float32)}


register_field_kind(FieldKind(
    "pixel_aligned", PixelAlignedFieldConfig, PixelAlignedParams, PixelAlignedField,
    pixel_aligned_inputs, "features projected from a few posed images (PVA)"))
