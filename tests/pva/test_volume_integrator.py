"""The ``pica_volume`` integrator with the pixel-aligned field: the same images as the PyTorch
reference, the same gradients (fused and generic backward, every aggregation), gradients that
match finite differences, pixel subsets, batch slots, and backward memory that does not grow
with the number of samples."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.pva.conftest import H, PixelAlignedScene, W, tiny_field_config

pytestmark = pytest.mark.usefixtures("variant")


def _rel(a, b):
    return float((a - b).abs().max() / b.abs().max().clamp(min=1e-12))


@pytest.mark.parametrize("aggregation,extra", [
    ("concat", {}), ("mean", {}), ("camera_summarized", {}),
    ("camera_summarized", {"cf_residual": True}),
    ("camera_summarized", {"cf_residual": True, "cf_depth": True})])
def test_forward_matches_torch_reference(aggregation, extra):
    s = PixelAlignedScene(tiny_field_config(aggregation, **extra))
    with torch.no_grad():
        ours, ref = s.render(), s.reference()
    assert ours.shape == (H, W, 4)
    assert 0.2 < float(ref[..., 3].max()) < 1.0 and float(ref[..., 3].min()) == 0.0
    np.testing.assert_allclose(ours.numpy(), ref.numpy(), atol=2e-5)


@pytest.mark.parametrize("aggregation,fused,extra", [
    ("camera_summarized", True, {}), ("camera_summarized", False, {}),
    ("camera_summarized", True, {"density_scale": 6.0, "density_bias": -1.0}),
    ("camera_summarized", True, {"cf_residual": True}),
    ("camera_summarized", False, {"cf_residual": True}),
    ("camera_summarized", True, {"cf_residual": True, "cf_depth": True}),
    ("camera_summarized", False, {"cf_depth": True}),
    ("concat", True, {"feature_channels": 3, "view_dependent": True, "include_input": True}),
    ("mean", False, {"density_activation": "relu"})])
def test_gradients_match_torch_reference(aggregation, fused, extra, loss_weights):
    """4 feature channels move as packets, 3 one by one."""
    s = PixelAlignedScene(tiny_field_config(aggregation, **extra), fused=fused)
    (s.render() * loss_weights).sum().backward()
    ours = s.grads()
    s.zero_grad()
    (s.reference() * loss_weights).sum().backward()
    ref = s.grads()
    for key in ours:
        assert float(ref[key].abs().max()) > 0, key
        # a ReLU input within rounding of 0 may flip between implementations: 1e-3
        assert _rel(ours[key], ref[key]) < 1e-3, key


def test_residual_camera_summary_starts_as_mean_pooling():
    """A new residual N_cf outputs zero: the same image as mean pooling with the same N."""
    from pica_mi.volume.pixel_aligned import PixelAlignedParams

    mean = PixelAlignedScene(tiny_field_config("mean"))
    cs = PixelAlignedScene(tiny_field_config("camera_summarized", cf_residual=True))
    cs.params = PixelAlignedParams(cs.cfg)
    cs.params.radiance.load_state_dict(mean.params.radiance.state_dict())
    assert float(cs.params.cf.flat_weights()[:4 * 11].detach().abs().sum()) > 0  # hidden layer: random
    with torch.no_grad():
        cs.features.copy_(mean.features)
        cs.background.copy_(mean.background)
        a, b = cs.render(), mean.render()
    assert float(b[..., 3].max()) > 0.2
    np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-6)
    with pytest.raises(ValueError, match="cf_out"):
        tiny_field_config("camera_summarized", cf_residual=True, cf_out=3)


def test_depth_input_of_n_cf_is_the_depth_along_each_view():
    """``cf_depth``: N_cf gets one more input, X's depth along each view's axis relative to the
    volume centre; it changes the image, and only camera_summarized can have it."""
    from pica_mi.volume.reference_torch import view_depths_torch
    from pica_mi.volume.pixel_aligned import pixel_aligned_inputs

    plain = tiny_field_config("camera_summarized", cf_residual=True)
    deep = tiny_field_config("camera_summarized", cf_residual=True, cf_depth=True)
    assert deep.cf_spec().n_in == plain.cf_spec().n_in + 1
    assert deep.n_weights == plain.n_weights + deep.cf_hidden[0]
    s = PixelAlignedScene(deep)
    _, const = pixel_aligned_inputs(s.params, s.features, s.conds, s.pose, s.volume)
    proj = torch.tensor(const["projections"]).reshape(2, 3, 4).double()
    # the camera-frame depth minus the volume centre's, over the half extent
    x = torch.tensor([[0.0, 0.0, 0.0], [0.3, -0.2, 0.5], [-0.7, 0.1, 0.2]], dtype=torch.float64)
    z = view_depths_torch(proj, x)
    cam_z = torch.cat([x, torch.ones(3, 1, dtype=torch.float64)], 1) @ proj[:, 2].t()
    expected = (cam_z - proj[:, 2, 3]) / s.volume.half_extent_mm
    np.testing.assert_allclose(z.numpy(), expected.numpy(), rtol=1e-5, atol=1e-7)
    assert float(z[0].abs().max()) < 1e-9 and float(z[1:].abs().min()) > 0.05
    # the depth weights matter: zeroing them changes the image
    with torch.no_grad():
        a = s.render()
        s.params.cf.layers[0].weight[:, -1] = 0.0
        b = s.render()
    assert float((a - b).abs().max()) > 1e-4
    with pytest.raises(ValueError, match="cf_depth"):
        tiny_field_config("mean", cf_depth=True)


def test_fused_and_generic_backward_agree(loss_weights):
    grads = []
    for fused in (True, False):
        s = PixelAlignedScene(tiny_field_config("camera_summarized"), fused=fused)
        (s.render() * loss_weights).sum().backward()
        grads.append(s.grads())
    for key in grads[0]:
        assert _rel(grads[0][key], grads[1][key]) < 1e-5, key


def test_coopvec_backend_matches_torch_reference(loss_weights):
    s = PixelAlignedScene(tiny_field_config("camera_summarized", mlp_backend="coopvec",
                                            hidden=(8, 8), skips=(1,)))
    img = s.render()
    np.testing.assert_allclose(img.detach().numpy(), s.reference().detach().numpy(), atol=2e-5)
    (img * loss_weights).sum().backward()
    ours = s.grads()
    s.zero_grad()
    (s.reference() * loss_weights).sum().backward()
    for key, ref in s.grads().items():
        assert _rel(ours[key], ref) < 1e-3, key


@pytest.mark.parametrize("background_gain", [False, True])
def test_compositing_takes_the_background_as_recorded(background_gain):
    """The pixel is gain I_rgb + I_alpha bias + (1 - I_alpha) I_bg: the background as the
    camera recorded it (the older compositing, gain (I_rgb + (1 - I_alpha) I_bg) + bias,
    with ``background_gain``), for the integrator and the torch reference alike."""
    s = PixelAlignedScene(tiny_field_config("camera_summarized"),
                          background_gain=background_gain)
    with torch.no_grad():
        out = s.render()
        gain, bias, bg = s.gain.clone(), s.bias.clone(), s.background.clone()
        s.gain.copy_(torch.ones(3))
        s.bias.zero_()
        s.background.zero_()
        bare = s.render()
        s.gain.copy_(gain)
        s.bias.copy_(bias)
        s.background.copy_(bg)
        ref = s.reference()
    C, A = bare[..., :3], bare[..., 3:]
    want = gain * (C + (1 - A) * bg) + bias if background_gain else \
        gain * C + A * bias + (1 - A) * bg
    assert float((1 - A).min()) < 0.5 < float((1 - A).max())  # head and background both seen
    np.testing.assert_allclose(out[..., :3].numpy(), want.numpy(), atol=2e-5)
    np.testing.assert_allclose(out.numpy(), ref.numpy(), atol=2e-5)
    # where nothing is in front of it, the pixel is the recorded background itself
    empty = (A[..., 0] < 1e-6).numpy()
    assert empty.any()
    if not background_gain:
        np.testing.assert_allclose(out[..., :3].numpy()[empty], bg.numpy()[empty], atol=1e-6)


@pytest.mark.parametrize("residual,depth,background_gain",
                         [(False, False, False), (True, False, False), (True, True, False),
                          (False, False, True)])
def test_gradients_match_finite_differences(loss_weights, residual, depth, background_gain):
    """Central differences in float32 of a few of the largest-gradient entries of the field's
    weights (N's and N_cf's first layers), the feature maps, the background, the gain and the
    bias (with the background as recorded, and with the older compositing)."""
    s = PixelAlignedScene(tiny_field_config("camera_summarized", cf_residual=residual,
                                            cf_depth=depth), n_samples=10,
                          background_gain=background_gain)
    (s.render() * loss_weights).sum().backward()

    def loss():  # summed in float64: float32 sums would drown the differences
        with torch.no_grad():
            return float((s.render().double() * loss_weights.double()).sum())

    flat_params = list(s.params.parameters())
    # the image is linear in the background and gain, smooth in the features; the networks
    # have ReLU kinks, hence their small steps
    checks = [("features", s.features, 5e-2), ("background", s.background, 0.1),
              ("gain", s.gain, 0.1), ("bias", s.bias, 0.05)] + [("weights", p, 2e-3) for p in flat_params[:2]] + \
        [("N_cf weights", s.params.cf.layers[0].weight, 2e-3)]
    for name, t, eps in checks:
        g = t.grad.reshape(-1).clone()
        for i in torch.argsort(g.abs(), descending=True)[:2].tolist():
            with torch.no_grad():
                old = t.reshape(-1)[i].item()
                t.view(-1)[i] = old + eps
                up = loss()
                t.view(-1)[i] = old - eps
                down = loss()
                t.view(-1)[i] = old
            fd = (up - down) / (2 * eps)
            assert fd == pytest.approx(float(g[i]), rel=3e-2, abs=3e-3 * float(g.abs().max())), \
                (name, i, fd, float(g[i]))


def test_pixel_subset_and_batch_slots(loss_weights):
    s = PixelAlignedScene(tiny_field_config("mean"))
    pixels = np.array([3, 40, 41, 100, 150, 191])
    full = s.render()
    sub = s.render(pixels=pixels, slot=1)
    assert sub.shape == (len(pixels), 1, 4)
    np.testing.assert_allclose(sub.detach().numpy()[:, 0], full.detach().reshape(-1, 4).numpy()[pixels],
                               atol=1e-6)
    w = loss_weights.reshape(-1, 4)
    # both renders' gradients pending at once: each slot replays its own state
    ((full.reshape(-1, 4)[pixels] * w[pixels]).sum() + (sub[:, 0] * w[pixels]).sum()).backward()
    both = s.grads()
    s.zero_grad()
    (2 * (s.reference(pixels=pixels)[:, 0] * w[pixels]).sum()).backward()
    for key, ref in s.grads().items():
        if key == "gain" or key == "bias" or float(ref.abs().max()) > 0:
            assert _rel(both[key], ref) < 1e-3, key


def test_backward_without_cached_totals_replays_the_forward_seed(loss_weights):
    """The backward pass reuses the forward's totals; without them (cleared here) it marches a
    primal pass again, with the jitter of the forward render, not Mitsuba's gradient seed."""
    grads = []
    for clear in (False, True):
        s = PixelAlignedScene(tiny_field_config("mean"))
        img = s.render(seed=11)
        if clear:
            s.renderer.slot(0).scene.integrator()._totals.clear()
        (img * loss_weights).sum().backward()
        grads.append(s.grads())
    s.zero_grad()
    (s.reference(seed=11) * loss_weights).sum().backward()
    for key, ref in s.grads().items():
        assert _rel(grads[0][key], grads[1][key]) < 1e-6, key
        assert _rel(grads[1][key], ref) < 1e-3, key


