"""PiCA's geometric smoothness term L_S (supplemental B.2).

    L_S = lambda_g [ ||D_x G||^2 + ||D_y G||^2 ] + lambda_l || W_L L (S(G) - V_mu) ||^2

D_x, D_y are finite differences of the position map G; L is the cotangent Laplacian of the
coarse neutral mesh (libigl's ``cotmatrix``); W_L weights hair and mouth vertices 1.25 and
the rest 0.25; V_mu is a moving average of S(G) (lambda_mu = 1e-4, no gradient), initialized
with the coarse neutral mesh. Norms are means of squares; positions are in metres here so
that the paper's lambdas weigh these terms against an image loss on [0, 1] colours.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

MM_PER_M = 1000.0


def cotangent_laplacian(vertices: np.ndarray, faces: np.ndarray) -> torch.Tensor:
    """(V, V) sparse cotangent Laplacian (libigl convention: negative semi-definite)."""
    import igl

    L = igl.cotmatrix(np.asarray(vertices, np.float64), np.asarray(faces, np.int64)).tocoo()
    idx = torch.tensor(np.stack([L.row, L.col]), dtype=torch.long)
    return torch.sparse_coo_tensor(idx, torch.tensor(L.data, dtype=torch.float32), L.shape,
                                   check_invariants=True).coalesce()


class GeometricSmoothness(nn.Module):
    """neutral_mm (V, 3) coarse neutral mesh, faces (F, 3), region_weights (V,) = diag(W_L)."""

    def __init__(self, neutral_mm: np.ndarray, faces: np.ndarray, region_weights: np.ndarray,
                 lambda_g: float = 1.0, lambda_l: float = 0.1, lambda_mu: float = 1e-4):
        super().__init__()
        v = np.asarray(neutral_mm, np.float64) / MM_PER_M
        self.register_buffer("laplacian", cotangent_laplacian(v, faces), persistent=False)
        self.register_buffer("v_mu", torch.tensor(v, dtype=torch.float32))
        self.register_buffer("w_l", torch.tensor(np.asarray(region_weights), dtype=torch.float32))
        self.lambda_g, self.lambda_l, self.lambda_mu = lambda_g, lambda_l, lambda_mu

    def gradient_term(self, G_mm: torch.Tensor) -> torch.Tensor:
        """G_mm (B, 3, w, w) -> lambda_g (mean D_x^2 + mean D_y^2)."""
        G = G_mm / MM_PER_M
        dx = G[..., :, 1:] - G[..., :, :-1]
        dy = G[..., 1:, :] - G[..., :-1, :]
        return self.lambda_g * (dx.pow(2).mean() + dy.pow(2).mean())

    def laplacian_term(self, vertices_mm: torch.Tensor) -> torch.Tensor:
        """vertices_mm (B, V, 3) = S(G) -> lambda_l mean |W_L L (S(G) - V_mu)|^2."""
        d = vertices_mm / MM_PER_M - self.v_mu[None]
        B, V, _ = d.shape
        lap = torch.sparse.mm(self.laplacian, d.permute(1, 0, 2).reshape(V, B * 3))
        lap = lap.reshape(V, B, 3) * self.w_l[:, None, None]
        return self.lambda_l * lap.pow(2).mean()

    @torch.no_grad()
    def update_target(self, vertices_mm: torch.Tensor) -> None:
        """V_mu <- (1 - lambda_mu) V_mu + lambda_mu mean_b S(G_b)   (eq. 3)."""
        self.v_mu.mul_(1 - self.lambda_mu).add_(self.lambda_mu * vertices_mm.mean(0) / MM_PER_M)
