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


def test_op_gradients_equal_torch_autograd(variant):
    """The fused op (map lookups + SIRENs, one backward kernel) against torch autograd of the
    same function: RGB and the gradients w.r.t. uv, all four maps and the weights, on more
    points than one fold block and with uv past the borders (clamped taps)."""
    import drjit as dr
    import mitsuba as mi

    from pica_mi.pica.pixel_decoder import (PixelDecoderConfig, PixelDecoderParams,
                                            _bilinear_torch, evaluate_drjit, evaluate_torch)

    torch.manual_seed(3)
    cfg = PixelDecoderConfig(uv_map_size=8, uv_line_size=6)
    params = PixelDecoderParams(cfg)
    rng = np.random.default_rng(4)
    n = 5003  # not a multiple of the 16 x FOLD block
    uv = rng.uniform(-0.05, 1.05, (n, 2)).astype(np.float32)
    xyz = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
    expr = rng.uniform(-1, 1, (5, 7, 4)).astype(np.float32)  # not square
    w_out = rng.normal(size=(n, 3)).astype(np.float32)

    tuv = torch.tensor(uv, requires_grad=True)
    texpr = torch.tensor(expr, requires_grad=True)
    rgb_t = evaluate_torch(params, tuv, torch.tensor(xyz), _bilinear_torch(texpr, tuv))
    (rgb_t * torch.tensor(w_out)).sum().backward()

    flat = mi.Float(params.flat_weights().detach().numpy())
    maps = [mi.TensorXf(params.uv_map.detach().numpy()), mi.TensorXf(params.uv_u.detach().numpy()),
            mi.TensorXf(params.uv_v.detach().numpy()), mi.TensorXf(expr)]
    p = mi.Point2f(uv[:, 0], uv[:, 1])
    dr.enable_grad(flat, maps, p)
    rgb = evaluate_drjit(p, [mi.Float(xyz[:, k]) for k in range(3)], maps, flat,
                         params.layer_shapes(), cfg)
    np.testing.assert_allclose(np.stack([np.array(c) for c in rgb], 1),
                               rgb_t.detach().numpy(), atol=2e-4)
    dr.backward(sum(rgb[k] * mi.Float(w_out[:, k]) for k in range(3)))

    def close(a, b, name):
        a, b = np.asarray(a).ravel(), b.detach().numpy().ravel()
        assert np.abs(b).max() > 1e-3, name
        np.testing.assert_allclose(a, b, atol=2e-3 * np.abs(b).max(), rtol=1e-2, err_msg=name)

    torch_w = torch.cat([t.grad.reshape(-1) for w, b in params.linear_layers() for t in (w, b)])
    close(dr.grad(flat), torch_w, "weights")
    for m, t in zip(maps, (params.uv_map, params.uv_u, params.uv_v, texpr)):
        close(dr.grad(m), t.grad, f"map {tuple(t.shape)}")
    close(np.stack([np.array(dr.grad(p.x)), np.array(dr.grad(p.y))], 1), tuv.grad, "uv")


def test_vertex_gradient_through_the_shaded_interior_matches_finite_differences(variant):
    """Geometry reaches the image through rasterization: moving a vertex moves the uv seen at
    interior pixels, and the shader's uv gradient carries that to the vertex. (The xyz input
    is made irrelevant: its gradient is stopped by design, so finite differences would see
    it and AD would not.)"""
    import drjit as dr
    import mitsuba as mi
    from scipy.ndimage import binary_erosion

    cfg, params, expr, bsdf, r = _setup(seed=6)
    with torch.no_grad():
        params.xyz_net[0].weight.zero_()
    _push(r, params, expr)
    inside = binary_erosion(r.render_buffers(0).numpy()["mask"] > 0.5, iterations=3)
    n_ch = r.render(0).shape[2]
    weights = np.zeros((32, 40, n_ch), np.float32)
    weights[..., :3] = np.random.default_rng(1).normal(size=(32, 40, 3)) * inside[..., None]

    def loss():
        return dr.sum(mi.TensorXf(weights) * r.render(0))

    r.set_vertices(QUAD_P)
    x = r.vertex_positions
    dr.enable_grad(x)
    r.params.update()
    dr.backward(loss())
    grad = np.array(dr.grad(x)).reshape(-1, 3)
    assert np.abs(grad).max() > 1e-3
    eps = 0.02
    for i, k in [(0, 0), (1, 1), (2, 0), (3, 1), (1, 2)]:
        vals = []
        for s in (1, -1):
            P = QUAD_P.copy()
            P[i, k] += s * eps
            r.set_vertices(P)
            vals.append(float(np.array(loss())))
        fd = (vals[0] - vals[1]) / (2 * eps)
        assert fd == pytest.approx(float(grad[i, k]), rel=5e-2,
                                   abs=2e-2 * float(np.abs(grad).max())), (i, k)


def test_a_live_pixel_decoder_does_not_break_other_scenes(variant):
    """Dr.Jit traces a BSDF call for every live BSDF of the process; a pixel-decoder shader
    kept alive (a fitted PiCA method in a notebook) must not break a path-traced scene that
    does not use it (the synthetic capture stage, say)."""
    import mitsuba as mi
    import numpy as np

    decoder = mi.load_dict({"type": "pica_pixel_decoder"})
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 3},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at([0, 0, 4], [0, 0, 0], [0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8}},
        "ball": {"type": "sphere", "bsdf": {"type": "diffuse"}},
        "light": {"type": "constant"}})
    img = np.array(mi.render(scene, spp=4))
    assert decoder is not None and np.isfinite(img).all() and img.max() > 0