def test_early_termination_is_replayed_consistently(loss_weights):
    """With min_transmittance the march stops early; the replay stops at the same sample, so
    both backward paths agree, and the image differs from the exact one by at most the
    transmittance left behind (times the largest colour, < gain + bias)."""
    imgs, grads = [], []
    for fused in (True, False):
        s = PixelAlignedScene(tiny_field_config("mean", density_bias=2.0), fused=fused,
                              min_transmittance=0.2)
        img = s.render()
        (img * loss_weights).sum().backward()
        imgs.append(img.detach())
        grads.append(s.grads())
    with torch.no_grad():
        exact = s.reference()
    assert float((imgs[0] - exact).abs().max()) > 1e-4  # some rays did stop early
    assert float((imgs[0] - exact).abs().max()) < 0.2 * 1.2
    for key in grads[0]:
        assert _rel(grads[0][key], grads[1][key]) < 1e-5, key


def test_replay_memory_does_not_grow_with_samples():
    """Peak Dr.Jit memory of forward + backward at 8 and at 64 samples per ray: the replay
    keeps no sample, so 8x the samples must not need noticeably more memory."""
    import drjit as dr
    import mitsuba as mi

    backend = dr.JitBackend.CUDA if mi.variant().startswith("cuda") else dr.JitBackend.LLVM
    peaks = []
    for n in (8, 64):
        s = PixelAlignedScene(tiny_field_config("camera_summarized"), n_samples=n)
        s.render().sum()  # compile first, measure the second step
        dr.sync_thread()
        dr.flush_malloc_cache()
        dr.detail.malloc_clear_statistics()
        s.render().sum().backward()
        dr.sync_thread()
        peaks.append(dr.detail.malloc_watermark(backend))
    assert peaks[1] < 1.5 * peaks[0] + (1 << 20), peaks


