"""The tri-plane field kind: its lookup and network against the PyTorch reference
(``grid_sample`` over the three planes), gradients of the weights and of every plane texel to
1e-4 relative, the same through the volume integrator, plane gradients against finite
differences, and bad plane shapes refused."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.pva.conftest import HEAD_POSE, H, W, ring_camera

pytestmark = pytest.mark.usefixtures("variant")


def _config(**kw):
    from pica_mi.volume.config import TriplaneFieldConfig

    base = dict(resolution=8, channels=5, n_frequencies=1, hidden=(8,), density_scale=1.0,
                density_init=0.0)
    base.update(kw)
    return TriplaneFieldConfig(**base)


def _params(cfg, seed=3):
    from pica_mi.volume.triplane import TriplaneParams

    torch.manual_seed(seed)
    params = TriplaneParams(cfg)
    with torch.no_grad():
        params.planes.copy_(torch.randn_like(params.planes))
        params.radiance.layers[-1].bias.copy_(torch.tensor([0.1, 0.0, -0.1, 0.3]))
    return params


@pytest.mark.parametrize("backend", ["fused", "coopvec"])
def test_triplane_field_values_and_gradients_match_grid_sample(backend):
    import drjit as dr
    import mitsuba as mi

    from pica_mi.volume.reference_torch import triplane_field_torch
    from pica_mi.volume.triplane import TriplaneField, triplane_inputs

    cfg = _config(mlp_backend=backend)
    params = _params(cfg)
    rng = np.random.default_rng(0)
    # inside the cube, and a few points beyond it (the border texels repeat)
    x = np.concatenate([rng.uniform(-1, 1, (300, 3)), rng.uniform(-1.3, 1.3, (20, 3))])
    x = x.astype(np.float32)
    w_sigma = rng.normal(size=len(x)).astype(np.float32)
    w_rgb = rng.normal(size=(len(x), 3)).astype(np.float32)

    diff, _ = triplane_inputs(params)
    field = TriplaneField(cfg)
    field.weights = mi.Float(diff["weights"].detach().numpy())
    field.planes = mi.TensorXf(diff["planes"].detach().numpy())
    field.parameters_changed()
    dr.enable_grad(field.weights, field.planes)
    field.parameters_changed()            # the network reads the AD-tracked weights
    sigma, rgb = field.eval(mi.Point3f(x[:, 0], x[:, 1], x[:, 2]), mi.Vector3f(0, 0, 1))
    loss = dr.sum(sigma * mi.Float(w_sigma)) + dr.sum(dr.sum(
        rgb * mi.Color3f(w_rgb[:, 0], w_rgb[:, 1], w_rgb[:, 2])))
    dr.backward(loss)
    g_weights = dr.grad(field.weights).numpy()
    g_planes = dr.grad(field.planes).numpy()             # (3, R, R, C)

    xt = torch.tensor(x)
    s_ref, c_ref = triplane_field_torch(params, xt, torch.zeros_like(xt))
    np.testing.assert_allclose(sigma.numpy(), s_ref.detach().numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.stack([rgb.x.numpy(), rgb.y.numpy(), rgb.z.numpy()], 1),
                               c_ref.detach().numpy(), rtol=1e-5, atol=1e-5)
    ((s_ref * torch.tensor(w_sigma)).sum() + (c_ref * torch.tensor(w_rgb)).sum()).backward()
    ref_weights = torch.cat([p.grad.reshape(-1) for p in params.radiance.parameters()])
    ref_planes = params.planes.grad.permute(0, 2, 3, 1).numpy()
    assert np.abs(ref_planes).max() > 0 and float(ref_weights.abs().max()) > 0
    assert np.abs(g_planes - ref_planes).max() < 1e-4 * np.abs(ref_planes).max()
    ref_weights = ref_weights.numpy()
    assert np.abs(g_weights - ref_weights).max() < 1e-4 * np.abs(ref_weights).max()


class TriplaneScene:
    def __init__(self, n_samples=12, backend="fused"):
        from pica_mi.volume.config import VolumeConfig
        from pica_mi.volume.renderer import VolumeRenderer
        from pica_mi.volume.triplane import TriplaneField

        self.cfg = _config(mlp_backend=backend)
        self.params = _params(self.cfg)
        with torch.no_grad():
            self.params.planes.mul_(0.5)
        self.volume = VolumeConfig(n_samples=n_samples, half_extent_mm=200.0)
        self.camera = ring_camera("t", 0.3)
        self.background = torch.full((3,), 0.25)
        self.renderer = VolumeRenderer(lambda: TriplaneField(self.cfg), self.volume, self.camera)

    def render(self, seed=5):
        from pica_mi.volume.triplane import triplane_inputs

        diff, const = triplane_inputs(self.params)
        return self.renderer.render(self.camera, HEAD_POSE, diff, const,
                                    background=self.background, seed=seed)

    def reference(self, seed=5):
        from pica_mi.volume.cameras import camera_rays
        from pica_mi.volume.reference_torch import render_rays_torch, triplane_field_torch
        from pica_mi.volume.sampling import jitter_numpy

        o, d = camera_rays(self.camera, HEAD_POSE, self.volume)
        u = torch.tensor(jitter_numpy(np.arange(W * H), self.volume.n_samples, seed))
        out = render_rays_torch(lambda x, dd: triplane_field_torch(self.params, x, dd),
                                torch.tensor(o, dtype=torch.float32),
                                torch.tensor(d, dtype=torch.float32), u,
                                self.background.expand(W * H, 3))
        return out.reshape(H, W, 4)

    def grads(self):
        g = {"weights": torch.cat([p.grad.reshape(-1) for p in self.params.radiance.parameters()]),
             "planes": self.params.planes.grad.clone()}
        self.params.zero_grad(set_to_none=True)
        return g


def test_triplane_field_renders_like_the_torch_reference(loss_weights):
    s = TriplaneScene()
    img = s.render()
    ref = s.reference()
    np.testing.assert_allclose(img.detach().numpy(), ref.detach().numpy(), atol=2e-5)
    assert float(ref[..., 3].detach().max()) > 0.2
    (img * loss_weights).sum().backward()
    ours = s.grads()
    (ref * loss_weights).sum().backward()
    for key, r in s.grads().items():
        assert float(r.abs().max()) > 0, key
        assert float((ours[key] - r).abs().max() / r.abs().max()) < 1e-4, key


def test_plane_gradients_match_finite_differences(loss_weights):
    s = TriplaneScene(n_samples=10)
    (s.render() * loss_weights).sum().backward()
    g = s.params.planes.grad.clone()
    s.params.zero_grad(set_to_none=True)
    # the texels with the largest gradients (the ones the rays cross most)
    picks = torch.topk(g.abs().reshape(-1), 4).indices
    eps = 2e-2
    flat = s.params.planes.data.view(-1)
    for i in picks.tolist():
        vals = []
        for sign in (1, -1):
            flat[i] += sign * eps
            with torch.no_grad():
                vals.append(float((s.render().double() * loss_weights.double()).sum()))
            flat[i] -= sign * eps
        fd = (vals[0] - vals[1]) / (2 * eps)
        assert fd == pytest.approx(float(g.view(-1)[i]), rel=2e-2,
                                   abs=2e-3 * float(g.abs().max())), i


def test_bad_plane_shapes_are_refused():
    import mitsuba as mi

    from pica_mi.volume.field import field_kind
    from pica_mi.volume.triplane import TriplaneField, triplane_inputs

    assert field_kind("triplane").field is TriplaneField
    cfg = _config()
    with pytest.raises(ValueError, match=r"planes must be \(3, 5, R, R\)"):
        triplane_inputs(_params(cfg), torch.zeros(2, 5, 8, 8))
    field = TriplaneField(cfg)
    field.planes = mi.TensorXf(np.zeros((3, 8, 8, 4), np.float32))
    with pytest.raises(ValueError, match=r"planes must be \(3, R, R, 5\)"):
        field.parameters_changed()
    with pytest.raises(ValueError, match="resolution >= 2"):
        _config(resolution=1)
