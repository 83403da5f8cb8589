"""``pica-mi report prior``: held-out people inverted and tuned, scored at cameras they were
never seen from over the head mask, with intervals over the people; references through the
same cameras; references that trained on the held-out people are refused."""
from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from tests.prior.conftest import make_prior_corpus

pytestmark = pytest.mark.usefixtures("variant")


@pytest.fixture(scope="module")
def corpus4(tmp_path_factory, ict_dir, variant_name):
    return make_prior_corpus(tmp_path_factory.mktemp("prior4") / "corpus", ict_dir, 4)


def _method(corpus):
    from pica_mi.prior.generator import TriplaneGeneratorConfig
    from pica_mi.prior.method import PriorConfig, PriorMethod

    torch.manual_seed(0)
    gen = TriplaneGeneratorConfig(latent_dim=8, plane_resolution=8, plane_channels=4,
                                  synthesis_width=8, decoder_hidden=(8,), n_samples=8)
    return PriorMethod(corpus, PriorConfig(generator=gen, n_heldout_identities=2,
                                           n_heldout_cameras=1))


def _config(**kw):
    from pica_mi.prior.invert import InversionConfig
    from pica_mi.prior.report import HeldoutConfig

    return HeldoutConfig(inversion=InversionConfig(steps=20, pti_steps=20, ray_grid=4), **kw)


def test_the_report_scores_each_held_out_person_away_from_the_inputs(corpus4, tmp_path):
    from pica_mi.metrics import mse_255
    from pica_mi.prior.report import heldout_report
    from pica_mi.pva.datamanager import frontal_order

    method = _method(corpus4)
    d = method.data
    people = d.splits.heldout_identities
    data = heldout_report(method, _config(), tmp_path / "rep", lpips=None, progress=False)
    assert data["people"] == people and len(people) == 2
    assert data["segment"] == "E001_neutral"
    assert data["input_cameras"] == frontal_order(d.cameras, d.splits.train_cameras)[:1]
    records = data["per_image"]
    assert not [r for r in records if r["camera"] in data["input_cameras"]]
    n_other = len(d.camera_ids) - 1
    for stage in ("inversion", "pti"):
        s = data["summary"][stage]
        assert s["other_cameras"]["n_images"] == 2 * n_other
        assert s["heldout_cameras"]["n_images"] == 2 * len(d.splits.heldout_cameras)
        psnr = [r["psnr"] for r in records if r["stage"] == stage]
        entry = s["other_cameras"]["psnr"]
        assert entry["mean"] == pytest.approx(np.mean(psnr))
        assert entry["ci95"][0] <= entry["mean"] <= entry["ci95"][1]
        assert sorted(entry["cluster_means"]) == people
    assert "against_inversion_mse" in data["summary"]["pti"]["heldout_cameras"]
    # the saved latent is what was scored, over the head mask
    person, cam = people[0], d.splits.heldout_cameras[0]
    ws = torch.load(tmp_path / "rep" / "latents" / f"{person}.pt")
    gen = method.model.generator
    assert ws.shape == (gen.num_ws, gen.latent_dim)
    frame = d.frames(person, ["E001_neutral"])[0][1]
    with torch.no_grad():
        o = gen.synthesize(ws, d.cameras[cam], d.head_pose(person, "E001_neutral", frame))
    bg = np.asarray(d.captures[person].background(cam), np.float32)[..., :3]
    rgb = o["rgb"].numpy() + (1 - o["alpha"].numpy())[..., None] * bg
    mask = d.mask(person, "E001_neutral", frame, cam)
    assert mask is not None and 0 < (mask > 0.5).mean() < 1
    gt = d.image(person, "E001_neutral", frame, cam).numpy()
    rec = next(r for r in records if r["stage"] == "inversion" and r["identity"] == person
               and r["camera"] == cam)
    assert rec["mse"] == pytest.approx(mse_255(rgb, gt, mask), rel=1e-6)
    assert rec["mse"] != pytest.approx(mse_255(rgb, gt), rel=1e-3)
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "| inversion | 2 |" in md and "| pti | 2 |" in md
    assert (tmp_path / "rep" / "heldout_people.png").stat().st_size > 1000
    assert json.loads((tmp_path / "rep" / "report.json").read_text())["people"] == people


