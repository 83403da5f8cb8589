"""``pica_pixel_decoder``: PiCA's per-pixel decoder as a surface shader."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from pica_mi.drjit_util import weights_as_scalars
from pica_mi.pica.pixel_decoder import PixelDecoderConfig, evaluate_drjit


def _ints(text: str) -> tuple:
    return tuple(int(v) for v in str(text).split(",") if v.strip())


class PixelDecoderBSDF(mi.BSDF):
    r"""
    PiCA's pixel decoder (a SIREN on uv code, xyz and local expression code) evaluated in
    Dr.Jit at every shaded point; the output is exposed as the shader's diffuse reflectance,
    which the ``pica_raster`` integrator writes as the pixel's RGB. It reflects no light.

    The xyz input is the hit point in head-local coordinates, with its gradient stopped
    (PiCA supplemental B.3: geometry reaches the image through rasterization only).

    .. pluginparameters::

     * - expression_code
       - |tensor|
       - Local expression-code map (S, S, C); Mitsuba uv, v = 0 on row 0. (Differentiable)
     * - uv_map, uv_u, uv_v
       - |tensor|
       - Learned 2D (S, S, 4) and 1D (L, 2) uv encoding maps. (Differentiable)
     * - weights
       - |float|
       - Flat weights and biases of both SIRENs (Differentiable)
     * - xyz_layers, layers
       - |string|
       - Comma-separated layer widths (Default: ``4,4`` and ``8,8,8,3``)
     * - omega0, omega, xyz_scale
       - |float|
       - SIREN frequencies (Default: 30, 30) and the xyz normalization in scene units
         (Default: 120)
    """

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.cfg = PixelDecoderConfig(
            xyz_layers=_ints(props.get("xyz_layers", "4,4")),
            layers=_ints(props.get("layers", "8,8,8,3")),
            omega0=props.get("omega0", 30.0),
            omega=props.get("omega", 30.0),
            xyz_scale_mm=props.get("xyz_scale", 120.0),
        )
        dims = (3,) + self.cfg.xyz_layers
        shapes = [(b, a) for a, b in zip(dims[:-1], dims[1:])]
        dims = (self.cfg.in_features,) + self.cfg.layers
        shapes += [(b, a) for a, b in zip(dims[:-1], dims[1:])]
        self.layer_shapes = shapes
        n_weights = sum(o * i + o for o, i in shapes)
        self.weights = mi.Float(np.zeros(n_weights, np.float32))
        self.expression_code = mi.TensorXf(np.zeros((2, 2, self.cfg.expression_channels), np.float32))
        self.uv_map = mi.TensorXf(np.zeros((2, 2, 4), np.float32))
        self.uv_u = mi.TensorXf(np.zeros((2, 2), np.float32))
        self.uv_v = mi.TensorXf(np.zeros((2, 2), np.float32))
        self.to_local = mi.Transform4f()
        self.m_flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
        self.m_components = [self.m_flags]

    @property
    def n_weights(self) -> int:
        return dr.width(self.weights)

    def set_to_local(self, matrix) -> None:
        """World -> head-local (4, 4) transform applied to hit points before decoding."""
        M = mi.Matrix4f(np.asarray(matrix, dtype=np.float32))
        dr.make_opaque(M)  # a new pose each render must not recompile the kernel
        self.to_local = mi.Transform4f(M)

    def traverse(self, callback):
        flags = mi.ParamFlags.Differentiable
        callback.put("expression_code", self.expression_code, flags)
        callback.put("uv_map", self.uv_map, flags)
        callback.put("uv_u", self.uv_u, flags)
        callback.put("uv_v", self.uv_v, flags)
        callback.put("weights", self.weights, flags)

    def parameters_changed(self, keys):
        if dr.width(self.weights) != sum(o * i + o for o, i in self.layer_shapes):
            raise ValueError(
                f"pica_pixel_decoder: {dr.width(self.weights)} weights given, the layers "
                f"{self.layer_shapes} need {sum(o * i + o for o, i in self.layer_shapes)}")
        for name in ("expression_code", "uv_map", "uv_u", "uv_v"):
            t = getattr(self, name)
            if t.ndim != (2 if name in ("uv_u", "uv_v") else 3):
                raise ValueError(f"pica_pixel_decoder: {name} has shape {tuple(t.shape)}, "
                                 f"expected {'(L, C)' if name in ('uv_u', 'uv_v') else '(H, W, C)'}")
        self._scalars = weights_as_scalars(self.weights)

    def decode(self, si: mi.SurfaceInteraction3f):
        """Linear RGB (Color3f) at the interaction."""
        p = dr.detach(self.to_local @ si.p) / self.cfg.xyz_scale_mm
        maps = [self.uv_map, self.uv_u, self.uv_v, self.expression_code]
        rgb = evaluate_drjit(si.uv, [p.x, p.y, p.z], maps, self.weights, self.layer_shapes,
                             self.cfg, self._scalars)
        return mi.Color3f(rgb[0], rgb[1], rgb[2])

    def eval_diffuse_reflectance(self, si, active=True):
        return self.decode(si)

    def sample(self, ctx, si, sample1, sample2, active=True):
        return dr.zeros(mi.BSDFSample3f), mi.Color3f(0.0)   # initialised: traced for every scene

    def eval(self, ctx, si, wo, active=True):
        return mi.Color3f(0.0)

    def pdf(self, ctx, si, wo, active=True):
        return mi.Float(0.0)

    def eval_pdf(self, ctx, si, wo, active=True):
        return mi.Color3f(0.0), mi.Float(0.0)

    def to_string(self):
        return (f"PixelDecoderBSDF[xyz_layers={self.cfg.xyz_layers}, layers={self.cfg.layers}, "
                f"weights={self.n_weights}]")


mi.register_bsdf("pica_pixel_decoder", lambda props: PixelDecoderBSDF(props))
