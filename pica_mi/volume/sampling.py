"""Where a ray's samples lie: its span inside the volume cube [-1, 1]^3 and n_s stratified
samples over that span (PVA section 3.2, 4.1).

Sample i of a ray with span [t0, t1] sits at ``t_i = t0 + (i + u_i) (t1 - t0) / n_s`` with
``u_i = jitter(pixel, i, seed)`` in [0, 1) (or 1/2 without stratification), and its interval
is ``delta_i = t_{i+1} - t_i`` (``t1 - t_{n_s - 1}`` for the last one), in volume units.
The jitter is a hash of (pixel, sample, seed), so the backward replay, the PyTorch reference
and any later render with the same seed see exactly the same samples.
"""
from __future__ import annotations

import numpy as np


def seed_offset(seed: int):
    """The per-render part of the jitter hash as an opaque UInt32, so that a new seed (every
    training step) reuses the compiled kernels."""
    import drjit as dr
    import mitsuba as mi

    return dr.opaque(mi.UInt32, int(seed) * 65536 % 2**32)


def jitter_drjit(pixel, i, seed):
    """Float in [0, 1): TEA hash of the pixel index and ``i + 65536 seed``; ``seed`` an int or
    :func:`seed_offset`'s value."""
    import mitsuba as mi

    offset = seed_offset(seed) if isinstance(seed, int) else seed
    return mi.sample_tea_float32(mi.UInt32(pixel), mi.UInt32(i) + offset)


def jitter_numpy(pixels, n_samples: int, seed: int) -> np.ndarray:
    """(N, n_s) float32 values of :func:`jitter_drjit` (evaluated with Dr.Jit)."""
    import drjit as dr
    import mitsuba as mi

    pixels = np.asarray(pixels, dtype=np.uint32)
    p = np.repeat(pixels, n_samples)
    i = np.tile(np.arange(n_samples, dtype=np.uint32), len(pixels))
    u = jitter_drjit(mi.UInt32(p), mi.UInt32(i), seed)
    return np.asarray(dr.detach(u)).reshape(len(pixels), n_samples)


def box_span_drjit(o, d):
    """(t0, t1, hit) of rays ``o + t d`` (mi.Point3f / mi.Vector3f) in [-1, 1]^3, t0 >= 0."""
    import drjit as dr

    inv = dr.rcp(d)
    a, b = (-1.0 - o) * inv, (1.0 - o) * inv
    lo, hi = dr.minimum(a, b), dr.maximum(a, b)
    t0 = dr.maximum(dr.maximum(dr.maximum(lo.x, lo.y), lo.z), 0.0)
    t1 = dr.minimum(dr.minimum(hi.x, hi.y), hi.z)
    return t0, t1, t1 > t0


def box_span_torch(o, d):
    """o, d (N, 3) torch tensors -> t0 (N,), t1 (N,), hit (N,) bool."""
    import torch

    inv = 1.0 / d
    a, b = (-1.0 - o) * inv, (1.0 - o) * inv
    lo, hi = torch.minimum(a, b), torch.maximum(a, b)
    t0 = lo.max(1).values.clamp(min=0.0)
    t1 = hi.min(1).values
    return t0, t1, t1 > t0


def sample_positions_torch(t0, t1, u):
    """t0, t1 (N,), u (N, n_s) torch tensors -> t (N, n_s), delta (N, n_s)."""
    import torch

    n = u.shape[1]
    step = ((t1 - t0) / n)[:, None]
    i = torch.arange(n, dtype=u.dtype, device=u.device)[None]
    t = t0[:, None] + (i + u) * step
    t_next = torch.cat([t[:, 1:], t1[:, None]], 1)
    return t, t_next - t