def test_references_render_the_same_cameras_and_must_not_know_the_people(corpus4, tmp_path,
                                                                          monkeypatch):
    import pica_mi.pva.run as pva_run
    from pica_mi.prior.report import heldout_report

    method = _method(corpus4)
    d = method.data
    people = d.splits.heldout_identities
    seen = []

    def predict(sample):
        seen.append(sample)
        return {"rgb": 0.5 * d.image(sample.identity, sample.segment, sample.frame,
                                     sample.target).numpy()}

    def stub(heldout):
        return SimpleNamespace(data=SimpleNamespace(splits=SimpleNamespace(
            heldout_identities=heldout)), predict=predict)

    monkeypatch.setattr(pva_run, "open_run", lambda run, **kw: stub(people))
    data = heldout_report(method, _config(max_people=1, reference_views=2), tmp_path / "a",
                          references={"pva": "RUN"}, lpips=None, progress=False)
    assert data["people"] == people[:1]
    ref_inputs = data["reference_input_cameras"]
    assert len(set(ref_inputs)) == 2 and ref_inputs[0] == data["input_cameras"][0]
    assert len(seen) == len(d.camera_ids) - 2          # no method is scored at any input
    assert {s.target for s in seen} == set(data["other_cameras"])
    assert not set(ref_inputs) & set(data["other_cameras"])
    assert all(s.conditioning == ref_inputs for s in seen)
    ref = data["summary"]["pva"]["other_cameras"]
    assert ref["n_images"] == len(d.camera_ids) - 2 and ref["psnr"]["ci95"] is None
    assert data["summary"]["inversion"]["other_cameras"]["n_images"] == ref["n_images"]

    monkeypatch.setattr(pva_run, "open_run", lambda run, **kw: stub(people[1:]))
    with pytest.raises(ValueError, match="was trained on"):
        heldout_report(method, _config(), tmp_path / "b", references={"pva": "RUN"},
                       lpips=None, progress=False)
    assert not (tmp_path / "b").exists()


def test_bad_report_settings_are_refused(corpus4):
    from pica_mi.prior.report import input_cameras

    with pytest.raises(ValueError, match="--views must be >= 1"):
        _config(n_views=0)
    with pytest.raises(ValueError, match="--max-people"):
        _config(max_people=0)
    data = _method(corpus4).data
    two = input_cameras(data, 2, 6)
    assert len(set(two)) == 2 and two[0] == input_cameras(data, 1, 6)[0]
    with pytest.raises(ValueError, match="training cameras"):
        input_cameras(data, 9, 9)


def test_a_reference_fitted_on_the_priors_splits_holds_out_the_same(corpus4, tmp_path):
    """``fit pva --splits-from PRIOR``: the prior's held-out people and cameras, and the most
    frontal of its training cameras as the conditioning pool it lacks."""
    from pica_mi.pva.config import run_config
    from pica_mi.pva.datamanager import frontal_order
    from pica_mi.pva.run import create_run

    method = _method(corpus4)
    sp = method.data.splits
    assert sp.conditioning_cameras == []
    cfg = dataclasses.replace(run_config("small", "pva", None, None, None).with_networks(
        [8], 2), conditioning_pool=3, train_views=(1, 2))
    pva = create_run(corpus4, tmp_path / "pva", cfg, progress=False, splits=sp)
    got = pva.data.splits
    assert got.heldout_identities == sp.heldout_identities
    assert got.heldout_cameras == sp.heldout_cameras
    assert got.conditioning_cameras == frontal_order(method.data.cameras,
                                                     sp.train_cameras)[:3]
    assert json.loads((tmp_path / "pva" / "pva.json").read_text())["config"][
        "conditioning_pool"] == 3
