"""The pixel-decoder shader: same numbers as the PyTorch network, gradients that match finite
differences, and no gradient through its xyz input."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.render.test_raster import QUAD_F, QUAD_P, QUAD_UV, pinhole


def _setup(seed=0, S=8, L=8):
    import mitsuba as mi

    from pica_mi.pica.pixel_decoder import PixelDecoderConfig, PixelDecoderParams
    from pica_mi.render.raster import RasterRenderer

    torch.manual_seed(seed)
    cfg = PixelDecoderConfig(uv_map_size=S, uv_line_size=L)
    params = PixelDecoderParams(cfg)
    expr = torch.rand(S, S, 4) * 2 - 1
    bsdf = mi.load_dict({"type": "pica_pixel_decoder"})
    cam = pinhole(W=40, H=32, f=45.0, yaw=0.2)
    r = RasterRenderer(QUAD_P, QUAD_F, QUAD_UV, [cam], bsdf=bsdf, buffers=("mask", "uv", "position"))
    return cfg, params, expr, bsdf, r


def _push(r, params, expr):
    import mitsuba as mi

    p = r.params
    p["mesh.bsdf.weights"] = mi.Float(params.flat_weights().detach().numpy())
    p["mesh.bsdf.uv_map"] = mi.TensorXf(params.uv_map.detach().numpy())
    p["mesh.bsdf.uv_u"] = mi.TensorXf(params.uv_u.detach().numpy())
    p["mesh.bsdf.uv_v"] = mi.TensorXf(params.uv_v.detach().numpy())
    p["mesh.bsdf.expression_code"] = mi.TensorXf(expr.numpy())
    p.update()
    return p


def test_shader_matches_the_torch_network(variant):
    from pica_mi.pica.pixel_decoder import evaluate_torch

    cfg, params, expr, bsdf, r = _setup()
    _push(r, params, expr)
    b = r.render_buffers(0).numpy()
    m = b["mask"] > 0.5
    assert m.sum() > 100
    uv = torch.tensor(b["uv"][m])
    xyz = torch.tensor(b["position"][m]) / cfg.xyz_scale_mm
    # the expression map is sampled at uv by the same bilinear rule
    from pica_mi.pica.pixel_decoder import _bilinear_torch
    e = _bilinear_torch(expr, uv)
    with torch.no_grad():
        ref = evaluate_torch(params, uv, xyz, e).numpy()
    np.testing.assert_allclose(b["rgb"][m], ref, atol=2e-4)
    assert np.std(ref) > 1e-3  # not a constant image


def test_shader_gradients_match_finite_differences(variant):
    import drjit as dr
    import mitsuba as mi

    cfg, params, expr, bsdf, r = _setup(seed=1)
    p = _push(r, params, expr)
    w = np.random.default_rng(0).normal(size=(32, 40, 3)).astype(np.float32)
    weights = np.zeros((32, 40, r.render(0).shape[2]), np.float32)
    weights[..., :3] = w

    def loss():
        return dr.sum(mi.TensorXf(weights) * r.render(0))

    keys = ["mesh.bsdf.weights", "mesh.bsdf.uv_map", "mesh.bsdf.expression_code"]
    for key in keys:
        dr.enable_grad(p[key])
    p.update()
    dr.backward(loss())
    grads = {k: np.array(dr.grad(p[k])).ravel() for k in keys}
    rng = np.random.default_rng(5)
    for key in keys:
        g = grads[key]
        assert np.abs(g).max() > 1e-4, key
        base = np.array(p[key])
        flat = base.ravel()
        # the largest-gradient entries and a few random ones
        idx = list(np.argsort(-np.abs(g))[:3]) + list(rng.integers(0, flat.size, 2))
        for i in idx:
            eps = 1e-3 * max(1.0, abs(flat[i]))
            vals = []
            for s in (1, -1):
                f = flat.copy(); f[i] += s * eps
                arr = f.reshape(base.shape)
                p[key] = mi.Float(arr) if key.endswith("weights") else mi.TensorXf(arr)
                p.update()
                vals.append(float(np.array(loss())))
            fd = (vals[0] - vals[1]) / (2 * eps)
            assert fd == pytest.approx(float(g[i]), rel=5e-2, abs=2e-2 * float(np.abs(g).max())), (key, i)
        p[key] = mi.Float(base) if key.endswith("weights") else mi.TensorXf(base)
        p.update()


def test_no_gradient_reaches_geometry_through_xyz(variant):
    """B.3: with a constant-in-uv shader, moving vertices changes xyz but the image gradient
    through the pixel decoder's xyz input is stopped."""
    import drjit as dr
    import mitsuba as mi

    cfg, params, expr, bsdf, r = _setup(seed=2)
    with torch.no_grad():  # make the output depend on xyz only
        params.uv_map.zero_(); params.uv_u.zero_(); params.uv_v.zero_()
    _push(r, params, torch.zeros_like(expr))
    x = r.vertex_positions
    dr.enable_grad(x)
    r.params.update()
    weights = np.zeros((32, 40, r.render(0).shape[2]), np.float32)
    from scipy.ndimage import binary_erosion
    inside = binary_erosion(r.render_buffers(0).numpy()["mask"] > 0.5, iterations=2)
    weights[..., 0] = inside
    dr.backward(dr.sum(mi.TensorXf(weights) * r.render(0)), flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
    g = dr.grad(x)
    assert np.abs(np.array(g)).max() == 0.0
