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


def _refined(seed=0):
    """A refined tri-plane generator whose CNN has left its zero start (so that every weight
    gets a gradient)."""
    from pica_mi.prior import RefinedTriplaneGenerator

    gen = RefinedTriplaneGenerator.from_generator(_triplane(seed), factor=2, width=6)
    with torch.no_grad():
        gen.refine[-1].weight.normal_(0, 0.05)
    return gen


@pytest.mark.parametrize("make", [_triplane, _global_code, _refined])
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


def test_the_refined_generator_starts_as_the_one_it_wraps_and_reloads(tmp_path):
    """Upsampled planes with a zero residual at the start: the render differs from the coarse
    generator's only by the smoothing of the upsampling; its parameters keep the wrapped
    generator's names and values; it saves and loads by class name."""
    import torch.nn.functional as F

    from pica_mi.prior import RefinedTriplaneGenerator, RefinedTriplaneGeneratorConfig
    from pica_mi.prior.generator import load_generator, save_generator

    coarse = _triplane()
    gen = RefinedTriplaneGenerator.from_generator(coarse, factor=2, width=6)
    ws = coarse.mean_ws() + 0.4 * torch.randn(coarse.num_ws, coarse.latent_dim)
    with torch.no_grad():
        planes = gen.planes(ws)
        assert planes.shape == (3, 4, 16, 16) and gen.field_cfg.resolution == 16
        torch.testing.assert_close(planes, F.interpolate(coarse.planes(ws), scale_factor=2,
                                                         mode="bilinear", align_corners=False))
        cam = ring_camera("g", 0.2)
        a = coarse.synthesize(ws, cam, HEAD_POSE, seed=2)
        b = gen.synthesize(ws, cam, HEAD_POSE, seed=2)
    rgb_a, rgb_b = a["rgb"].numpy(), b["rgb"].numpy()
    assert float(np.abs(rgb_a - rgb_b).mean()) < 0.05 * float(np.abs(rgb_a).mean())
    assert np.abs(rgb_a - rgb_b).max() > 0                # really rendered at the finer planes
    shared = coarse.state_dict()
    for k, v in gen.state_dict().items():
        assert k.startswith("refine.") or torch.equal(v, shared[k]), k

    save_generator(gen, tmp_path / "refined")
    back = load_generator(tmp_path / "refined", expect="RefinedTriplaneGenerator")
    assert back.config_dict() == gen.config_dict() and back.refine_cfg.factor == 2
    with torch.no_grad():
        np.testing.assert_array_equal(back.planes(ws).numpy(), planes.numpy())
    with pytest.raises(ValueError, match="wraps a TriplaneGenerator, not a GlobalCodeGenerator"):
        RefinedTriplaneGenerator.from_generator(_global_code())
    with pytest.raises(ValueError, match="factor must be 2 or 4"):
        RefinedTriplaneGeneratorConfig(factor=3)


def test_the_refinement_gradient_matches_finite_differences():
    """Through the CNN, the planes' bridge into Dr.Jit and the volume render: d(loss)/d(the
    CNN's weights) against central differences."""
    gen = _refined()
    cam = ring_camera("g", -0.2)
    weights = torch.randn(cam.height, cam.width, 3, generator=torch.Generator().manual_seed(3))
    ws = gen.mean_ws() + 0.3 * torch.randn(gen.num_ws, gen.latent_dim,
                                           generator=torch.Generator().manual_seed(5))

    def loss():
        return (gen.synthesize(ws, cam, HEAD_POSE, seed=1)["rgb"].double() * weights).sum()

    gen.zero_grad()
    loss().backward()
    # the first layer's step is smaller: a leaky ReLU's kink lies near
    for param, index, eps in [(gen.refine[-1].bias, (1,), 2e-2),
                              (gen.refine[-1].weight, (5, 2, 1, 1), 2e-2),
                              (gen.refine[0].weight, (3, 7, 1, 0), 5e-3)]:
        grad = float(param.grad[index])
        with torch.no_grad():
            param[index] += eps
            plus = float(loss())
            param[index] -= 2 * eps
            minus = float(loss())
            param[index] += eps
        fd = (plus - minus) / (2 * eps)
        assert abs(grad) > 1e-2 and fd == pytest.approx(grad, rel=3e-2), index
