"""PVA's pixel-aligned field, forward + backward throughput: inside the ``pica_volume``
Mitsuba integrator (torch inputs bridged once per render with ``dr.wrap``, the replay
backward with the fused field adjoint) versus the plain PyTorch implementation of the same
field and renderer (``pica_mi.volume.reference_torch``: one batched ``grid_sample`` over all
views), eager and compiled with ``torch.compile`` (inductor), same rays, samples, sizes and
CPU. The ratio is against the faster of the two. The radiance network is 32 wide by default,
the width every PVA result uses (``--hidden``; ``--config paper`` is the paper's 8 x 256).

One step renders ``--rays`` pixels of a target view (PVA trains on 4 images x 256 rays) with
``--samples`` samples each, from ``--views`` conditioning feature maps, and back-propagates a
photometric loss into the field's weights, the feature maps, the background and the colour
correction.

Usage: python benchmarks/pva_field.py [--config small|paper] [--rays 1024] [--samples 128]
                                      [--repeats 5] [--threads N] [--json PATH]
Prints ray samples per second of both, their ratio and the forward / backward shares.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _result import sync, write_result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", choices=["small", "paper"], default="small")
    ap.add_argument("--rays", type=int, default=1024)
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--hidden", type=int, nargs="+", default=[32, 32],
                    help="radiance network widths (small config; default 32 32)")
    ap.add_argument("--no-compile", action="store_true", help="leave torch.compile out")
    ap.add_argument("--feature-size", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0,
                    help="threads of both Dr.Jit and PyTorch (default: as they start, all cores)")
    ap.add_argument("--json", default=None, help="also write the result here")
    args = ap.parse_args()

    import drjit as dr
    import torch

    import pica_mi

    variant = pica_mi.set_variant()
    if args.threads:
        dr.set_thread_count(args.threads)
        torch.set_num_threads(args.threads)
    from pica_mi.capture.camera import Camera
    from pica_mi.volume.cameras import camera_rays
    from pica_mi.volume.config import PixelAlignedFieldConfig, VolumeConfig
    from pica_mi.volume.pixel_aligned import PixelAlignedField, PixelAlignedParams
    from pica_mi.volume.reference_torch import pixel_aligned_field_torch, render_rays_torch
    from pica_mi.volume.pixel_aligned import pixel_aligned_inputs
    from pica_mi.volume.renderer import VolumeRenderer
    from pica_mi.volume.sampling import jitter_numpy

    torch.manual_seed(0)
    base = PixelAlignedFieldConfig.paper() if args.config == "paper" else PixelAlignedFieldConfig.small()
    import dataclasses

    cfg = dataclasses.replace(base, n_views=args.views)
    if args.config == "small":
        cfg = dataclasses.replace(cfg, hidden=tuple(args.hidden))
    volume = VolumeConfig(n_samples=args.samples)
    size = 128

    def camera(name, yaw):
        eye = 600.0 * np.array([np.sin(yaw), 0.1, np.cos(yaw)])
        return Camera.look_at(name, eye, [0, 0, 0], [0, 1, 0], 34.0, size, size)

    target = camera("target", 0.25)
    conds = [camera(f"c{i}", -0.6 + 1.2 * i / max(1, args.views - 1)) for i in range(args.views)]
    pose = np.eye(4)[:3]
    params = PixelAlignedParams(cfg)
    with torch.no_grad():
        params.radiance.layers[-1].bias.copy_(torch.tensor([0.0, 0.0, 0.0, 1.0]))
    dev = pica_mi.device()
    params.to(dev)
    fs = args.feature_size

    def leaf(t):
        return t.to(dev).requires_grad_()

    features = leaf(torch.randn(args.views, cfg.feature_channels, fs, fs))
    background = leaf(torch.rand(size, size, 3))
    gain, bias = leaf(torch.ones(3)), leaf(torch.zeros(3))
    # one ray per cell of a grid over the image, like PVA's 16 x 16 grid per training image
    rng = np.random.default_rng(0)
    pixels = np.sort(rng.choice(size * size, args.rays, replace=False))
    target_rgb = torch.rand(args.rays, 3).to(dev)
    leaves = list(params.parameters()) + [features, background, gain, bias]

    renderer = VolumeRenderer(lambda: PixelAlignedField(cfg), volume, target)

    def step_ours():
        for t in leaves:
            t.grad = None
        sync()
        t0 = time.perf_counter()
        diff, const = pixel_aligned_inputs(params, features, conds, pose, volume)
        img = renderer.render(target, pose, diff, const, background, gain, bias, pixels=pixels,
                              seed=1)
        loss = ((img[:, 0, :3] - target_rgb) ** 2).sum()
        sync()
        t1 = time.perf_counter()
        loss.backward()
        sync()
        t2 = time.perf_counter()
        return t1 - t0, t2 - t1

    _, const = pixel_aligned_inputs(params, features, conds, pose, volume)
    proj = torch.tensor(const["projections"], device=dev).reshape(args.views, 3, 4)
    codes = torch.tensor(const["camera_codes"], device=dev).reshape(args.views, 7)
    o, d = camera_rays(target, pose, volume, pixels)
    o = torch.tensor(o, dtype=torch.float32, device=dev)
    d = torch.tensor(d, dtype=torch.float32, device=dev)
    u = torch.tensor(jitter_numpy(pixels, args.samples, 1), device=dev)

    pix = torch.as_tensor(pixels.astype(np.int64), device=dev)

    def loss_torch(features, background, gain, bias):
        out = render_rays_torch(
            lambda x, dd: pixel_aligned_field_torch(params, x, dd, features, proj, codes),
            o, d, u, background.reshape(-1, 3)[pix], gain, bias)
        return ((out[:, :3] - target_rgb) ** 2).sum()

    def timed(fn):
        def step():
            for t in leaves:
                t.grad = None
            sync()
            t0 = time.perf_counter()
            loss = fn(features, background, gain, bias)
            sync()
            t1 = time.perf_counter()
            loss.backward()
            sync()
            t2 = time.perf_counter()
            return t1 - t0, t2 - t1
        return step

    step_eager = timed(loss_torch)
    t0 = time.perf_counter()
    for _ in range(3):  # the first calls compile the kernels (cached on disk afterwards)
        step_ours()
    first_ours = time.perf_counter() - t0
    step_eager()
    step_compiled = first_compiled = None
    if not args.no_compile:
        step_compiled = timed(torch.compile(loss_torch, dynamic=False))
        t0 = time.perf_counter()
        step_compiled()
        step_compiled()
        first_compiled = time.perf_counter() - t0
    load = os.getloadavg()[0]
    ours = np.median([step_ours() for _ in range(args.repeats)], axis=0)
    eager = np.median([step_eager() for _ in range(args.repeats)], axis=0)
    compiled = None if step_compiled is None else \
        np.median([step_compiled() for _ in range(args.repeats)], axis=0)
    ref = eager if compiled is None or eager.sum() <= compiled.sum() else compiled
    best = "eager" if ref is eager else "compiled"
    n = args.rays * args.samples
    t_ours, t_ref = float(ours.sum()), float(ref.sum())
    sps_ours, sps_ref = n / t_ours, n / t_ref
    print(f"PVA pixel-aligned field ({args.config}: {cfg.n_weights} weights, {args.views} views "
          f"x {cfg.feature_channels} channels, {cfg.aggregation}), {args.rays} rays x "
          f"{args.samples} samples, fwd+bwd, {variant}, threads: Dr.Jit {dr.thread_count()}, "
          f"torch {torch.get_num_threads()}; load average {load:.2f} on {os.cpu_count()} cores")
    print(f"  Mitsuba integrator {sps_ours / 1e6:7.3f} M samples/s  ({t_ours * 1000:7.1f} ms: "
          f"forward {ours[0] / t_ours:.0%}, backward {ours[1] / t_ours:.0%})")
    for label, r in (("PyTorch eager", eager), ("PyTorch compiled", compiled)):
        if r is not None:
            print(f"  {label:18s} {n / r.sum() / 1e6:7.3f} M samples/s  ({r.sum() * 1000:7.1f} "
                  f"ms: forward {r[0] / r.sum():.0%}, backward {r[1] / r.sum():.0%})")
    print(f"  ratio (ours / the best PyTorch, {best}): {sps_ours / sps_ref:.2f}x")
    print(f"  first calls: ours {first_ours:.1f} s (3 steps)"
          + (f", torch.compile {first_compiled:.1f} s (2 steps)" if first_compiled else ""))
    write_result(args.json, "pva_field",
                 f"PVA pixel-aligned field fwd+bwd in the Mitsuba integrator vs the best "
                 f"PyTorch ({best}), {args.rays} rays x {args.samples} samples "
                 f"({args.config}, hidden {list(cfg.hidden)})",
                 sps_ours, sps_ref, unit="samples/s", ratio=sps_ours / sps_ref, target=">= 2x",
                 variant=variant, config=args.config, hidden=list(cfg.hidden),
                 weights=cfg.n_weights,
                 forward_share=float(ours[0] / t_ours), backward_share=float(ours[1] / t_ours),
                 reference_forward_share=float(ref[0] / t_ref), load_average=load,
                 torch_eager_samples_per_s=float(n / eager.sum()),
                 torch_compiled_samples_per_s=None if compiled is None else
                 float(n / compiled.sum()),
                 first_calls_s={"ours_3_steps": first_ours,
                                "torch_compile_2_steps": first_compiled},
                 threads={"drjit": dr.thread_count(), "torch": torch.get_num_threads()})


if __name__ == "__main__":
    main()
