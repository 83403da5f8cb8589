"""The prior's auto-decoder fit on a tiny ``prior`` corpus: the shared trainer lowers its
reconstruction loss, the latents of people and expressions move apart, and a bad
configuration is refused."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tests.prior.conftest import make_prior_corpus

pytestmark = pytest.mark.usefixtures("variant")


@pytest.fixture(scope="module")
def tiny_prior_corpus(tmp_path_factory, ict_dir, variant_name):
    return make_prior_corpus(tmp_path_factory.mktemp("prior") / "corpus", ict_dir, 3)


def test_a_tiny_prior_fit_lowers_its_loss(tiny_prior_corpus, tmp_path):
    import torch

    from pica_mi.prior.generator import TriplaneGeneratorConfig
    from pica_mi.prior.method import PriorConfig, PriorMethod
    from pica_mi.train import Trainer, TrainerConfig

    torch.manual_seed(0)
    gen = TriplaneGeneratorConfig(latent_dim=8, plane_resolution=8, plane_channels=4,
                                  synthesis_width=8, decoder_hidden=(8,), n_samples=16)
    cfg = PriorConfig(generator=gen, batch_size=2, ray_grid=8, n_heldout_identities=1,
                      n_heldout_cameras=1)
    method = PriorMethod(tiny_prior_corpus, cfg)
    assert len(method.people) == 2 and len(method.segments) == 2
    u0 = method.model.u.detach().clone()
    run = tmp_path / "run"
    Trainer(run, method, TrainerConfig(iters=150, lr=1e-2, log_every=10, checkpoint_every=150,
                                       image_every=0, progress=False)).fit()
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    l2 = [r["l2"] for r in records if "l2" in r]
    assert len(l2) == 15 and np.mean(l2[-3:]) < 0.6 * l2[0], l2
    assert float((method.model.u.detach() - u0).abs().max()) > 1e-3   # the latents learn
    assert float(method.model.v.detach().abs().max()) > 1e-4
    mean = method.model.generator.mean_ws()
    assert torch.allclose(mean[0], method.model.u.detach().mean(0))
    p = method.predict(0, 0, method.data.frames(method.people[0], [method.segments[0]])[0][1],
                       method.data.splits.heldout_cameras[0])
    assert p["rgb"].shape == p["gt"].shape == (24, 24, 3) and np.isfinite(p["rgb"]).all()


def test_bad_prior_configurations_are_refused():
    from pica_mi.prior.method import PriorConfig

    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        PriorConfig(batch_size=0)
    with pytest.raises(ValueError, match="lambda_u, lambda_v and lambda_lpips"):
        PriorConfig(lambda_v=-1.0)
    assert PriorConfig(generator={"latent_dim": 16}).generator.latent_dim == 16


def test_patch_pixels_lie_inside_the_image_around_the_head():
    from pica_mi.prior.method import patch_pixels

    W, H = 50, 40
    mask = np.zeros((H, W), np.float32)
    mask[30:33, 44:47] = 1.0                          # a head near the bottom-right corner
    rng = np.random.default_rng(0)
    for _ in range(20):
        px = patch_pixels(rng, W, H, 8, 3, mask)
        ys, xs = np.divmod(px, W)
        assert px.shape == (64,) and len(set(px.tolist())) == 64
        assert ys.min() >= 0 and ys.max() < H and xs.max() < W
        assert set(np.diff(xs.reshape(8, 8), axis=1).ravel()) == {3}
        assert set(np.diff(ys.reshape(8, 8), axis=0).ravel()) == {3}
        assert xs.max() == W - 1 or xs.min() <= 44 <= xs.max()   # pushed inside, over it
        assert ys.min() <= 31 <= ys.max()
    with pytest.raises(ValueError, match="spans 22 pixels"):
        patch_pixels(rng, 20, 40, 8, 3)


def test_the_lpips_patch_term_enters_the_loss_and_its_gradient(tmp_path, ict_dir):
    import torch

    from pica_mi.metrics.lpips import lpips_weights_present
    from pica_mi.prior.generator import TriplaneGeneratorConfig
    from pica_mi.prior.method import PriorConfig, PriorMethod, srgb_torch

    if not lpips_weights_present("alex"):
        pytest.skip("LPIPS weights not converted (pica-mi assets lpips)")
    x = torch.tensor([0.0, 0.002, 0.2, 0.7, 1.0], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(srgb_torch, (x[1:4],))
    from pica_mi.capture.images import linear_to_srgb

    assert np.allclose(srgb_torch(x).detach().numpy(), linear_to_srgb(x.detach().numpy()))
    corpus = make_prior_corpus(tmp_path / "corpus", ict_dir, 2, n_cameras=3, size=36,
                               segments=("E001_neutral",), spp=1)
    gen = TriplaneGeneratorConfig(latent_dim=8, plane_resolution=8, plane_channels=4,
                                  synthesis_width=8, decoder_hidden=(8,), n_samples=8)
    grads = {}
    for weight in (0.0, 1.0):
        torch.manual_seed(0)
        method = PriorMethod(corpus, PriorConfig(
            generator=gen, batch_size=1, ray_grid=4, n_heldout_identities=0,
            n_heldout_cameras=0, lambda_lpips=weight, lpips_patch=32, lpips_stride=1))
        out = method.training_step(0, np.random.default_rng(3))
        out["loss"].backward()
        grads[weight] = torch.cat([p.grad.ravel() for p in method.model.generator.parameters()
                                   if p.grad is not None])
        if weight:
            assert 0 < float(out["lpips_patch"]) < 2
            loss, l2 = float(out["loss"].detach()), float(out["l2"])
            assert loss > l2 + 0.9 * float(out["lpips_patch"])
        else:
            assert "lpips_patch" not in out
    assert not torch.allclose(grads[0.0], grads[1.0])
    with pytest.raises(ValueError, match="lpips_patch must be >= 31"):
        PriorConfig(lambda_lpips=1.0, lpips_patch=16)


def test_a_smaller_prior_keeps_the_held_out_people(tiny_prior_corpus):
    from pica_mi.capture import Capture
    from pica_mi.prior.method import PriorConfig, prior_splits
    from pica_mi.pva.datamanager import read_corpus

    root, names = read_corpus(tiny_prior_corpus)
    cap = Capture.open(root / names[0])
    full = prior_splits(names, cap, PriorConfig(n_heldout_identities=1))
    small = prior_splits(names, cap, PriorConfig(n_heldout_identities=1, n_train_identities=1))
    assert small.heldout_identities == full.heldout_identities
    assert small.heldout_cameras == full.heldout_cameras
    assert len(full.train_identities) == 2 and len(small.train_identities) == 1
    assert set(small.train_identities) < set(full.train_identities)
    with pytest.raises(ValueError, match="--train-identities 3: only 2 people"):
        prior_splits(names, cap, PriorConfig(n_heldout_identities=1, n_train_identities=3))


@pytest.mark.usefixtures("serial_drjit")
def test_a_resumed_prior_fit_continues_where_it_stopped(tiny_prior_corpus, tmp_path):
    """Stopped at step 4 and resumed to 8, the prior ends where 8 steps in one go end: the
    generator, the latent tables and the logged losses."""
    import torch

    from pica_mi.prior.generator import TriplaneGeneratorConfig
    from pica_mi.prior.method import PriorConfig, PriorMethod
    from pica_mi.train import Trainer, TrainerConfig

    gen = TriplaneGeneratorConfig(latent_dim=8, plane_resolution=8, plane_channels=4,
                                  synthesis_width=8, decoder_hidden=(8,), n_samples=8)
    cfg = PriorConfig(generator=gen, batch_size=2, ray_grid=4, n_heldout_identities=1,
                      n_heldout_cameras=1)

    def fit(run, iters, resume=False):
        torch.manual_seed(0)
        method = PriorMethod(tiny_prior_corpus, cfg)
        Trainer(run, method, TrainerConfig(iters=iters, lr=1e-2, log_every=1,
                                           checkpoint_every=4, image_every=0,
                                           progress=False)).fit(resume=resume)
        return method

    whole = fit(tmp_path / "whole", 8)
    fit(tmp_path / "part", 4)
    resumed = fit(tmp_path / "part", 8, resume=True)
    a, b = whole.model.state_dict(), resumed.model.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert torch.allclose(a[k], b[k], rtol=1e-4, atol=1e-6), k

    def losses(run):
        return [json.loads(line)["l2"] for line in (run / "metrics.jsonl").read_text()
                .splitlines() if "l2" in json.loads(line)]

    assert len(losses(tmp_path / "part")) == 8
    assert np.allclose(losses(tmp_path / "part"), losses(tmp_path / "whole"), rtol=1e-4)
