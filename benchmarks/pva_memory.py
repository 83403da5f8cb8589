"""Peak memory of one PVA training step (render ``--rays`` rays of the pixel-aligned field,
photometric loss, backward into weights, feature maps, background and colour correction) at
n_s = 64, 128, 256 samples per ray: the ``pica_volume`` integrator, whose replay backward keeps
no sample alive, next to the PyTorch reference, whose autograd keeps every sample's
activations, and the PyTorch reference with ``torch.utils.checkpoint`` over chunks of samples
(the field's activations recomputed in the backward pass: the fair peer of a replay backward).
The radiance network is 32 wide (``--hidden``), as in every PVA result.

Each measurement runs in a fresh process whose malloc returns every block above 16 KiB to the
system when it is freed (``CHILD_ENV``), so that its resident set follows its live memory:
after a warm-up step (which compiles the kernels) the peak resident set is reset
(``/proc/self/clear_refs``), and the step's peak RSS above the RSS before it is reported, with
Dr.Jit's own allocation watermark for ours. Under a CUDA
variant both run on the GPU (:func:`pica_mi.device`) and the figure compared is device memory:
PyTorch's peak allocation above the step's start, plus Dr.Jit's watermark for ours.

Usage: python benchmarks/pva_memory.py [--rays 1024] [--samples 64,128,256] [--json PATH]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from _result import write_result


def _status_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"{field} not in /proc/self/status")


KINDS = ("ours", "torch", "torch_checkpointed")
CHUNKS = 16
#: glibc's malloc serves every block above 16 KiB by mmap and unmaps it when freed, so the
#: resident set follows the live memory: without this, memory freed by the warm-up step stays
#: in the heap, the measured step reuses it, and its RSS barely grows (the checkpointed
#: reference then read 0.02 MB)
CHILD_ENV = {**os.environ, "MALLOC_MMAP_THRESHOLD_": "16384", "MALLOC_TRIM_THRESHOLD_": "0",
             "MALLOC_TOP_PAD_": "0"}


def child(kind: str, rays: int, samples: int, hidden: tuple) -> dict:
    sys.argv = [sys.argv[0], "--rays", str(rays), "--samples", str(samples)]
    import dataclasses

    import numpy as np
    import torch

    import pica_mi

    pica_mi.set_variant()
    import drjit as dr

    from pica_mi.capture.camera import Camera
    from pica_mi.volume.cameras import camera_rays
    from pica_mi.volume.config import PixelAlignedFieldConfig, VolumeConfig
    from pica_mi.volume.pixel_aligned import PixelAlignedField, PixelAlignedParams
    from pica_mi.volume.reference_torch import pixel_aligned_field_torch, render_rays_torch
    from pica_mi.volume.pixel_aligned import pixel_aligned_inputs
    from pica_mi.volume.renderer import VolumeRenderer
    from pica_mi.volume.sampling import jitter_numpy

    torch.manual_seed(0)
    cfg = dataclasses.replace(PixelAlignedFieldConfig.small(), hidden=tuple(hidden))
    volume = VolumeConfig(n_samples=samples)
    size = 128

    def camera(name, yaw):
        eye = 600.0 * np.array([np.sin(yaw), 0.1, np.cos(yaw)])
        return Camera.look_at(name, eye, [0, 0, 0], [0, 1, 0], 34.0, size, size)

    target, conds, pose = camera("t", 0.25), [camera("a", -0.6), camera("b", 0.6)], np.eye(4)[:3]
    dev = pica_mi.device()
    params = PixelAlignedParams(cfg).to(dev)

    def leaf(t):
        return t.to(dev).requires_grad_()

    features = leaf(torch.randn(2, cfg.feature_channels, 64, 64))
    background = leaf(torch.rand(size, size, 3))
    gain, bias = leaf(torch.ones(3)), leaf(torch.zeros(3))
    pixels = np.sort(np.random.default_rng(0).choice(size * size, rays, replace=False))
    goal = torch.rand(rays, 3).to(dev)

    if kind == "ours":
        renderer = VolumeRenderer(lambda: PixelAlignedField(cfg), volume, target)

        def step():
            diff, const = pixel_aligned_inputs(params, features, conds, pose, volume)
            img = renderer.render(target, pose, diff, const, background, gain, bias,
                                  pixels=pixels, seed=1)
            ((img[:, 0, :3] - goal) ** 2).sum().backward()
            dr.sync_thread()
    else:
        _, const = pixel_aligned_inputs(params, features, conds, pose, volume)
        proj = torch.tensor(const["projections"], device=dev).reshape(2, 3, 4)
        codes = torch.tensor(const["camera_codes"], device=dev).reshape(2, 7)
        o, d = camera_rays(target, pose, volume, pixels)
        o = torch.tensor(o, dtype=torch.float32, device=dev)
        d = torch.tensor(d, dtype=torch.float32, device=dev)
        u = torch.tensor(jitter_numpy(pixels, samples, 1), device=dev)
        pix = torch.as_tensor(pixels.astype(np.int64), device=dev)

        def field(x, dd):
            return pixel_aligned_field_torch(params, x, dd, features, proj, codes)

        def checkpointed(x, dd):
            from torch.utils.checkpoint import checkpoint

            parts = [checkpoint(field, xc, dc, use_reentrant=False)
                     for xc, dc in zip(x.chunk(CHUNKS), dd.chunk(CHUNKS))]
            return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])

        def step():
            out = render_rays_torch(field if kind == "torch" else checkpointed,
                                    o, d, u, background.reshape(-1, 3)[pix],
                                    gain, bias)
            ((out[:, :3] - goal) ** 2).sum().backward()

    cuda = dev.type == "cuda"
    step()  # compiles the kernels
    dr.flush_malloc_cache()
    dr.detail.malloc_clear_statistics()
    if cuda:
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats(dev)
        torch_base = torch.cuda.memory_allocated(dev)
    Path("/proc/self/clear_refs").write_text("5")
    base = _status_kb("VmRSS")
    step()
    peak = _status_kb("VmHWM")
    import mitsuba as mi

    backend = dr.JitBackend.CUDA if cuda else dr.JitBackend.LLVM
    watermark = dr.detail.malloc_watermark(backend) if kind == "ours" else 0
    row = {"kind": kind, "samples": samples, "rays": rays, "variant": mi.variant(),
           "baseline_mb": base / 1024, "step_peak_mb": (peak - base) / 1024,
           "drjit_watermark_mb": watermark / 2**20}
    if cuda:
        torch.cuda.synchronize()
        torch_peak = torch.cuda.max_memory_allocated(dev) - torch_base
        row["device_peak_mb"] = (torch_peak + watermark) / 2**20
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rays", type=int, default=1024)
    ap.add_argument("--samples", default="64,128,256")
    ap.add_argument("--json", default=None)
    ap.add_argument("--hidden", type=int, nargs="+", default=[32, 32])
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.rays, int(args.samples), args.hidden)))
        return

    rows = []
    for n in [int(v) for v in args.samples.split(",")]:
        for kind in KINDS:
            done = subprocess.run([sys.executable, __file__, "--child", kind, "--rays",
                                   str(args.rays), "--samples", str(n), "--hidden",
                                   *map(str, args.hidden)], check=False,
                                  capture_output=True, env=CHILD_ENV,
                                  text=True, timeout=1800)
            if done.returncode != 0:
                raise SystemExit(f"pva_memory: child {kind} n_s={n} failed:\n{done.stderr[-2000:]}")
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    print(f"PVA training step, {args.rays} rays, pixel-aligned field hidden {args.hidden}: peak "
          f"memory above the step's starting RSS (load average {os.getloadavg()[0]:.2f})")
    print("  n_s   ours RSS (Dr.Jit watermark)   PyTorch RSS   PyTorch checkpointed RSS")
    by = {(r["kind"], r["samples"]): r for r in rows}
    for n in sorted({r["samples"] for r in rows}):
        o, t, c = by[("ours", n)], by[("torch", n)], by[("torch_checkpointed", n)]
        print(f"  {n:4d}   {o['step_peak_mb']:7.1f} MB ({o['drjit_watermark_mb']:6.1f} MB)"
              f"        {t['step_peak_mb']:7.1f} MB   {c['step_peak_mb']:7.1f} MB")
    key, memory = ("device_peak_mb", "peak GPU memory") if "device_peak_mb" in rows[0] else \
        ("step_peak_mb", "peak memory")
    if key == "device_peak_mb":
        print("  GPU memory (PyTorch peak above the start + Dr.Jit watermark), MB: " + ", ".join(
            f"n_s={n}: ours {by[('ours', n)][key]:.1f}, PyTorch {by[('torch', n)][key]:.1f}, "
            f"checkpointed {by[('torch_checkpointed', n)][key]:.1f}"
            for n in sorted({r["samples"] for r in rows})))
    n_max = max(r["samples"] for r in rows)
    write_result(args.json, "pva_memory",
                 f"PVA training step {memory} at n_s={n_max}, {args.rays} rays (ours vs "
                 f"PyTorch with checkpointing)",
                 by[("ours", n_max)][key],
                 by[("torch_checkpointed", n_max)][key], unit="MB",
                 target="flat in n_s", rows=rows, hidden=args.hidden,
                 variant=rows[0]["variant"])


if __name__ == "__main__":
    main()
