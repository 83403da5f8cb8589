"""Dr.Jit helpers shared by the pixel decoder (:mod:`pica_mi.pica.pixel_decoder`) and the
volumetric fields (:mod:`pica_mi.volume`): weights as kernel parameters, lane reductions and
bilinear taps with hand-written gradients.

Everything here builds Dr.Jit arithmetic for the current Mitsuba variant and is safe inside
symbolic loops and calls, except :func:`weights_as_scalars`, which reads an array back.
"""
from __future__ import annotations

__all__ = ["reduce_mode", "reduce_lanes", "weights_as_scalars", "weights_as_ad_scalars",
           "BilinearTaps"]


def reduce_mode():
    """How weight gradients summed over every lane are scatter-added: per-thread copies
    (``Expand``) beat atomics by far on the CPU; other backends use their default."""
    import drjit as dr
    import mitsuba as mi

    return dr.ReduceMode.Expand if mi.variant().startswith("llvm") else dr.ReduceMode.Auto


def reduce_lanes(acc: list):
    """(len(acc),) Float: each per-lane accumulator (width-n Floats) summed over its lanes,
    moved as 4-vectors (a quarter of the scatter operations) with :func:`reduce_mode`."""
    import drjit as dr
    import mitsuba as mi

    P = len(acc)
    n = dr.width(acc[0]) if acc else 0
    packets = (P + 3) // 4
    padded = list(acc) + [dr.zeros(mi.Float, n)] * (4 * packets - P)
    total = dr.zeros(mi.Float, 4 * packets)
    zero, mode = dr.zeros(mi.UInt32, n), reduce_mode()
    for k in range(packets):
        dr.scatter_add(total, mi.Vector4f(*padded[4 * k:4 * k + 4]), zero + k, mode=mode)
    return total if 4 * packets == P else dr.gather(mi.Float, total, dr.arange(mi.UInt32, P))


def weights_as_scalars(flat) -> list:
    """The (P,) weights as P opaque width-1 Floats, without AD.

    Opaque, so that new weights (every training step) reuse the compiled kernel instead of
    being baked into it as literals. Reads the array back: call it outside symbolic calls and
    loops (shaders and fields call it when their parameters change).
    """
    import drjit as dr
    import mitsuba as mi

    return [dr.opaque(mi.Float, float(v)) for v in dr.detach(flat).numpy()]


def weights_as_ad_scalars(flat) -> list:
    """The (P,) weights as P width-1 Floats gathered from ``flat`` with AD attached (the
    generic path: Dr.Jit's AD reduces their gradients)."""
    import drjit as dr
    import mitsuba as mi

    n = dr.width(flat)
    return [dr.gather(mi.Float, flat, k) for k in range(n)]


def _vector_type(channels: int):
    import mitsuba as mi

    return {2: mi.Array2f, 3: mi.Array3f, 4: mi.Array4f}[channels]


