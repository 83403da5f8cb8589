"""Painting helpers shared by the procedural albedo (:mod:`pica_mi.synth.albedo`), the styles
(:mod:`pica_mi.synth.styles`) and the hair volume (:mod:`pica_mi.synth.hair`).

Everything works on flat arrays of texels: ``N`` texels, positions ``(N, 3)`` in mm, colours
``(N, 3)`` linear RGB, masks and weights ``(N,)``. Scalars broadcast wherever an array does.

* ramps and blends: :func:`smoothstep`, :func:`softplus`, :func:`gauss`, :func:`mix`;
* texel footprints (band limits against aliasing): :func:`texel_footprint`, :func:`resolved`;
* deterministic noise from a 64-bit lattice hash: :func:`hash_u64`, :func:`u01`,
  :class:`Noise` (value noise, fractal sums, round spots, periodic 2D noise);
* :func:`sphere_fit` (least squares).
"""
from __future__ import annotations

import numpy as np

__all__ = ["smoothstep", "softplus", "gauss", "mix", "resolved", "texel_footprint", "hash_u64",
           "u01", "Noise", "sphere_fit"]


# --------------------------------------------------------------------------------------------
# Ramps and blends
# --------------------------------------------------------------------------------------------
def smoothstep(e0, e1, x):
    """Hermite ramp of ``x`` from 0 at ``e0`` to 1 at ``e1`` (``e1 < e0`` ramps down), clamped
    to [0, 1]; same shape as ``x`` (edges broadcast)."""
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def softplus(x, k):
    """Smooth max(x, 0) with a knee of width ~``k``; same shape as ``x``."""
    return k * np.logaddexp(0.0, np.asarray(x) / k)


def gauss(d2):
    """``exp(-d2 / 2)`` of squared normalised distances ``d2`` (any shape)."""
    return np.exp(-0.5 * d2)


def mix(a, b, t):
    """Per-texel blend of colours ``a`` (N,3) towards ``b`` (N,3) or (3,) by ``t`` (N,)."""
    t = np.asarray(t)[..., None]
    return a + (b - a) * t


# --------------------------------------------------------------------------------------------
# Texel footprints
# --------------------------------------------------------------------------------------------
def resolved(scale: float, footprint) -> np.ndarray | float:
    """How much of a feature of size ``scale`` (mm) survives at a texel ``footprint`` (mm;
    ``(N,)``, a scalar or None): 1 = resolved, 0 = below the texel size. Shape of
    ``footprint`` (1.0 for None)."""
    if footprint is None:
        return 1.0
    return np.clip((scale / np.maximum(footprint, 1e-6) - 0.5) / 1.0, 0.0, 1.0)


