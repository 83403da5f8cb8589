"""The second field kind through the same integrator: cNeRF's global-code field. Images and
gradients (network weights and the camera-independent code vector) match the PyTorch
reference on both backward paths, and the code's gradient matches finite differences."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.pva.conftest import HEAD_POSE, H, W, ring_camera

pytestmark = pytest.mark.usefixtures("variant")


class CodeScene:
    def __init__(self, fused=True, mlp_backend="fused", n_samples=12):
        from pica_mi.volume.config import GlobalCodeFieldConfig, VolumeConfig
        from pica_mi.volume.global_code import GlobalCodeField, GlobalCodeParams
        from pica_mi.volume.renderer import VolumeRenderer

        torch.manual_seed(2)
        self.cfg = GlobalCodeFieldConfig(code_size=3, n_frequencies=2, hidden=(8,),
                                         mlp_backend=mlp_backend)
        self.volume = VolumeConfig(n_samples=n_samples)
        self.params = GlobalCodeParams(self.cfg)
        with torch.no_grad():
            self.params.radiance.layers[-1].bias.copy_(torch.tensor([0.1, 0.0, -0.1, 0.3]))
            self.params.code.copy_(torch.tensor([0.5, -1.0, 0.8]))
        self.camera = ring_camera("t", -0.2)
        self.background = torch.full((3,), 0.25)
        self.renderer = VolumeRenderer(lambda: GlobalCodeField(self.cfg, fused), self.volume,
                                       self.camera)

    def render(self, seed=5):
        from pica_mi.volume.global_code import global_code_inputs

        diff, const = global_code_inputs(self.params)
        return self.renderer.render(self.camera, HEAD_POSE, diff, const,
                                    background=self.background, seed=seed)

    def reference(self, seed=5):
        from pica_mi.volume.cameras import camera_rays
        from pica_mi.volume.reference_torch import (
            global_code_field_torch,
            render_rays_torch,
        )
        from pica_mi.volume.sampling import jitter_numpy

        o, d = camera_rays(self.camera, HEAD_POSE, self.volume)
        u = torch.tensor(jitter_numpy(np.arange(W * H), self.volume.n_samples, seed))
        out = render_rays_torch(lambda x, dd: global_code_field_torch(self.params, x, dd),
                                torch.tensor(o, dtype=torch.float32),
                                torch.tensor(d, dtype=torch.float32), u,
                                self.background.expand(W * H, 3))
        return out.reshape(H, W, 4)

    def grads(self):
        g = {"weights": torch.cat([p.grad.reshape(-1) for p in self.params.radiance.parameters()]),
             "code": self.params.code.grad.clone()}
        self.params.zero_grad(set_to_none=True)
        return g


@pytest.mark.parametrize("fused,backend", [(True, "fused"), (False, "fused"),
                                           (False, "coopvec")])
def test_global_code_field_matches_torch_reference(fused, backend, loss_weights):
    s = CodeScene(fused, backend)
    img = s.render()
    ref = s.reference()
    np.testing.assert_allclose(img.detach().numpy(), ref.detach().numpy(), atol=2e-5)
    assert float(ref[..., 3].detach().max()) > 0.2
    (img * loss_weights).sum().backward()
    ours = s.grads()
    (ref * loss_weights).sum().backward()
    for key, r in s.grads().items():
        assert float(r.abs().max()) > 0, key
        assert float((ours[key] - r).abs().max() / r.abs().max()) < 1e-3, key


def test_code_gradient_matches_finite_differences(loss_weights):
    s = CodeScene(n_samples=10)
    (s.render() * loss_weights).sum().backward()
    g = s.params.code.grad.clone()
    eps = 2e-2
    for i in range(3):
        vals = []
        for sign in (1, -1):
            with torch.no_grad():
                s.params.code[i] += sign * eps
                vals.append(float((s.render().double() * loss_weights.double()).sum()))
                s.params.code[i] -= sign * eps
        fd = (vals[0] - vals[1]) / (2 * eps)
        assert fd == pytest.approx(float(g[i]), rel=2e-2, abs=2e-3 * float(g.abs().max())), i
