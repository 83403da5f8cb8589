"""HFA-GP's personalized basis in the prior's W+ space.

A frame's latent is ``w = Q alpha + delta``: ``alpha`` (K,) comes from a driver's encoder,
``Q`` (D, K) is the orthonormalised basis and ``delta`` (D,) the person's offset, with
``D = num_ws * latent_dim``. ``Q`` is the Q factor of the reduced QR decomposition of the
raw basis ``B^T`` (B: (K, D), the trained parameter), taken again at every forward pass
(as the paper re-orthonormalises at every step), with the signs fixed so that ``R`` has a
positive diagonal: the factorisation is then unique and differentiable.

Two initialisations (:func:`basis_from_inversions`, :func:`random_basis`):

* from inversions (the paper's idea): ``K`` frames of the video inverted into W+ with the
  generator frozen; ``delta`` is their mean and ``B`` spans their deviations from it
  (``K - 1`` directions; one Gaussian direction completes the rank), so every inverted
  frame is a point of the initial subspace;
* random (the public code's): ``B`` Gaussian, ``delta`` the generator's mean latent.
"""
from __future__ import annotations

import torch
from torch import nn

__all__ = ["PersonalBasis", "orthonormal_basis", "basis_from_inversions", "random_basis"]


def orthonormal_basis(raw: torch.Tensor) -> torch.Tensor:
    """(D, K) orthonormal columns spanning the rows of ``raw`` (K, D), K <= D: the reduced QR
    factor of ``raw^T`` with a positive diagonal of R."""
    q, r = torch.linalg.qr(raw.T, mode="reduced")
    sign = torch.sign(torch.diagonal(r))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    return q * sign[None, :]


class PersonalBasis(nn.Module):
    """``w = Q alpha + delta`` (module docstring).

    Args:
        num_ws, latent_dim: the prior's W+ shape.
        k: the number of basis vectors, K <= num_ws * latent_dim.
    """

    def __init__(self, num_ws: int, latent_dim: int, k: int):
        super().__init__()
        dim = num_ws * latent_dim
        if not 1 <= k <= dim:
            raise ValueError(f"basis size K must be in [1, {dim}] (num_ws x latent_dim), got {k}")
        self.num_ws, self.latent_dim, self.k = int(num_ws), int(latent_dim), int(k)
        self.raw = nn.Parameter(torch.randn(k, dim) / dim ** 0.5)
        self.delta = nn.Parameter(torch.zeros(dim))

    def q(self) -> torch.Tensor:
        """(D, K) the orthonormalised basis."""
        return orthonormal_basis(self.raw)

    def forward(self, alpha: torch.Tensor) -> torch.Tensor:
        """(N, K) coefficients -> (N, num_ws, latent_dim) W+ latents."""
        if alpha.ndim != 2 or alpha.shape[1] != self.k:
            raise ValueError(f"basis: alpha must be (N, {self.k}), got {tuple(alpha.shape)}")
        w = alpha @ self.q().T + self.delta
        return w.reshape(-1, self.num_ws, self.latent_dim)

    def coordinates(self, ws: torch.Tensor) -> torch.Tensor:
        """(N, K) the coefficients of the latents ``ws`` (N, num_ws, latent_dim) projected onto
        the basis (the alpha whose latent is nearest)."""
        return (ws.reshape(len(ws), -1) - self.delta) @ self.q()

    @torch.no_grad()
    def set(self, raw: torch.Tensor, delta: torch.Tensor) -> None:
        self.raw.copy_(raw)
        self.delta.copy_(delta.reshape(-1))


def basis_from_inversions(ws: torch.Tensor, k: int, seed: int = 0) -> tuple:
    """``(raw (K, D), delta (D,))`` from ``ws`` (M, num_ws, latent_dim) inverted frames:
    ``delta`` their mean, the first rows of ``raw`` the deviations of the first
    ``min(M - 1, K)`` frames from it (M deviations from their mean span M - 1 directions),
    the remaining rows Gaussian directions of the deviations' mean length."""
    flat = ws.reshape(len(ws), -1).detach().float()
    delta = flat.mean(0)
    dev = flat - delta
    n_dev = min(len(flat) - 1, k)
    g = torch.Generator().manual_seed(seed)
    length = float(dev.norm(dim=1).mean()) if n_dev > 0 else 0.0
    fill = torch.randn(k - n_dev, flat.shape[1], generator=g) * \
        ((length or 1.0) / flat.shape[1] ** 0.5)
    return torch.cat([dev[:n_dev], fill]), delta


def random_basis(mean_ws: torch.Tensor, k: int, seed: int = 0, offset_std: float = 0.0
                 ) -> tuple:
    """``(raw (K, D), delta (D,))``: a Gaussian basis and the generator's mean latent
    ``mean_ws`` (num_ws, latent_dim), plus Gaussian noise of ``offset_std`` (a fresh
    generator's mean latent is 0 and so are its style maps: at ``w = 0`` neither gets a
    gradient, so a fit from scratch needs an offset away from 0, as a prior fit's latents
    start)."""
    dim = mean_ws.numel()
    g = torch.Generator().manual_seed(seed)
    raw = torch.randn(k, dim, generator=g) / dim ** 0.5
    delta = mean_ws.reshape(-1).detach().float() + offset_std * torch.randn(dim, generator=g)
    return raw, delta