def texel_footprint(positions: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Approximate edge length (mm) of every texel on the surface, from neighbour distances.

    ``positions`` ``(S, S, 3)`` mm, ``valid`` ``(S, S) bool``; returns ``(S, S)`` in
    ``[0.05, 20]`` (the median edge where a texel has no valid neighbour or sits at a seam)."""
    S = valid.shape[0]
    fp = np.full((S, S), np.nan)
    dr = np.full((S, S), np.nan)
    dc = np.full((S, S), np.nan)
    both = valid[1:, :] & valid[:-1, :]
    d = np.linalg.norm(positions[1:, :] - positions[:-1, :], axis=-1)
    dr[:-1][both] = d[both]
    both = valid[:, 1:] & valid[:, :-1]
    d = np.linalg.norm(positions[:, 1:] - positions[:, :-1], axis=-1)
    dc[:, :-1][both] = d[both]
    with np.errstate(all="ignore"):
        fp = np.fmax(dr, dc)
    vals = fp[valid & np.isfinite(fp)]
    med = float(np.median(vals)) if vals.size else 1.0
    # Seams make neighbour texels far apart in 3D: ignore jumps, use the median there.
    bad = ~np.isfinite(fp) | (fp > 4.0 * med)
    fp[bad] = med
    return np.clip(fp, 0.05, 20.0)


# --------------------------------------------------------------------------------------------
# Noise (3D value noise on an integer lattice with a 64-bit hash)
# --------------------------------------------------------------------------------------------
_P1 = np.uint64(0x9E3779B97F4A7C15)
_P2 = np.uint64(0xC2B2AE3D27D4EB4F)
_P3 = np.uint64(0x165667B19E3779F9)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def hash_u64(ix, iy, iz, seed: int) -> np.ndarray:
    """``uint64`` hash of integer lattice points ``(ix, iy, iz)`` (each ``(N,)``) and ``seed``:
    ``(N,)``."""
    with np.errstate(over="ignore"):
        h = (ix.astype(np.uint64) * _P1) ^ (iy.astype(np.uint64) * _P2) ^ (
            iz.astype(np.uint64) * _P3) ^ np.uint64(seed)
        h ^= h >> np.uint64(30)
        h *= _M1
        h ^= h >> np.uint64(27)
        h *= _M2
        h ^= h >> np.uint64(31)
    return h


def u01(h: np.ndarray, shift: int = 11, bits: int = 53) -> np.ndarray:
    """Uniform [0, 1) float from ``bits`` bits of ``h`` starting at ``shift``; shape of ``h``."""
    mask = np.uint64((1 << bits) - 1)
    return ((h >> np.uint64(shift)) & mask).astype(np.float64) * (1.0 / (1 << bits))


class Noise:
    """Deterministic 3D noise fields evaluated at arbitrary points (mm).

    ``offsets`` ``(K, 3)``: random lattice shifts, one per layer (modulo ``K``); ``seed``: the
    hash seed. Every method takes ``N`` points and returns ``(N,)``; ``layer`` picks an
    independent field."""

    def __init__(self, offsets: np.ndarray, seed: int):
        self.offsets = offsets
        self.seed = seed

    def value(self, q: np.ndarray, layer: int) -> np.ndarray:
        """Value noise at lattice coordinates ``q`` (N, 3): smooth, in [0, 1], mean 0.5."""
        q = q + self.offsets[layer % len(self.offsets)]
        i = np.floor(q)
        f = q - i
        i = i.astype(np.int64).astype(np.uint64)  # two's complement wrap for negatives
        u = f * f * f * (f * (f * 6.0 - 15.0) + 10.0)
        seed = np.uint64((self.seed + 0x632BE59BD9B4E019 * (layer + 1)) & 0xFFFFFFFFFFFFFFFF)
        with np.errstate(over="ignore"):
            hx0 = i[:, 0] * _P1
            hx1 = hx0 + _P1
            hy0 = (i[:, 1] * _P2) ^ seed
            hy1 = ((i[:, 1] + np.uint64(1)) * _P2) ^ seed
            hz0 = i[:, 2] * _P3
            hz1 = hz0 + _P3

            def corner(hx, hy, hz):
                h = hx ^ hy ^ hz
                h ^= h >> np.uint64(32)
                h *= _M1
                h ^= h >> np.uint64(29)
                h *= _M2
                h ^= h >> np.uint64(32)
                return (h >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))

            ux, uy, uz = u[:, 0], u[:, 1], u[:, 2]
            out = None
            for hz, wz in ((hz0, 1.0 - uz), (hz1, uz)):
                c00 = corner(hx0, hy0, hz)
                c10 = corner(hx1, hy0, hz)
                c01 = corner(hx0, hy1, hz)
                c11 = corner(hx1, hy1, hz)
                y0 = c00 + (c10 - c00) * ux
                y1 = c01 + (c11 - c01) * ux
                plane = (y0 + (y1 - y0) * uy) * wz
                out = plane if out is None else out + plane
        return out

    def fbm(self, p: np.ndarray, scale: float, octaves: int, layer: int,
            footprint: np.ndarray | float | None = None) -> np.ndarray:
        """Fractal sum of value noise (feature size ``scale`` mm), roughly in [-1, 1].

        Octaves whose feature size is below the texel ``footprint`` (mm) fade out (a cheap
        band limit, so that the texture does not alias)."""
        total = np.zeros(p.shape[0])
        norm = 0.0
        amp = 1.0
        s = scale
        for o in range(octaves):
            a = amp * resolved(s, footprint)
            total += a * (2.0 * self.value(p / s, layer * 8 + o) - 1.0)
            norm += amp
            amp *= 0.5
            s *= 0.5
        return total / norm * 1.6

    def spots(self, p: np.ndarray, cell: float, prob: float, rmin: float, rmax: float,
              layer: int, footprint: np.ndarray | float | None = None) -> np.ndarray:
        """Random round spots: about ``prob`` of the lattice cells (edge ``cell`` mm) hold one
        spot of radius in ``[rmin, rmax]`` mm. Returns coverage in [0, 1]: a smooth disc, widened
        to the texel footprint with its strength scaled down by the area ratio."""
        q = p / cell + self.offsets[layer % len(self.offsets)]
        i = np.floor(q)
        f = q - i
        i = i.astype(np.int64)
        seed = (self.seed + 0x2545F4914F6CDD1D * (layer + 1)) & 0xFFFFFFFFFFFFFFFF
        h = hash_u64(i[:, 0], i[:, 1], i[:, 2], seed)
        present = u01(h, 0, 10) < prob
        r = (rmin + (rmax - rmin) * u01(h, 10, 10)) / cell
        # Centres jittered within [r, 1 - r] so that a spot never leaves its cell.
        c = np.stack([u01(h, 20, 12), u01(h, 32, 12), u01(h, 44, 12)], axis=1)
        c = r[:, None] + (1.0 - 2.0 * r[:, None]) * c
        d = np.linalg.norm(f - c, axis=1)  # in cells
        if footprint is not None:
            fp = np.asarray(footprint) / cell * 0.5
            r_eff = np.maximum(r, fp)
            gain = (r / r_eff) ** 2
        else:
            r_eff, gain = r, 1.0
        cov = smoothstep(1.0, 0.6, d / r_eff) * gain
        return np.where(present, cov, 0.0)

    def periodic(self, a: np.ndarray, b: np.ndarray, period: int, layer: int) -> np.ndarray:
        """2D value noise in (a, b) (each ``(N,)``), periodic in ``a`` with the integer
        ``period``; in [0, 1]."""
        seed = (self.seed + 0x9E3779B97F4A7C15 * (layer + 3)) & 0xFFFFFFFFFFFFFFFF
        off = self.offsets[layer % len(self.offsets)]
        b = b + off[1]
        ia = np.floor(a)
        ib = np.floor(b)
        fa, fb = a - ia, b - ib
        ia, ib = ia.astype(np.int64), ib.astype(np.int64)
        ua = fa * fa * (3 - 2 * fa)
        ub = fb * fb * (3 - 2 * fb)
        out = np.zeros(a.shape[0])
        z = np.zeros_like(ia)
        for da in (0, 1):
            wa = ua if da else 1 - ua
            for db in (0, 1):
                wb = ub if db else 1 - ub
                h = hash_u64(np.mod(ia + da, period), ib + db, z, seed)
                out += wa * wb * u01(h)
        return out


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------
def sphere_fit(p: np.ndarray):
    """Least-squares sphere through the points ``p`` (N, 3): ``(centre (3,), radius)``."""
    a = np.c_[2.0 * p, np.ones(len(p))]
    b = (p * p).sum(1)
    x, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = x[:3]
    r = float(np.sqrt(max(x[3] + c @ c, 1e-12)))
    return c, r