class BilinearTaps:
    """The corner texels and weights of a bilinear lookup, in texel coordinates.

    One convention for every map: texel ``k``'s centre sits at coordinate ``k`` (OpenCV's
    pixel centres); outside ``[0, res - 1]`` the border texel repeats (clamp, as Dr.Jit's
    ``Clamp`` textures and ``grid_sample(padding_mode="border")``). A map is stored flat,
    channels last: 2D ``(..., H, W, C)`` looked up at ``(x, y)`` with ``res = (W, H)``, or 1D
    ``(L, C)`` at ``(x,)`` with ``res = (L,)``; ``offset`` (a texel count) selects one of
    several maps stacked in one array (view ``v`` of ``(n, H, W, C)``: ``v * H * W``).
    A texture coordinate ``u`` in [0, 1] (texel centres at ``(k + 0.5) / res``) is
    ``x = u * res - 0.5``.

    Channels move as 2-, 3- or 4-vectors where they can (one gather per corner and packet
    instead of one per channel).
    """

    def __init__(self, coords, res, channels: int, offset: int = 0):
        import drjit as dr
        import mitsuba as mi

        self.res = tuple(int(r) for r in res)
        self.channels = int(channels)
        if len(coords) != len(self.res):
            raise ValueError(f"{len(coords)} coordinates for a {len(self.res)}D map")
        idx, self.frac = [], []
        for x, r in zip(coords, self.res):
            x = dr.clip(x, -1.0, float(r))   # same value (the border repeats); safe int cast
            x0 = dr.floor(x)
            i0 = mi.Int32(x0)
            self.frac.append(x - x0)
            idx.append((mi.UInt32(dr.clip(i0, 0, r - 1)), mi.UInt32(dr.clip(i0 + 1, 0, r - 1))))
        if len(self.res) == 2:
            (xa, xb), (ya, yb) = idx
            fx, fy = self.frac
            W = self.res[0]
            rows = (ya * W + offset, yb * W + offset) if offset else (ya * W, yb * W)
            self.texels = [rows[0] + xa, rows[0] + xb, rows[1] + xa, rows[1] + xb]
            self.weights = [(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy]
        else:
            (xa, xb), = idx
            fx, = self.frac
            self.texels = [xa + offset, xb + offset] if offset else [xa, xb]
            self.weights = [1 - fx, fx]
        C = self.channels
        if C in (2, 3):
            self._packets = [(C, 1, 0)]                       # (size, stride, first)
        elif C % 4 == 0:
            self._packets = [(4, C // 4, k) for k in range(C // 4)]
        else:
            self._packets = [(1, C, k) for k in range(C)]

    def _read(self, source, texel, active) -> list:
        import drjit as dr
        import mitsuba as mi

        out = []
        for size, stride, first in self._packets:
            index = texel if stride == 1 else texel * stride + first
            if size == 1:
                out.append(dr.gather(mi.Float, source, index, active))
            else:
                v = dr.gather(_vector_type(size), source, index, active)
                out.extend(v[k] for k in range(size))
        return out

    def corners(self, source, active=True) -> list:
        """Per corner, the C channel values (lists of Floats) of the flat array ``source``."""
        return [self._read(source, t, active) for t in self.texels]

    def value(self, corners) -> list:
        """The C interpolated channels (Floats) from :meth:`corners`."""
        import drjit as dr

        out = []
        for k in range(self.channels):
            acc = corners[0][k] * self.weights[0]
            for c, w in zip(corners[1:], self.weights[1:]):
                acc = dr.fma(c[k], w, acc)
            out.append(acc)
        return out

    def sample(self, source, active=True) -> list:
        """The C interpolated channels of ``source`` at the taps."""
        return self.value(self.corners(source, active))

    def scatter_grad(self, target, grad: list, active=True, mode=None) -> None:
        """Add the bilinear share of ``grad`` (C Floats) to each corner texel of the flat
        array ``target`` (``mode``: a ``dr.ReduceMode``, default Dr.Jit's)."""
        import drjit as dr
        import mitsuba as mi

        mode = dr.ReduceMode.Auto if mode is None else mode
        for t, w in zip(self.texels, self.weights):
            pos = 0
            for size, stride, first in self._packets:
                index = t if stride == 1 else t * stride + first
                if size == 1:
                    dr.scatter_add(target, grad[pos] * w, index, active, mode=mode)
                else:
                    value = _vector_type(size)(*[g * w for g in grad[pos:pos + size]])
                    dr.scatter_add(target, value, index, active, mode=mode)
                pos += size

    def coord_grad(self, corners, grad: list) -> list:
        """d(sum_k grad_k value_k) / d(coordinate), one Float per coordinate (texel units)."""
        dots = [sum(g * c[k] for k, g in enumerate(grad)) for c in corners]
        if len(self.res) == 1:
            return [dots[1] - dots[0]]
        fx, fy = self.frac
        d00, d10, d01, d11 = dots
        return [(1 - fy) * (d10 - d00) + fy * (d11 - d01),
                (1 - fx) * (d01 - d00) + fx * (d11 - d10)]