def test_new_seeds_cameras_and_poses_reuse_the_kernels():
    """Jitter seed, camera, head pose, weights and the pixels rendered change every training
    step: none of them may be baked into the kernels (a recompile costs seconds to minutes).
    (Dr.Jit compiles one variant for arrays whose size is a multiple of its packet width and
    one for the others, so the pixel count stays a multiple of 16 here.)"""
    import drjit as dr

    from tests.pva.conftest import HEAD_POSE, ring_camera

    s = PixelAlignedScene(tiny_field_config("mean"))

    def step(k):
        s.target = ring_camera("t", 0.3 + 0.05 * k)
        s.pose = HEAD_POSE.copy()
        s.pose[:, 3] += [2.0 * k, -k, 0.5 * k]
        with torch.no_grad():
            s.params.radiance.layers[0].bias.add_(0.01)
        pixels = np.random.default_rng(k).choice(W * H, 64, replace=False)
        s.render(seed=k, pixels=pixels).sum().backward()

    step(0)
    step(1)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clears it
        launched = []
        for k in (2, 3):
            step(k)
            launched.append([h for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    # every kernel of the later steps comes from the in-memory cache: nothing was recompiled
    assert len(launched[1]) >= 2
    assert all(h["cache_hit"] for h in launched[1]), [
        (h["hash"], h["size"]) for h in launched[1] if not h["cache_hit"]]


def test_plugin_errors_are_clear():
    import mitsuba as mi

    from pica_mi.volume.pixel_aligned import PixelAlignedField

    scene = mi.load_dict({"type": "scene", "integrator": {"type": "pica_volume"},
                          "sensor": {"type": "perspective",
                                     "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
    integrator = scene.integrator()
    with pytest.raises(RuntimeError, match="no field"):
        integrator.render(scene, scene.sensors()[0])
    integrator.set_field(PixelAlignedField(tiny_field_config("concat")))
    params = mi.traverse(scene)
    assert {"integrator.field.weights", "integrator.field.features", "integrator.background",
            "integrator.gain", "integrator.bias"} <= set(params.keys())
    params["integrator.field.weights"] = mi.Float([1.0, 2.0])
    with pytest.raises(ValueError, match="weights given"):
        params.update()
