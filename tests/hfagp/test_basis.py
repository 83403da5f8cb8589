"""The personalized basis ``w = Q alpha + delta``: Q orthonormal at any raw basis, its
gradients against finite differences, and both initialisations."""
from __future__ import annotations

import pytest
import torch


def test_q_is_orthonormal_with_a_positive_r_and_spans_the_raw_basis():
    from pica_mi.hfagp.basis import PersonalBasis

    torch.manual_seed(0)
    basis = PersonalBasis(num_ws=3, latent_dim=5, k=4)
    with torch.no_grad():
        basis.raw.mul_(7.0).add_(torch.randn_like(basis.raw))
    q = basis.q()
    assert q.shape == (15, 4)
    assert torch.allclose(q.T @ q, torch.eye(4), atol=1e-5)
    r = q.T @ basis.raw.T            # raw^T = Q R
    assert torch.allclose(q @ r, basis.raw.T, atol=1e-4)
    assert (torch.diagonal(r) > 0).all()
    ws = basis(torch.zeros(2, 4))
    assert ws.shape == (2, 3, 5) and torch.allclose(ws, basis.delta.reshape(1, 3, 5).expand(2, -1, -1))
    alpha = torch.randn(3, 4)
    assert torch.allclose(basis.coordinates(basis(alpha)), alpha, atol=1e-5)


def test_gradients_through_the_qr_match_finite_differences():
    from pica_mi.hfagp.basis import PersonalBasis

    torch.manual_seed(1)
    basis = PersonalBasis(num_ws=2, latent_dim=4, k=3).double()
    alpha = torch.randn(5, 3, dtype=torch.float64, requires_grad=True)
    target = torch.randn(5, 2, 4, dtype=torch.float64)

    def loss():
        return ((basis(alpha) - target) ** 2).sum()

    loss().backward()
    for tensor, grad in ((basis.raw, basis.raw.grad), (alpha, alpha.grad),
                         (basis.delta, basis.delta.grad)):
        flat = tensor.data.view(-1)
        for i in range(0, flat.numel(), max(1, flat.numel() // 6)):
            old = float(flat[i])
            eps = 1e-6
            flat[i] = old + eps
            up = float(loss())
            flat[i] = old - eps
            down = float(loss())
            flat[i] = old
            fd = (up - down) / (2 * eps)
            assert abs(fd - float(grad.view(-1)[i])) <= 1e-5 * max(1.0, abs(fd)), (i, fd)


def test_basis_from_inversions_spans_their_deviations_and_centres_on_their_mean():
    from pica_mi.hfagp.basis import PersonalBasis, basis_from_inversions

    torch.manual_seed(2)
    ws = torch.randn(4, 2, 6)
    raw, delta = basis_from_inversions(ws, k=4)
    basis = PersonalBasis(2, 6, 4)
    basis.set(raw, delta)
    assert torch.allclose(basis.delta, ws.reshape(4, -1).mean(0))
    back = basis(basis.coordinates(ws))          # each inversion is in the span
    assert torch.allclose(back, ws, atol=1e-4)


def test_random_basis_starts_at_the_mean_latent_and_bad_sizes_are_refused():
    from pica_mi.hfagp.basis import PersonalBasis, random_basis

    mean = torch.arange(12.0).reshape(3, 4)
    raw, delta = random_basis(mean, k=5, seed=3)
    assert raw.shape == (5, 12) and torch.equal(delta, mean.reshape(-1))
    again, _ = random_basis(mean, k=5, seed=3)
    assert torch.equal(raw, again)
    with pytest.raises(ValueError, match="K must be in"):
        PersonalBasis(3, 4, 13)
    with pytest.raises(ValueError, match="alpha must be"):
        PersonalBasis(3, 4, 2)(torch.zeros(1, 3))
