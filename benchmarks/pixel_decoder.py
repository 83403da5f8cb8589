"""PiCA's pixel decoder, forward + backward over N shading points: the Dr.Jit network that the
``pica_pixel_decoder`` shader runs versus the same network in PyTorch, eager and compiled
(``torch.compile``, inductor), same inputs, same machine, same process.

Usage: python benchmarks/pixel_decoder.py [--points 65536 1000000] [--repeats 5]
Prints, per size, the median times and the ratio against the faster PyTorch (the reference a
speed claim is made against); 65,536 points is what a training step shades (a 128 x 128 frame
with 2 x 2 subpixels). ``--json`` writes one record per size. The Dr.Jit step is also timed
as a frozen function (``dr.freeze``: recorded once, replayed without Python tracing;
``drjit_frozen_ms``, ``ratio_frozen``), which shows how much of a call is tracing overhead;
the fit itself does not freeze its render yet, so ``ours`` is the plain call.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
from _result import result_record, sync


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, nargs="+", default=[65_536, 1_000_000])
    ap.add_argument("--no-compile", action="store_true",
                    help="leave torch.compile out (it needs a C++ compiler)")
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

    from pica_mi.pica.pixel_decoder import PixelDecoderConfig, PixelDecoderParams

    torch.manual_seed(0)
    cfg = PixelDecoderConfig()
    params = PixelDecoderParams(cfg).to(pica_mi.device())
    records = []
    for n in args.points:
        records.append(_measure(n, args, params, cfg, variant))
    if args.json:
        from pathlib import Path

        Path(args.json).write_text(json.dumps(records if len(records) > 1 else records[0],
                                              indent=1))


def _measure(n, args, params, cfg, variant) -> dict:
    import drjit as dr
    import mitsuba as mi
    import torch

    import pica_mi
    from pica_mi.drjit_util import weights_as_scalars
    from pica_mi.pica.pixel_decoder import _bilinear_torch, evaluate_drjit, evaluate_torch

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

    def step(p, pos, maps, flat, scalars, w_dr):
        rgb = evaluate_drjit(p, pos, maps, flat, shapes, cfg, scalars)
        loss = dr.sum(rgb[0] * w_dr[0] + rgb[1] * w_dr[1] + rgb[2] * w_dr[2])
        dr.backward(loss)
        return dr.grad(flat), [dr.grad(m) for m in maps]

    # the same step as a frozen function: traced once, then replayed without Python tracing
    frozen_step = dr.freeze(step)

    def run_drjit(fn=step):
        flat = mi.Float(params.flat_weights().detach().cpu().numpy())
        maps = [mi.TensorXf(params.uv_map.detach().cpu().numpy()),
                mi.TensorXf(params.uv_u.detach().cpu().numpy()),
                mi.TensorXf(params.uv_v.detach().cpu().numpy()), mi.TensorXf(expr_map)]
        for a in [flat] + maps:
            dr.enable_grad(a)
        dr.eval(flat, maps)
        scalars = weights_as_scalars(flat)  # the shader computes them when its weights change
        sync()
        t0 = time.perf_counter()
        grads = fn(p, pos, maps, flat, scalars, w_dr)
        dr.eval(grads)
        sync()
        return time.perf_counter() - t0

    dev = pica_mi.device()
    tuv, txyz = torch.tensor(uv, device=dev), torch.tensor(xyz, device=dev)
    texpr = torch.tensor(expr_map, requires_grad=True, device=dev)
    tw = torch.tensor(w_out, device=dev)

    def forward_torch(tuv, txyz, texpr, tw):
        e = _bilinear_torch(texpr, tuv)
        return (evaluate_torch(params, tuv, txyz, e) * tw).sum()

    def timed(fn):
        def run():
            params.zero_grad(set_to_none=True)
            texpr.grad = None
            sync()
            t0 = time.perf_counter()
            fn(tuv, txyz, texpr, tw).backward()
            sync()
            return time.perf_counter() - t0
        return run

    t0 = time.perf_counter()
    for _ in range(3):  # the first calls compile kernels (cached on disk afterwards)
        run_drjit()
    compile_drjit = time.perf_counter() - t0
    eager = timed(forward_torch)
    eager()
    td = float(np.median([run_drjit() for _ in range(args.repeats)]))
    for _ in range(3):   # the first calls record the frozen function
        run_drjit(frozen_step)
    tf = float(np.median([run_drjit(frozen_step) for _ in range(args.repeats)]))
    te = float(np.median([eager() for _ in range(args.repeats)]))
    tc = compile_torch = None
    if not args.no_compile:
        compiled = timed(torch.compile(forward_torch, dynamic=False))
        t0 = time.perf_counter()
        compiled()
        compiled()
        compile_torch = time.perf_counter() - t0
        tc = float(np.median([compiled() for _ in range(args.repeats)]))
    best = min(t for t in (te, tc) if t is not None)
    print(f"pixel decoder fwd+bwd (all parameter and map gradients), {n} points, {variant}, "
          f"threads: torch {torch.get_num_threads()}, Dr.Jit {dr.thread_count()}")
    print(f"  Dr.Jit          {td * 1000:8.1f} ms   ({n / td / 1e6:.1f} M points/s)")
    print(f"  Dr.Jit frozen   {tf * 1000:8.1f} ms   (dr.freeze: no Python tracing per call)")
    print(f"  PyTorch eager   {te * 1000:8.1f} ms   ({te / td:.1f}x)")
    if tc is not None:
        print(f"  PyTorch compile {tc * 1000:8.1f} ms   ({tc / td:.1f}x)")
    print(f"  first calls: Dr.Jit {compile_drjit:.1f} s (3 calls)"
          + (f", torch.compile {compile_torch:.1f} s (2 calls)" if compile_torch else ""))
    return result_record(
        "pixel_decoder", f"PiCA pixel decoder fwd+bwd, {n} points (Dr.Jit vs the best "
        f"PyTorch: {'compiled' if best == tc else 'eager'})", td * 1000, best * 1000,
        target=">= 8x at 65,536 points, >= 10x at 1M", variant=variant, points=n,
        torch_eager_ms=te * 1000, torch_compiled_ms=None if tc is None else tc * 1000,
        drjit_frozen_ms=tf * 1000, ratio_frozen=best / tf,
        first_calls_s={"drjit_3_calls": compile_drjit, "torch_compile_2_calls": compile_torch},
        threads={"torch": torch.get_num_threads(), "drjit": dr.thread_count()})


if __name__ == "__main__":
    main()
