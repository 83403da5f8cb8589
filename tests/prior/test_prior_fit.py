"""The prior's auto-decoder fit on a tiny ``prior`` corpus: the shared trainer lowers its
reconstruction loss, the latents of people and expressions move apart, and a bad
configuration is refused."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("variant")


@pytest.fixture(scope="module")
def tiny_prior_corpus(tmp_path_factory, ict_dir, variant_name):
    from pica_mi.synth.presets import preset, prior_segments
    from pica_mi.synth.synthesize import synthesize

    segs = prior_segments()
    cfg = preset("prior", head=str(ict_dir), n_identities=3, n_cameras=5, width=24, height=24,
                 spp=2, albedo_size=64, unwrap_size=32, coarse_vertices=400, hair_volume=False,
                 segments={k: segs[k] for k in ("E001_neutral", "V001_aa")})
    return synthesize(cfg, tmp_path_factory.mktemp("prior") / "corpus", progress=False)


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
    with pytest.raises(ValueError, match="lambda_u and lambda_v"):
        PriorConfig(lambda_v=-1.0)
    assert PriorConfig(generator={"latent_dim": 16}).generator.latent_dim == 16
