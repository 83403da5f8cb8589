"""NeRF's positional encoding phi (PVA eq. 2): R^3 -> R^{6 l}.

``phi(X) = [sin(2^k pi X), cos(2^k pi X)]`` for ``k = 0 .. l - 1``; per frequency the three
sines come first, then the three cosines. With ``include_input`` the point itself is
prepended (3 more features, as NeRF's code does; PVA's ``6 l`` leaves it out). The same
float32 products feed the sines in Dr.Jit and in PyTorch, so both agree to a few ulps.
"""
from __future__ import annotations

import math

import numpy as np
import torch


def frequencies(n_frequencies: int) -> list[float]:
    """float32 values of 2^k pi."""
    return [float(np.float32(2.0 ** k * math.pi)) for k in range(n_frequencies)]


def encoded_size(n_frequencies: int, include_input: bool = False, dims: int = 3) -> int:
    return 2 * dims * n_frequencies + (dims if include_input else 0)


def encode_drjit(x: list, n_frequencies: int, include_input: bool = False) -> list:
    """``x`` a list of Floats (one per dimension) -> the encoded features (list of Floats)."""
    import drjit as dr

    out = list(x) if include_input else []
    for f in frequencies(n_frequencies):
        sc = [dr.sincos(v * f) for v in x]
        out += [s for s, _ in sc] + [c for _, c in sc]
    return out


def encode_torch(x: torch.Tensor, n_frequencies: int, include_input: bool = False) -> torch.Tensor:
    """x (N, D) -> (N, 2 D l [+ D])."""
    parts = [x] if include_input else []
    for f in frequencies(n_frequencies):
        a = x * torch.tensor(f, dtype=x.dtype, device=x.device)
        parts += [torch.sin(a), torch.cos(a)]
    return torch.cat(parts, 1)
