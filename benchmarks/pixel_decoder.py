"""PiCA's pixel decoder, forward + backward over N shading points: the Dr.Jit network that the
``pica_pixel_decoder`` shader runs versus the same network in PyTorch, same inputs, same CPU.

Usage: python benchmarks/pixel_decoder.py [--points 1000000] [--repeats 5]
Prints the median times and the ratio (PyTorch time / Dr.Jit time).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from _result import write_result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None,
                    help="threads for both (default: all cores); 1 for a fair comparison "
                         "when other jobs share the cores")
    ap.add_argument("--json", default=None, help="also write the result here")
    args = ap.parse_args()

    import torch

    import pica_mi

    variant = pica_mi.set_variant()
    import drjit as dr
    import mitsuba as mi

    if args.threads:
        torch.set_num_threads(args.threads)
        dr.set_thread_count(args.threads)

    from pica_mi.drjit_util import weights_as_scalars
    from pica_mi.pica.pixel_decoder import (PixelDecoderConfig, PixelDecoderParams, _bilinear_torch,
                                            evaluate_drjit, evaluate_torch)

    torch.manual_seed(0)
    cfg = PixelDecoderConfig()
    params = PixelDecoderParams(cfg)
    n = args.points
    rng = np.random.default_rng(0)
    # screen-space inputs as a rasterizer produces them: a smooth, slightly warped uv grid
    # (neighbouring pixels read neighbouring texels) and the matching surface points
    side = int(np.ceil(np.sqrt(n)))
    gy, gx = np.meshgrid(np.linspace(0.05, 0.95, side), np.linspace(0.05, 0.95, side),
                         indexing="ij")
    gx = gx + 0.03 * np.sin(6 * gy)
    uv = np.stack([gx.ravel(), gy.ravel()], 1)[:n].astype(np.float32)
    xyz = np.stack([2 * uv[:, 0] - 1, 1 - 2 * uv[:, 1],
                    0.5 * np.cos(3 * uv[:, 0]) * np.cos(3 * uv[:, 1])], 1).astype(np.float32)
    expr_map = rng.uniform(-1, 1, (256, 256, 4)).astype(np.float32)
    w_out = rng.normal(size=(n, 3)).astype(np.float32)
    shapes = params.layer_shapes()

    # the shader's inputs, as a render hands them over (the parameters already live in Dr.Jit
    # and the rasterizer produced uv and xyz); torch's inputs are likewise made untimed
    p = mi.Point2f(uv[:, 0], uv[:, 1])
    pos = [mi.Float(xyz[:, k]) for k in range(3)]
    w_dr = [mi.Float(w_out[:, k]) for k in range(3)]
    dr.eval(p, pos, w_dr)

    def run_drjit():
        flat = mi.Float(params.flat_weights().detach().numpy())
        maps = [mi.TensorXf(params.uv_map.detach().numpy()),
                mi.TensorXf(params.uv_u.detach().numpy()),
                mi.TensorXf(params.uv_v.detach().numpy()), mi.TensorXf(expr_map)]
        for a in [flat] + maps:
            dr.enable_grad(a)
        dr.eval(flat, maps)
        scalars = weights_as_scalars(flat)  # the shader computes them when its weights change
        t0 = time.perf_counter()
        rgb = evaluate_drjit(p, pos, maps, flat, shapes, cfg, scalars)
        loss = dr.sum(rgb[0] * w_dr[0] + rgb[1] * w_dr[1] + rgb[2] * w_dr[2])
        dr.backward(loss)
        dr.eval(dr.grad(flat), [dr.grad(m) for m in maps])
        dr.sync_thread()
        return time.perf_counter() - t0

    tuv, txyz = torch.tensor(uv), torch.tensor(xyz)
    texpr, tw = torch.tensor(expr_map, requires_grad=True), torch.tensor(w_out)

    def run_torch():
        params.zero_grad(set_to_none=True)
        texpr.grad = None
        t0 = time.perf_counter()
        e = _bilinear_torch(texpr, tuv)
        rgb = evaluate_torch(params, tuv, txyz, e)
        (rgb * tw).sum().backward()
        return time.perf_counter() - t0

    for _ in range(3):  # the first calls compile kernels (cached on disk afterwards)
        run_drjit()
    run_torch()
    td = float(np.median([run_drjit() for _ in range(args.repeats)]))
    tt = float(np.median([run_torch() for _ in range(args.repeats)]))
    print(f"pixel decoder fwd+bwd (all parameter and map gradients), {n} points, {variant}, "
          f"threads: torch {torch.get_num_threads()}, Dr.Jit {dr.thread_count()}")
    print(f"  Dr.Jit  {td * 1000:8.1f} ms")
    print(f"  PyTorch {tt * 1000:8.1f} ms")
    print(f"  ratio (PyTorch / Dr.Jit): {tt / td:.1f}x")
    write_result(args.json, "pixel_decoder", f"PiCA pixel decoder fwd+bwd, {n} points "
                 "(Dr.Jit vs PyTorch)", td * 1000, tt * 1000, target=">= 10x", variant=variant)


if __name__ == "__main__":
    main()
