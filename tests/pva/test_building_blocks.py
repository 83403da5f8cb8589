"""PVA's pieces on their own: positional encoding, the fused MLP adjoint, camera conventions
of the volume frame, configurations."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.pva.conftest import HEAD_POSE, ring_camera


def test_positional_encoding_matches_torch(variant):
    import drjit as dr
    import mitsuba as mi

    from pica_mi.volume.encoding import encode_drjit, encode_torch, encoded_size

    x = np.random.default_rng(0).uniform(-1, 1, (50, 3)).astype(np.float32)
    ours = encode_drjit([mi.Float(x[:, k]) for k in range(3)], 5, include_input=True)
    ours = np.stack([np.asarray(dr.detach(v)) for v in ours], 1)
    ref = encode_torch(torch.tensor(x), 5, include_input=True).numpy()
    assert ours.shape == ref.shape == (50, encoded_size(5, True)) == (50, 33)
    np.testing.assert_allclose(ours, ref, atol=2e-6)
    np.testing.assert_allclose(ref[:, 3:6], np.sin(np.pi * x), atol=1e-6)


def test_fused_mlp_adjoint_matches_autograd(variant):
    """forward/backward of one point per lane, with a skip connection and input gradients
    for a subset of the inputs, against torch autograd."""
    import drjit as dr
    import mitsuba as mi

    from pica_mi.drjit_util import weights_as_scalars
    from pica_mi.volume.mlp import MLPParams, MLPSpec, backward, forward

    spec = MLPSpec(5, (6, 4, 3), 2, skips=(2,))
    torch.manual_seed(0)
    params = MLPParams(spec, out_bias=[0.1, -0.2])
    x = torch.randn(200, 5)
    delta = torch.randn(200, 2)
    w = weights_as_scalars(mi.Float(params.flat_weights().detach().numpy()))
    xs = [mi.Float(x[:, k].numpy()) for k in range(5)]
    out, saved = forward(w, xs, spec, keep=True)
    acc = [dr.zeros(mi.Float, 200) for _ in range(spec.n_weights)]
    need = [False, True, True, False, True]
    gx = backward(w, saved, [mi.Float(delta[:, j].numpy()) for j in range(2)], acc, spec,
                  input_grad=need)
    xt = x.clone().requires_grad_()
    ref = params(xt)
    np.testing.assert_allclose(np.stack([np.asarray(o) for o in out], 1), ref.detach().numpy(),
                               atol=1e-5)
    (ref * delta).sum().backward()
    gw = np.array([float(dr.sum(a)[0]) for a in acc])
    ref_w = torch.cat([p.grad.reshape(-1) for l in params.layers for p in (l.weight, l.bias)])
    np.testing.assert_allclose(gw, ref_w.numpy(), rtol=1e-4, atol=1e-4)
    for i, want in enumerate(need):
        if want:
            np.testing.assert_allclose(np.asarray(gx[i]), xt.grad[:, i].numpy(), atol=1e-5)
        else:
            assert gx[i] is None


def test_volume_projection_follows_the_capture_cameras():
    """A volume point projects where Camera.project puts its world point, in the pixel frame
    of a feature map of another resolution (OpenCV pixel centres)."""
    from pica_mi.volume.cameras import (
        camera_code,
        camera_rays,
        volume_projection,
        volume_to_world,
        world_to_volume,
    )
    from pica_mi.volume.config import VolumeConfig

    vol = VolumeConfig(center_mm=(1.0, 20.0, -5.0), half_extent_mm=150.0)
    cam = ring_camera("c", 0.4, W=40, H=30)
    X = np.random.default_rng(1).uniform(-1, 1, (20, 3))
    world = (volume_to_world(HEAD_POSE, vol) @ np.c_[X, np.ones(20)].T).T[:, :3]
    uv, _ = cam.project(world)
    P = volume_projection(cam, HEAD_POSE, vol, (20, 15))
    q = (P @ np.c_[X, np.ones(20)].T).T
    np.testing.assert_allclose(q[:, :2] / q[:, 2:], (uv + 0.5) / 2 - 0.5, atol=1e-9)
    np.testing.assert_allclose(world_to_volume(HEAD_POSE, vol) @ volume_to_world(HEAD_POSE, vol),
                               np.eye(4), atol=1e-12)
    code = camera_code(cam, HEAD_POSE, vol)
    assert code[3] >= 0 and np.linalg.norm(code[:4]) == pytest.approx(1.0)
    o, d = camera_rays(cam, HEAD_POSE, vol, [0, 599, 1199])
    np.testing.assert_allclose(o, np.broadcast_to(code[4:], o.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)


def test_configurations_count_weights_and_validate_once():
    """``n_weights`` is the parameter count the field really has; configurations are frozen,
    and ``dataclasses.replace`` validates the new value."""
    import dataclasses

    from pica_mi.pva.config import run_config
    from pica_mi.volume.config import PixelAlignedFieldConfig
    from pica_mi.volume.pixel_aligned import PixelAlignedParams

    for cfg in (PixelAlignedFieldConfig.small(),
                PixelAlignedFieldConfig(aggregation="mean", hidden=(7, 5), skips=(1,)),
                PixelAlignedFieldConfig(cf_depth=True, cf_hidden=(3,), cf_out=4)):
        params = PixelAlignedParams(cfg)
        assert cfg.n_weights == sum(p.numel() for p in params.parameters())
        assert cfg.n_weights == params.flat_weights().numel()
    small = PixelAlignedFieldConfig.small()
    with pytest.raises(dataclasses.FrozenInstanceError):
        small.aggregation = "mean"
    with pytest.raises(ValueError, match="aggregation"):
        dataclasses.replace(small, aggregation="max")
    with pytest.raises(ValueError, match="cf_depth"):
        dataclasses.replace(small, aggregation="mean", cf_depth=True)
    concat = run_config("small", aggregation="concat")
    assert concat.train_views == (concat.field.n_views,)
    wide = run_config("small").with_networks(hidden=(32, 32), frequencies=6)
    assert wide.field.hidden == wide.cnerf.hidden == (32, 32)
    assert wide.field.n_frequencies == wide.cnerf.n_frequencies == 6
    with pytest.raises(ValueError, match="hidden"):
        run_config("small").with_networks(hidden=(0,))


@pytest.mark.parametrize("kind", ["shallow", "unet", "hourglass"])
@pytest.mark.parametrize("image_skip", [False, True])
def test_feature_extractor_resolution_and_image_skip(kind, image_skip):
    """N_feat gives half-resolution maps, or full-resolution ones with the image skip, where
    a pixel's own feature moves most when that pixel changes; either way the features are
    local (pixel-aligned): a far corner does not see the change."""
    from pica_mi.pva.networks import FeatureExtractor, FeatureExtractorConfig

    torch.manual_seed(0)
    net = FeatureExtractor(FeatureExtractorConfig(kind=kind, channels=(4, 8), out_channels=5,
                                                  image_skip=image_skip))
    images = torch.rand(2, 3, 40, 56)
    with torch.no_grad():
        out = net(images)
        bumped = images.clone()
        bumped[0, :, 5, 6] = 1.0 - bumped[0, :, 5, 6]
        delta = (net(bumped) - out).abs().sum(1)[0]
    assert out.shape == ((2, 5, 40, 56) if image_skip else (2, 5, 20, 28))
    assert float(delta.max()) > 0
    assert float(delta[-4:, -4:].max()) == 0.0
    if image_skip:
        assert float(delta[5, 6]) == float(delta.max())
