"""Small PVA scenes: a 16 x 12 target camera and two conditioning cameras around a head volume
at a rigid head pose, random feature maps, tiny networks (kernels compile in seconds)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

W, H = 16, 12


def ring_camera(name: str, yaw: float, W: int = W, H: int = H, fov: float = 32.0):
    from pica_mi.capture.camera import Camera

    eye = 600.0 * np.array([np.sin(yaw), 0.15, np.cos(yaw)]) + np.array([5.0, -3.0, 2.0])
    return Camera.look_at(name, eye, [5.0, -3.0, 2.0], [0.0, 1.0, 0.0], fov, W, H)


HEAD_POSE = np.array([[0.9950042, 0.0, 0.0998334, 5.0],
                      [0.0, 1.0, 0.0, -3.0],
                      [-0.0998334, 0.0, 0.9950042, 2.0]])


def tiny_field_config(aggregation="camera_summarized", **kw):
    from pica_mi.volume.config import PixelAlignedFieldConfig

    args = {"n_views": 2, "feature_channels": 4, "aggregation": aggregation, "cf_hidden": (4,),
            "cf_out": 4, "n_frequencies": 2, "hidden": (8,)}
    args.update(kw)
    return PixelAlignedFieldConfig(**args)


class PixelAlignedScene:
    """Everything one render of the pixel-aligned field needs, as torch leaves."""

    def __init__(self, cfg, n_samples=12, seed=0, fused=True, **volume):
        from pica_mi.volume.config import VolumeConfig
        from pica_mi.volume.pixel_aligned import PixelAlignedField, PixelAlignedParams
        from pica_mi.volume.renderer import VolumeRenderer

        torch.manual_seed(seed)
        self.cfg = cfg
        self.volume = VolumeConfig(n_samples=n_samples, **volume)
        self.target = ring_camera("t", 0.3)
        self.pose = HEAD_POSE
        self.conds = [ring_camera(f"c{i}", y) for i, y in enumerate((-0.5, 0.7, 0.1))][:cfg.n_views]
        self.params = PixelAlignedParams(cfg)
        with torch.no_grad():  # a visible, partly transparent head
            self.params.radiance.layers[-1].bias.copy_(torch.tensor([0.0, 0.2, -0.2, 0.5]))
            if cfg.cf_residual:  # a residual N_cf starts at zero: give it something to say
                self.params.cf.layers[-1].weight.normal_(0.0, 0.5)
        self.features = torch.randn(cfg.n_views, cfg.feature_channels, 10, 9, requires_grad=True)
        self.background = torch.rand(H, W, 3, requires_grad=True)
        self.gain = torch.tensor([1.1, 0.9, 1.0], requires_grad=True)
        self.bias = torch.tensor([0.02, -0.01, 0.0], requires_grad=True)
        self.renderer = VolumeRenderer(lambda: PixelAlignedField(cfg, fused), self.volume,
                                       self.target)

    def leaves(self):
        return {"weights": list(self.params.parameters()), "features": [self.features],
                "background": [self.background], "gain": [self.gain], "bias": [self.bias]}

    def zero_grad(self):
        for ts in self.leaves().values():
            for t in ts:
                t.grad = None

    def grads(self):
        return {k: torch.cat([t.grad.reshape(-1) if t.grad is not None else torch.zeros(t.numel())
                              for t in ts]) for k, ts in self.leaves().items()}

    def render(self, seed=3, pixels=None, slot=0, features=None):
        from pica_mi.volume.pixel_aligned import pixel_aligned_inputs

        diff, const = pixel_aligned_inputs(self.params, self.features if features is None
                                           else features, self.conds, self.pose, self.volume)
        return self.renderer.render(self.target, self.pose, diff, const, self.background,
                                    self.gain, self.bias, pixels=pixels, seed=seed, slot=slot)

    def reference(self, seed=3, pixels=None):
        from pica_mi.volume.cameras import camera_rays
        from pica_mi.volume.reference_torch import (
            pixel_aligned_field_torch,
            render_rays_torch,
        )
        from pica_mi.volume.pixel_aligned import pixel_aligned_inputs
        from pica_mi.volume.sampling import jitter_numpy

        pix = np.arange(W * H) if pixels is None else np.asarray(pixels)
        _, const = pixel_aligned_inputs(self.params, self.features, self.conds, self.pose,
                                        self.volume)
        n = self.cfg.n_views
        proj = torch.tensor(const["projections"]).reshape(n, 3, 4)
        codes = torch.tensor(const["camera_codes"]).reshape(n, 7)
        o, d = camera_rays(self.target, self.pose, self.volume, pix)
        u = torch.tensor(jitter_numpy(pix, self.volume.n_samples, seed))

        def field(x, dd):
            return pixel_aligned_field_torch(self.params, x, dd, self.features, proj, codes)

        out = render_rays_torch(field, torch.tensor(o, dtype=torch.float32),
                                torch.tensor(d, dtype=torch.float32), u,
                                self.background.reshape(-1, 3)[torch.as_tensor(pix)],
                                self.gain, self.bias, self.volume.background_gain)
        return out.reshape(H, W, 4) if pixels is None else out.reshape(-1, 1, 4)


@pytest.fixture
def loss_weights():
    return torch.randn(H, W, 4, generator=torch.Generator().manual_seed(7))
