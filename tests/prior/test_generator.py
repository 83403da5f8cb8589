"""The generator interface of the generative prior: shapes, pixel subsets, gradients into the
latent and every weight (the latent's against finite differences), save / load by class name,
and bad inputs."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from tests.pva.conftest import HEAD_POSE, ring_camera

pytestmark = pytest.mark.usefixtures("variant")


def _triplane(seed=0):
    from pica_mi.prior import TriplaneGenerator, TriplaneGeneratorConfig

    torch.manual_seed(seed)
    gen = TriplaneGenerator(TriplaneGeneratorConfig(
        latent_dim=8, plane_resolution=8, plane_channels=4, synthesis_width=8,
        decoder_hidden=(8,), n_samples=12, density_init=0.0, half_extent_mm=200.0))
    with torch.no_grad():            # non-trivial styles, so that every latent matters
        for layer in list(gen.synthesis.layers) + [gen.synthesis.to_planes]:
            layer.affine.weight.normal_(0, 0.3)
    return gen


def _global_code(seed=0):
    from pica_mi.prior import GlobalCodeGenerator, GlobalCodeGeneratorConfig

    torch.manual_seed(seed)
    return GlobalCodeGenerator(GlobalCodeGeneratorConfig(
        latent_dim=8, code_size=4, n_frequencies=2, hidden=(8,), n_samples=12,
        density_init=0.0, half_extent_mm=200.0))


@pytest.mark.parametrize("make", [_triplane, _global_code])
def test_generator_interface_shapes_pixels_and_gradients(make):
    gen = make()
    cam = ring_camera("g", 0.2)
    ws = (gen.mean_ws() + 0.5 * torch.randn(gen.num_ws, gen.latent_dim)).requires_grad_()
    out = gen.synthesize(ws, cam, HEAD_POSE, seed=3)
    H, W = cam.height, cam.width
    assert out["rgb"].shape == (H, W, 3) and out["alpha"].shape == (H, W)
    alpha = out["alpha"].detach().numpy()
    assert 0 <= alpha.min() and alpha.max() <= 1 and alpha.max() > 0.05
    depth = out["depth"].numpy()
    assert np.isfinite(depth).all() and not out["depth"].requires_grad
    assert 300 < depth[alpha > 0.5].mean() < 900        # the head is about 600 mm away
    pixels = np.array([0, 7, W * H // 2, W * H - 1])
    part = gen.synthesize(ws, cam, HEAD_POSE, pixels=pixels, seed=3, slot=1)  # both in flight
    assert part["rgb"].shape == (4, 3)
    np.testing.assert_allclose(part["rgb"].detach().numpy(),
                               out["rgb"].detach().reshape(-1, 3)[pixels].numpy(), atol=1e-5)
    weights = torch.randn(H, W, 3, generator=torch.Generator().manual_seed(1))
    ((out["rgb"] * weights).sum() + out["alpha"].sum()).backward()
    assert ws.grad is not None and torch.isfinite(ws.grad).all()
    assert float(ws.grad.abs().amax(dim=1).min()) > 0     # every layer's latent counts
    for name, p in gen.named_parameters():
        assert p.grad is not None and float(p.grad.abs().max()) > 0, name


def test_latent_gradient_matches_finite_differences():
    gen = _triplane()
    cam = ring_camera("g", -0.3)
    weights = torch.randn(cam.height, cam.width, 3, generator=torch.Generator().manual_seed(2))
    ws = torch.randn(gen.num_ws, gen.latent_dim, generator=torch.Generator().manual_seed(4))

    def loss(w):
        return (gen.synthesize(w, cam, HEAD_POSE, seed=1)["rgb"].double() * weights).sum()

    w = ws.clone().requires_grad_()
    loss(w).backward()
    g = w.grad
    eps = 5e-2
    for i, j in [(0, 0), (gen.num_ws // 2, 3), (gen.num_ws - 1, 5)]:
        plus, minus = ws.clone(), ws.clone()
        plus[i, j] += eps
        minus[i, j] -= eps
        with torch.no_grad():
            fd = float(loss(plus) - loss(minus)) / (2 * eps)
        assert fd == pytest.approx(float(g[i, j]), rel=3e-2, abs=3e-3 * float(g.abs().max()))


def test_save_and_load_by_class_name_and_bad_priors(tmp_path):
    from pica_mi.prior.generator import PRIOR_FILE, load_generator, save_generator

    gen = _triplane()
    cam = ring_camera("g", 0.1)
    save_generator(gen, tmp_path / "prior")
    meta = json.loads((tmp_path / "prior" / PRIOR_FILE).read_text())
    assert meta["generator"] == "TriplaneGenerator" and meta["num_ws"] == gen.num_ws
    assert meta["generator_config"]["plane_resolution"] == 8
    back = load_generator(tmp_path / "prior", expect="TriplaneGenerator")
    ws = gen.mean_ws() + 0.3
    with torch.no_grad():
        np.testing.assert_array_equal(gen.synthesize(ws, cam, HEAD_POSE)["rgb"].numpy(),
                                      back.synthesize(ws, cam, HEAD_POSE)["rgb"].numpy())
    with pytest.raises(ValueError, match="holds a TriplaneGenerator, not a GlobalCodeGenerator"):
        load_generator(tmp_path / "prior", expect="GlobalCodeGenerator")
    meta["generator"] = "EG3DWrapper"
    (tmp_path / "prior" / PRIOR_FILE).write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="unknown generator class 'EG3DWrapper'"):
        load_generator(tmp_path / "prior")
    (tmp_path / "prior" / PRIOR_FILE).write_text("{not json")
    with pytest.raises(ValueError, match="not a pica-mi prior"):
        load_generator(tmp_path / "prior")
    with pytest.raises(ValueError, match=r"ws must be \("):
        gen.synthesize(torch.zeros(gen.num_ws + 1, gen.latent_dim), cam, HEAD_POSE)
    from pica_mi.prior.networks import PlaneSynthesis

    with pytest.raises(ValueError, match="power of two"):
        PlaneSynthesis(8, 12, 4, 8)
