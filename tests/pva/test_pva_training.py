"""PVA end to end on a tiny synthetic corpus: splits, a training step's gradients (checked
against finite differences through N_feat, the pixel-aligned field and the integrator),
fit / eval / render / report from the command line, and bad input."""
from __future__ import annotations

import dataclasses

import json

import numpy as np
import pytest
import torch


def tiny_run_config(model="pva", aggregation="camera_summarized"):
    from pica_mi.pva.config import PVARunConfig
    from pica_mi.volume.config import GlobalCodeFieldConfig, PixelAlignedFieldConfig, VolumeConfig

    field = PixelAlignedFieldConfig(feature_channels=4, aggregation=aggregation, cf_hidden=(4,), cf_out=4,
                           cf_residual=True, n_frequencies=2, hidden=(8,))
    return PVARunConfig(name="tiny", model=model, field=field,
                        cnerf=GlobalCodeFieldConfig(code_size=4, n_frequencies=2, hidden=(8,)),
                        volume=VolumeConfig(n_samples=8), features={"kind": "shallow",
                                                                    "channels": [4, 8],
                                                                    "image_skip": True},
                        encoder_channels=(4, 8), batch_size=2, ray_grid=4, train_views=(1, 2),
                        conditioning_pool=3, iters=4, n_heldout_identities=1,
                        n_heldout_cameras=2)


@pytest.fixture(scope="session")
def tiny_corpus(tmp_path_factory, variant_name):
    from pica_mi.synth.synthesize import synthesize
    from pica_mi.synth.presets import preset

    cfg = preset("pva", n_identities=3, n_cameras=8, width=24, height=24, spp=2,
                 albedo_size=64, unwrap_size=64, coarse_vertices=500)
    return synthesize(cfg, tmp_path_factory.mktemp("pva") / "corpus", progress=False)


@pytest.fixture(scope="session")
def tiny_runs(tiny_corpus, tmp_path_factory, variant_name):
    """A PVA run and a cNeRF run, 4 steps each, through the trainer."""
    from pica_mi.pva.run import create_run
    from pica_mi.train import Trainer, TrainerConfig

    root = tmp_path_factory.mktemp("pva_runs")
    runs = {}
    for name, model in (("pva", "pva"), ("cnerf", "cnerf")):
        method = create_run(tiny_corpus, root / name, tiny_run_config(model), progress=False)
        Trainer(root / name, method, TrainerConfig(iters=4, checkpoint_every=2, log_every=1,
                                                   image_every=0, progress=False)).fit()
        runs[name] = root / name
    return runs


def test_splits_hold_out_identities_cameras_and_a_segment(tiny_corpus, variant):
    from pica_mi.pva.datamanager import read_corpus
    from pica_mi.pva.run import create_run

    method = create_run(tiny_corpus, tiny_corpus.parent / "splits_run", tiny_run_config(),
                        progress=False)
    sp = method.data.splits
    _, names = read_corpus(tiny_corpus)
    assert len(sp.heldout_identities) == 1 and sorted(sp.train_identities + sp.heldout_identities) == sorted(names)
    assert len(sp.heldout_cameras) == 2 and not set(sp.heldout_cameras) & set(sp.conditioning_cameras)
    assert len(sp.heldout_segments) == 1 and "neutral" not in sp.heldout_segments[0].lower()
    rng = np.random.default_rng(0)
    for s in method.data.sample(rng, 50, (1, 2)):
        assert s.identity in sp.train_identities and s.segment in sp.train_segments
        assert s.target in sp.train_cameras and s.target not in s.conditioning
        assert set(s.conditioning) <= set(sp.conditioning_cameras)
    unseen = method.data.samples_of("unseen-identities", 2)
    assert unseen and all(s.identity in sp.heldout_identities and s.target in sp.heldout_cameras
                          for s in unseen)
    # backgrounds: the estimate from the frames matches the rig's clean plate where the head
    # never is (the corners)
    cap = method.data.captures[sp.train_identities[0]]
    cam = method.data.camera_ids[0]
    plate = cap.background(cam)[..., :3]
    est = method.model.background.initial[0].permute(1, 2, 0).numpy()
    assert np.abs(est[:3, :3] - plate[:3, :3]).max() < 0.05
    # the learned residual acts where the background was seen, never where the head always is
    weight = method.model.background.residual_weight[0, 0].numpy()
    masks = [method.data.mask(i, s, f, cam) for i in sp.train_identities
             for s, f in method.data.frames(i, sp.train_segments)]
    always_head = np.min(np.stack(masks), 0) > 0.99
    assert always_head.any() and (weight[always_head] == 0).all()
    assert weight[0, 0] == 1.0


def test_grid_pixels_put_one_ray_in_each_cell():
    from pica_mi.pva.method import grid_pixels

    px = grid_pixels(np.random.default_rng(1), 64, 48, 16)
    assert px.shape == (256,) and len(set(px.tolist())) == 256
    x, y = px % 64, px // 64
    cells = set(zip((x // 4).tolist(), (y // 3).tolist()))
    assert len(cells) == 256


@pytest.mark.parametrize("model", ["pva", "cnerf"])
def test_training_loss_gradient_matches_finite_differences(tiny_corpus, variant, model):
    """d(loss)/d(weights of N_feat or the encoder, the background residual, a camera gain),
    through dr.wrap, the fused field adjoint and the integrator's replay, against central
    differences of the same deterministic step."""
    from pica_mi.pva.run import create_run

    cfg = tiny_run_config(model)
    cfg = dataclasses.replace(cfg, volume=dataclasses.replace(cfg.volume, stratified=False))
    method = create_run(tiny_corpus, tiny_corpus.parent / f"fd_{model}", cfg, progress=False)
    # one fixed sample; the target camera must not be the reference (its gain is fixed)
    d = method.data
    rng = np.random.default_rng(3)
    samples = [s for s in d.sample(rng, 20, (2,)) if d.camera_index[s.target] != 0][:1]
    from pica_mi.pva.method import grid_pixels
    pixels = grid_pixels(np.random.default_rng(4), *d.size, 4)
    s = samples[0]
    pose = d.head_pose(s.identity, s.segment, s.frame)
    gt = d.image(s.identity, s.segment, s.frame, s.target).reshape(-1, 3)[
        torch.from_numpy(pixels.astype(np.int64))]

    def loss():
        out = method.render(d.cameras[s.target], pose, method.field_inputs(s), pixels,
                            seed=1, camera_index=d.camera_index[s.target])
        return (out[:, 0, :3] - gt).pow(2).mean()

    net = method.model.features if model == "pva" else method.model.encoder
    first = next(p for p in net.parameters() if p.ndim > 1)
    cam = d.camera_index[s.target]
    checks = [(first, None), (method.model.background.residual, (cam,)),
              (method.model.colour.log_gain, (cam - 1,))]
    method.model.zero_grad()
    loss().backward()
    for param, where in checks:
        g = param.grad
        assert g is not None and g.abs().max() > 0
        if where is None:
            idx = tuple(int(v) for v in np.unravel_index(int(g.abs().argmax()), g.shape))
        else:
            sub = g[where]
            idx = where + tuple(int(v) for v in np.unravel_index(int(sub.abs().argmax()),
                                                                  sub.shape))
        eps = 1e-2 * max(1.0, float(param.detach()[idx].abs()))
        vals = []
        with torch.no_grad():
            for sgn in (1, -1):
                param[idx] += sgn * eps
                vals.append(float(loss()))
                param[idx] -= sgn * eps
        fd = (vals[0] - vals[1]) / (2 * eps)
        assert fd == pytest.approx(float(g[idx]), rel=0.1, abs=1e-6), (param.shape, idx)


@pytest.fixture(scope="module")
def cli_run(tiny_corpus, tmp_path_factory, variant_name):
    """A 3-step ``fit pva`` from the command line, with most of its options set."""
    from pica_mi.cli.main import main

    tmp_path = tmp_path_factory.mktemp("pva_cli")
    run = tmp_path / "cli_run"
    assert main(["fit", "pva", "--corpus", str(tiny_corpus), "--out", str(run), "--iters", "3",
                 "--samples", "8", "--ray-grid", "4", "--batch", "2", "--views", "1", "2",
                 "--conditioning-pool", "3", "--heldout-cameras", "2",
                 "--heldout-identities", "1", "--checkpoint-every", "2", "--image-skip", "off",
                 "--hidden", "8", "--cf-residual", "off", "--frequencies", "3",
                 "--quiet"]) == 0
    return run


def test_fit_from_the_command_line_records_its_options(cli_run):
    run = cli_run
    lines = (run / "metrics.jsonl").read_text().splitlines()
    last = json.loads(lines[-1])
    assert last["step"] == 3
    assert 0.0 < last["opacity"] < 1.0      # the rays' mean alpha: a volume, not empty
    assert sorted(p.name for p in (run / "checkpoints").glob("*.pt"))[-1] == "step_00000003.pt"
    info = json.loads((run / "pva.json").read_text())
    assert info["method"] == "pva" and info["config"]["ray_grid"] == 4
    assert info["config"]["features"]["image_skip"] is False
    assert info["config"]["field"]["hidden"] == [8] == info["config"]["cnerf"]["hidden"]
    assert info["config"]["field"]["cf_residual"] is False
    assert info["config"]["field"]["n_frequencies"] == 3 == info["config"]["cnerf"]["n_frequencies"]
    from pica_mi.pva.config import run_config

    assert run_config("small").features["image_skip"] is True


def test_another_seed_takes_the_test_set_of_a_run(cli_run, tiny_corpus, tmp_path):
    from pica_mi.cli.main import main

    run = cli_run
    # another seed on the same test set: the splits come from the first run
    seeded = tmp_path / "cli_run_seed1"
    assert main(["fit", "pva", "--corpus", str(tiny_corpus), "--out", str(seeded),
                 "--iters", "1", "--samples", "8", "--ray-grid", "4", "--batch", "1",
                 "--views", "1", "--hidden", "8", "--seed", "1", "--splits-from", str(run),
                 "--quiet"]) == 0
    assert json.loads((seeded / "splits.json").read_text()) == \
        json.loads((run / "splits.json").read_text())
    info1 = json.loads((seeded / "pva.json").read_text())
    assert info1["seed"] == 1 and info1["config"]["conditioning_pool"] == 3
    assert info1["config"]["n_heldout_cameras"] == 2


def test_train_on_rest_grows_the_training_people_keeping_the_test_set(cli_run, tiny_corpus,
                                                                      tmp_path):
    from pica_mi.cli.main import main
    from pica_mi.pva.config import run_config

    run = cli_run
    # the same test set, more people: splits that train on one person, grown to the rest
    first = json.loads((run / "splits.json").read_text())
    few = {**first, "train_identities": first["train_identities"][:1]}
    (tmp_path / "few.json").write_text(json.dumps(few))
    grown = tmp_path / "cli_run_rest"
    assert main(["fit", "pva", "--corpus", str(tiny_corpus), "--out", str(grown),
                 "--iters", "1", "--samples", "8", "--ray-grid", "4", "--batch", "1",
                 "--views", "1", "--hidden", "8", "--splits-from", str(tmp_path / "few.json"),
                 "--train-on-rest", "--quiet"]) == 0
    rest = json.loads((grown / "splits.json").read_text())
    assert len(first["train_identities"]) == 2
    assert sorted(rest["train_identities"]) == sorted(first["train_identities"])
    assert rest["heldout_identities"] == first["heldout_identities"]
    assert rest["heldout_cameras"] == first["heldout_cameras"]
    assert "image_skip" not in run_config("paper").features


def test_eval_from_the_command_line(tiny_runs, tmp_path):
    from pica_mi.cli.main import main

    out = tmp_path / "metrics.json"
    assert main(["eval", str(tiny_runs["pva"]), "--split", "unseen-identities", "--views", "2",
                 "--out", str(out), "--lpips", "none", "--quiet"]) == 0
    m = json.loads(out.read_text())["unseen-identities"]
    assert {"mse", "psnr", "ssim", "n_images"} <= set(m) and m["views"] == 2 and m["n_images"] > 0
    assert (tmp_path / "metrics_unseen-identities_grid.png").exists()
    # the test cameras' colour came from their plates (the pva preset records them as the
    # cameras do), with its error against the synthetic truth
    colour = m["heldout_colour"]
    assert colour["method"] == "plates"
    from pica_mi.pva.datamanager import PVASplits
    held = PVASplits.load(tiny_runs["pva"] / "splits.json").heldout_cameras
    assert sorted(colour["cameras"]) == sorted(held)
    assert 0 <= colour["response_error"] and 0 < colour["response_error_of_gain_1"]


def test_render_pva_of_a_new_person_from_posed_photos(tiny_runs, tmp_path, variant_name):
    from pica_mi.capture.images import write_image
    from pica_mi.cli.main import main

    # a new person from two posed photos
    from pica_mi.pva.run import open_run
    method = open_run(tiny_runs["pva"], progress=False)
    sp = method.data.splits
    ident = sp.heldout_identities[0]
    seg, frame = method.data.frames(ident, sp.train_segments)[0]
    cams = sp.conditioning_cameras[:2]
    paths = []
    for c in cams:
        paths.append(str(write_image(tmp_path / f"in_{c}.exr",
                                     method.data.image(ident, seg, frame, c).numpy())))
    rdir = tmp_path / "render"
    assert main(["render", "pva", str(tiny_runs["pva"]), "--inputs", *paths, "--cameras", *cams,
                 "--orbit", "3", "--out", str(rdir), "--formats", "png,exr,gif", "--quiet"]) == 0
    names = {p.name for p in rdir.iterdir()}
    assert {"orbit000.png", "orbit000_alpha.png", "orbit000_depth.png", "orbit000_depth_mm.exr",
            "orbit.gif"} <= names
    from pica_mi.capture.images import read_image
    depth = read_image(rdir / "orbit000_depth_mm.exr")[..., 0]
    alpha = read_image(rdir / "orbit000_alpha.exr")[..., 0]
    assert np.isfinite(depth).all() and (depth[alpha > 0.5] > 100).all()  # mm from the camera


def test_report_pva_from_the_command_line(tiny_runs, tmp_path):
    from pica_mi.cli.main import main

    rep = tmp_path / "report"
    assert main(["report", "pva", f"pva={tiny_runs['pva']}", f"cnerf={tiny_runs['cnerf']}",
                 "--out", str(rep), "--views", "1", "2", "--lpips", "none", "--quiet"]) == 0
    data = json.loads((rep / "report.json").read_text())
    assert set(data["table"]) == {"pva", "cnerf"}
    assert data["table"]["cnerf"]["mse_vs_cnerf"] == pytest.approx(1.0)
    assert data["table"]["cnerf"]["mse_face_vs_cnerf"] == pytest.approx(1.0)
    # the face is where the error is: its MSE exceeds the whole image's
    assert data["table"]["pva"]["mse_face"] > data["table"]["pva"]["mse"]
    # the regions' shares add up to the whole-image MSE
    row = data["table"]["pva"]
    assert row["mse_silhouette"] + row["mse_head"] + row["mse_background"] == \
        pytest.approx(row["mse"], rel=1e-9)
    assert min(row["mse_silhouette"], row["mse_head"]) > 0
    assert 0.0 <= row["opacity_head"] <= 1.0
    from pica_mi.pva.report import _markdown

    assert "Empty volumes" not in _markdown(data)
    data["table"]["cnerf"]["opacity_head"] = 0.01     # a fit left with the plates alone
    assert "**Empty volumes**: `cnerf` render" in _markdown(data)
    assert set(data["views"]["pva"]) == {"1", "2"}
    text = (rep / "report.md").read_text()
    assert "cNeRF" in text and "camera-summarized (residual N_cf)" in text
    assert data["runs"]["pva"]["network"] == "16-8-4"  # phi (l = 2): 12, 4 features; N 8 wide
    assert (rep / "views.png").exists() and (rep / "pva_2views_grid.png").exists()
    # image-by-image comparison of the two runs, at both view counts, on the same images
    pairs = {(p["views"], p["key"]): p for p in data["paired"]}
    assert set(pairs) == {(1, "mse"), (2, "mse"), (1, "mse_face"), (2, "mse_face")}
    p2 = pairs[(2, "mse")]
    assert (p2["a"], p2["b"]) == ("pva", "cnerf") and p2["n"] == data["table"]["pva"]["n_images"]
    assert p2["mean_diff"] == pytest.approx(data["table"]["pva"]["mse"]
                                            - data["table"]["cnerf"]["mse"], rel=1e-6, abs=1e-6)
    assert p2["ratio"] == pytest.approx(data["table"]["pva"]["mse_vs_cnerf"], rel=1e-6)
    assert p2["diff_ci95"][0] <= p2["mean_diff"] <= p2["diff_ci95"][1]
    assert "Paired comparison" in text and "per_image" not in data["table"]["pva"]
    # the per-image MSEs are kept, one record per image, averaging to the table's MSE
    kept = data["per_image"]["pva"]["2"]
    assert len(kept) == data["table"]["pva"]["n_images"] and set(kept[0]) == {"name", "mse",
                                                                             "mse_face"}
    assert np.mean([r["mse"] for r in kept]) == pytest.approx(data["table"]["pva"]["mse"])
    assert data["runs"]["pva"]["seed"] == json.loads(
        (tiny_runs["pva"] / "pva.json").read_text())["seed"]
    assert data["seeds"] == [] and "Across training seeds" not in text  # one seed per method
    assert "## Where the error is" in text
    assert data["table"]["pva"]["cnerf_reference"] == "cnerf"
    assert data["runs"]["pva"]["trained_on"] == data["runs"]["cnerf"]["trained_on"]
    # one cNeRF: the ratio cells do not name it
    assert "| people trained on |" in text and "1.000 (`cnerf`)" not in text
    # views rows name their run: two runs of one method (other seeds) stay apart
    assert "(`cnerf`) | 1 |" in text and "(`pva`) | 2 |" in text


@pytest.mark.parametrize("argv, message", [
    (["fit", "pva", "--corpus", "{tmp}", "--out", "{tmp}/r"], "not a corpus"),
    (["fit", "pva", "--out", "{tmp}/r"], "--corpus is required"),
    (["fit", "pva", "--corpus", "{tmp}", "--out", "{tmp}/r", "--hidden", "0"],
     "--hidden widths must be >= 1"),
    (["fit", "pva", "--corpus", "{corpus}", "--out", "{tmp}/r", "--aggregation", "mean",
      "--cf-depth", "on"], "cf_depth feeds N_cf"),
    (["fit", "pva", "--corpus", "{corpus}", "--out", "{tmp}/r", "--splits-from",
      "{tmp}/bogus_splits.json"], "the splits name what the corpus does not have: "
                                  "identities nobody"),
    (["fit", "pva", "--corpus", "{corpus}", "--out", "{tmp}/r", "--splits-from", "{tmp}"],
     "splits.json: missing"),
    (["fit", "pva", "--corpus", "{corpus}", "--out", "{tmp}/r", "--train-on-rest"],
     "--train-on-rest needs --splits-from"),
    (["fit", "pva", "--corpus", "{corpus}", "--out", "{tmp}/r", "--frequencies", "0"],
     "--frequencies must be >= 1"),
    (["eval", "{pva}", "--split", "unseen-identities", "--samples", "0", "--out",
      "{tmp}/m.json"], "--samples must be >= 1"),
    (["report", "pva", "a={pva}@x", "--out", "{tmp}/o"], "samples per ray after '@'"),
    (["eval", "{pva}", "--split", "bogus", "--out", "{tmp}/m.json"], "unknown split 'bogus'"),
    (["eval", "{pva}", "--split", "unseen-identities", "--views", "9", "--out", "{tmp}/m.json",
      "--lpips", "none"], "conditioning pool has 3 cameras"),
    (["render", "pva", "{pva}", "--inputs", "{tmp}/a.png", "--out", "{tmp}/o"],
     "need as many --cameras"),
    (["render", "pva", "{tmp}", "--out", "{tmp}/o"], "not a PVA run"),
    (["report", "pva", "{tmp}", "--out", "{tmp}/o"], "not a PVA run"),
])
def test_bad_input_gives_one_error_line(tiny_corpus, tiny_runs, tmp_path, capsys, argv,
                                       message):
    from pica_mi.cli.main import main

    argv = [a.replace("{tmp}", str(tmp_path)).replace("{pva}", str(tiny_runs["pva"]))
            .replace("{corpus}", str(tiny_corpus)) for a in argv]
    bogus = json.loads((tiny_runs["pva"] / "splits.json").read_text())
    bogus["heldout_identities"] = ["nobody"]
    (tmp_path / "bogus_splits.json").write_text(json.dumps(bogus))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pica-mi: error:") and message in err[0], err


def test_more_samples_per_ray_at_evaluation(tiny_corpus, tiny_runs, tmp_path):
    """``eval --samples`` and ``report pva LABEL=RUN@N`` render a run with another n_s than it
    was trained with; the report names it and caches it apart."""
    from pica_mi.cli.main import main
    from pica_mi.pva.run import open_run

    method = open_run(tiny_runs["pva"], progress=False, n_samples=32)
    assert method.cfg.volume.n_samples == 32 and method.renderer.volume.n_samples == 32
    assert open_run(tiny_runs["pva"], progress=False).cfg.volume.n_samples == 8
    with pytest.raises(ValueError, match="samples per ray must be >= 1"):
        open_run(tiny_runs["pva"], progress=False, n_samples=0)

    out = tmp_path / "m32.json"
    assert main(["eval", str(tiny_runs["pva"]), "--split", "unseen-identities", "--views", "2",
                 "--samples", "32", "--out", str(out), "--lpips", "none", "--quiet"]) == 0
    m32 = json.loads(out.read_text())["unseen-identities"]
    assert m32["samples_per_ray"] == 32

    rep = tmp_path / "report"
    assert main(["report", "pva", f"pva={tiny_runs['pva']}", f"pva32={tiny_runs['pva']}@32",
                 f"cnerf={tiny_runs['cnerf']}", "--out", str(rep), "--views", "2",
                 "--lpips", "none", "--reuse", "--quiet"]) == 0
    data = json.loads((rep / "report.json").read_text())
    assert data["runs"]["pva32"]["samples_per_ray"] == 32
    assert data["runs"]["pva32"]["trained_samples_per_ray"] == 8
    assert data["runs"]["pva"]["samples_per_ray"] == 8
    assert data["table"]["pva32"]["mse"] == pytest.approx(m32["mse"], abs=0.006)  # 2 decimals
    assert data["table"]["pva32"]["mse"] != data["table"]["pva"]["mse"]
    text = (rep / "report.md").read_text()
    assert "32 samples per ray (trained with 8) (`pva32`)" in text
    assert "samples per ray as named" in text
    keys = sorted(f.name for f in (tiny_runs["pva"] / "evaluations").glob("*2views*.json"))
    assert any("_32samples_" in k for k in keys) and any("_32samples_" not in k for k in keys)


def test_training_time_leaves_out_the_pause_before_a_resume(tmp_path):
    from pica_mi.pva.report import training_summary

    recs = [{"step": s, "time": 1000.0 + 6.0 * s} for s in range(0, 101, 25)]
    # stopped at step 100, resumed an hour later (first record at 125), and a repeated record
    recs += [{"step": s, "time": 1600.0 + 3600.0 + 6.0 * (s - 100)} for s in range(125, 201, 25)]
    recs.insert(5, {"step": 100, "time": 1610.0})
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    summary = training_summary(tmp_path)
    assert summary["steps"] == 200
    assert summary["minutes"] == pytest.approx((600 + 450) / 60.0, abs=0.1)
    assert training_summary(tmp_path / "missing") == {}


def test_paired_comparison_matches_images_by_name():
    from pica_mi.pva.report import paired_comparison

    b = [{"name": f"img{k}", "mse": 10.0 + k} for k in range(20)]
    a = [{"name": f"img{k}", "mse": 13.0 + k} for k in reversed(range(20))]
    a.append({"name": "only_in_a", "mse": 1e6})
    c = paired_comparison(a, b)
    assert c["n"] == 20 and c["mean_diff"] == pytest.approx(3.0)
    assert c["diff_ci95"] == pytest.approx([3.0, 3.0]) and c["a_better"] == 0.0
    assert c["ratio"] == pytest.approx(sum(13.0 + k for k in range(20))
                                       / sum(10.0 + k for k in range(20)))
    assert c["ratio_ci95"][0] < c["ratio"] < c["ratio_ci95"][1]
    # mixed signs: the interval straddles zero and the share of wins is counted
    a2 = [{"name": r["name"], "mse": r["mse"] + (1.0 if k % 2 else -1.0)} for k, r in enumerate(b)]
    c2 = paired_comparison(a2, b)
    assert c2["a_better"] == 0.5 and c2["diff_ci95"][0] < 0.0 < c2["diff_ci95"][1]
    assert paired_comparison(a[:1], b) is None


def test_runs_of_several_seeds_are_compared_seed_by_seed():
    """Runs that differ only in their seed form a group; two groups are compared on their
    common seeds with a t interval over the seeds, not over the images."""
    from scipy.stats import t

    from pica_mi.pva.report import _markdown, seed_comparisons, seed_groups

    base = {"model": "pva", "corpus": "c54", "trained_on": ["a", "b"], "network": "32-32-4",
            "frequencies": 4, "hidden": [32, 32], "samples_per_ray": 64,
            "trained_samples_per_ray": 64, "checkpoint_step": 6000}
    meta = {"cs0": {**base, "method": "cs", "seed": 0}, "mean0": {**base, "method": "mean", "seed": 0},
            "cs1": {**base, "method": "cs", "seed": 1}, "mean1": {**base, "method": "mean", "seed": 1},
            "cs2": {**base, "method": "cs", "seed": 2}, "mean2": {**base, "method": "mean", "seed": 2},
            "cs2_again": {**base, "method": "cs", "seed": 2},     # a repeat of one seed
            "cs_l8": {**base, "method": "cs", "seed": 1, "frequencies": 8},  # another setting
            "cnerf0": {**base, "method": "cnerf", "model": "cnerf", "seed": 0},
            "old": {**base, "method": "mean"}}                     # no seed recorded
    assert seed_groups(meta) == [["cs0", "cs1", "cs2"], ["mean0", "mean1", "mean2"]]

    gap = {0: -5.0, 1: 1.0, 2: -2.0}       # cs minus mean, per seed

    def records(level):
        return [{"name": f"img{k}", "mse": level + (k % 3)} for k in range(6)]

    images = {lab: {2: records(100.0 + (gap[m["seed"]] if m["method"] == "cs" else 0.0)),
                    1: records(90.0)}
              for lab, m in meta.items() if m.get("seed") is not None}
    images["mean1"][2] = list(reversed(images["mean1"][2]))   # matched by name, not order
    comparisons = seed_comparisons(meta, images)
    assert [c["views"] for c in comparisons] == [1, 2]
    c = comparisons[1]
    assert (c["a"], c["b"], c["seeds"]) == ("cs0", "mean0", [0, 1, 2])
    assert c["a_runs"] == ["cs0", "cs1", "cs2"] and c["b_runs"] == ["mean0", "mean1", "mean2"]
    assert c["per_seed_diff"] == pytest.approx([-5.0, 1.0, -2.0])
    d = np.array([-5.0, 1.0, -2.0])
    half = t.ppf(0.975, 2) * d.std(ddof=1) / np.sqrt(3)
    assert c["mean_diff"] == pytest.approx(-2.0)
    assert c["diff_ci95"] == pytest.approx([-2.0 - half, -2.0 + half])
    assert c["diff_ci95"][0] < 0.0 < c["diff_ci95"][1]  # 2 of 3 seeds are not enough here
    assert c["a_better_seeds"] == 2
    assert c["per_seed_ratio"][1] == pytest.approx(102.0 / 101.0)
    assert comparisons[0]["per_seed_diff"] == pytest.approx([0.0, 0.0, 0.0])
    # one seed in common is no comparison
    assert seed_comparisons({k: meta[k] for k in ("cs0", "cs1", "mean0")}, images) == []

    data = {"table_views": 2, "views": {}, "paired": [], "runs": meta, "table": {},
            "seeds": comparisons}
    text = _markdown(data)
    assert "## Across training seeds" in text
    assert "| `cs0`, `cs1`, `cs2` | `mean0`, `mean1`, `mean2` | 2 | 0, 1, 2 | -5.00, +1.00, " \
           "-2.00 | -2.00 |" in text and "| 2 of 3 |" in text


def test_each_run_is_compared_with_the_cnerf_trained_on_the_same_people():
    from pica_mi.pva.report import cnerf_references

    few, many = ["a", "b"], ["a", "b", "c", "d"]
    meta = {"pva": {"model": "pva", "corpus": "c24", "trained_on": few},
            "cnerf": {"model": "cnerf", "corpus": "c24", "trained_on": list(reversed(few))},
            "pva_many": {"model": "pva", "corpus": "c54", "trained_on": many},
            "cnerf_many": {"model": "cnerf", "corpus": "c54", "trained_on": many},
            "other": {"model": "pva", "corpus": "elsewhere", "trained_on": few}}
    # no cNeRF trained on the same people: no ratio (another corpus's cNeRF is no reference)
    assert cnerf_references(meta) == {"pva": "cnerf", "cnerf": "cnerf",
                                      "pva_many": "cnerf_many", "cnerf_many": "cnerf_many"}
    assert cnerf_references({"pva": meta["pva"]}) == {}
    # the same people: the cNeRF with the same encoding, widths and samples per ray first
    net = {"model": "pva", "corpus": "c54", "trained_on": many}
    tuned = {"pva_l8": {**net, "frequencies": 8, "hidden": [32, 32], "samples_per_ray": 64},
             "cnerf_l4": {**net, "model": "cnerf", "frequencies": 4, "hidden": [32, 32],
                          "samples_per_ray": 64},
             "cnerf_l8": {**net, "model": "cnerf", "frequencies": 8, "hidden": [32, 32],
                          "samples_per_ray": 64},
             "pva_l4": {**net, "frequencies": 4, "hidden": [32, 32], "samples_per_ray": 64},
             "pva_l4_128": {**net, "frequencies": 4, "hidden": [32, 32],
                            "samples_per_ray": 128}}
    refs = cnerf_references(tuned)
    assert refs["pva_l8"] == "cnerf_l8" and refs["pva_l4"] == "cnerf_l4"
    assert refs["pva_l4_128"] == "cnerf_l4"  # no exact match: the first on the same people

    from pica_mi.pva.report import _markdown

    row = {"mse": 50.0, "psnr": 30.0, "ssim": 0.9, "n_images": 3}
    data = {"table_views": 2, "views": {}, "paired": [],
            "runs": {lab: {**m, "method": lab} for lab, m in meta.items()},
            "table": {lab: {**row, "mse_vs_cnerf": 0.5, "cnerf_reference": ref}
                      for lab, ref in cnerf_references(meta).items()}}
    text = _markdown(data)
    assert "0.500 (`cnerf_many`)" in text and "0.500 (`cnerf`)" in text
    assert "| 4 |" in text  # people trained on


def test_report_reuses_evaluations_of_the_same_checkpoint(tiny_runs, tmp_path, monkeypatch):
    from pica_mi.pva import report
    from pica_mi.pva import run as pva_run

    runs = {"pva": tiny_runs["pva"], "cnerf": tiny_runs["cnerf"]}
    first = report.pva_report(runs, tmp_path / "a", views=(1, 2), lpips=None, progress=False)
    assert (tiny_runs["pva"] / "evaluations").is_dir()

    def evaluated_again(*args, **kw):
        raise AssertionError("evaluated again")

    monkeypatch.setattr(pva_run, "evaluate", evaluated_again)
    second = report.pva_report(runs, tmp_path / "b", views=(1, 2), lpips=None, progress=False,
                               reuse=True)
    for label in runs:
        assert second["table"][label]["mse"] == first["table"][label]["mse"]
        assert second["table"][label]["reused"] is True
    assert (tmp_path / "b" / "pva_2views_grid.png").exists()
    # another image count is another evaluation; without reuse everything is made again
    with pytest.raises(AssertionError, match="evaluated again"):
        report.pva_report(runs, tmp_path / "c", views=(2,), max_images=1, lpips=None,
                          progress=False, reuse=True)
    with pytest.raises(AssertionError, match="evaluated again"):
        report.pva_report(runs, tmp_path / "d", views=(1, 2), lpips=None, progress=False)
    # an evaluation cached without its per-image records (an older report) is made again
    for f in (tiny_runs["pva"] / "evaluations").glob("*2views*.json"):
        old = json.loads(f.read_text())
        old.pop("per_image")
        f.write_text(json.dumps(old))
    with pytest.raises(AssertionError, match="evaluated again"):
        report.pva_report({"pva": tiny_runs["pva"]}, tmp_path / "f", views=(2,),
                          lpips=None, progress=False, reuse=True)
    # a damaged cached evaluation is made again, not read
    for f in (tiny_runs["pva"] / "evaluations").glob("*1views*.json"):
        f.write_text("{not json")
    with pytest.raises(AssertionError, match="evaluated again"):
        report.pva_report({"pva": tiny_runs["pva"]}, tmp_path / "e", views=(1,),
                          table_views=1, lpips=None, progress=False, reuse=True)


def test_a_corpus_in_the_real_layout_is_prepared_person_by_person_and_scored_on_its_masks(
        tiny_corpus, tiny_runs, tmp_path, capsys):
    import json

    from pica_mi.capture import Capture
    from pica_mi.cli.main import main as cli
    from pica_mi.synth.real_layout import to_real_layout

    real = to_real_layout(tiny_corpus, tmp_path / "real")
    names = json.loads((real / "corpus.json").read_text())["identities"]
    assert all(not (real / n / "masks").exists() for n in names)
    assert cli(["prepare", str(real), "--quiet"]) == 0
    assert capsys.readouterr().out.count("masks written") == len(names)
    for n in names:
        est, tru = Capture.open(real / n), Capture.open(tiny_corpus / n)
        for s, f in list(tru.frames())[:2]:
            for c in tru.camera_ids:
                a, b = est.mask(s, f, c) >= 0.5, tru.mask(s, f, c) >= 0.5
                assert (a & b).sum() / (a | b).sum() > 0.85
    run = str(tiny_runs["pva"])
    common = ["eval", run, "--split", "unseen-identities", "--views", "1", "--lpips", "none",
              "--max-images", "2", "--quiet"]
    assert cli(common + ["--out", str(tmp_path / "own.json")]) == 0
    assert cli(common + ["--out", str(tmp_path / "est.json"), "--masks-from", str(real)]) == 0
    own = json.loads((tmp_path / "own.json").read_text())["unseen-identities"]
    est = json.loads((tmp_path / "est.json").read_text())["unseen-identities"]
    assert own["mse"] == pytest.approx(est["mse"])  # the whole image does not change
    assert own["mse_face"] != pytest.approx(est["mse_face"], rel=1e-6)


def test_fit_pva_reads_a_distorted_corpus_at_a_size_and_refuses_it_without(tiny_corpus,
                                                                          tmp_path, capsys):
    import json

    from pica_mi.cli.main import main as cli
    from pica_mi.synth.real_layout import to_real_layout

    real = to_real_layout(tiny_corpus, tmp_path / "real", distortion=[0.05, 0, 0, 0, 0])
    fit = ["fit", "pva", "--corpus", str(real), "--quiet", "--iters", "2", "--samples", "8",
           "--ray-grid", "4", "--batch", "1", "--views", "1", "--conditioning-pool", "3",
           "--heldout-cameras", "2", "--heldout-identities", "1", "--hidden", "8",
           "--image-every", "0"]
    assert cli(fit + ["--out", str(tmp_path / "a")]) == 2
    assert "has lens distortion" in capsys.readouterr().err and not (tmp_path / "a").exists()
    assert cli(fit + ["--out", str(tmp_path / "b"), "--size", "16"]) == 0
    info = json.loads((tmp_path / "b" / "pva.json").read_text())
    assert info["image_size"] == 16 and info["data"]["size"] == [16, 16]
    assert cli(["eval", str(tmp_path / "b"), "--split", "unseen-identities", "--views", "1",
                "--lpips", "none", "--max-images", "2", "--out", str(tmp_path / "m.json"),
                "--masks-from", str(tiny_corpus), "--quiet"]) == 0
    m = json.loads((tmp_path / "m.json").read_text())["unseen-identities"]
    assert m["n_images"] == 2 and np.isfinite(m["mse_face"])


def test_a_run_file_naming_its_corpus_relatively_is_the_same_setting(tiny_runs, tmp_path,
                                                                      monkeypatch):
    """A run whose pva.json names the corpus relative to where it was made (as committed
    records do) groups with a run of the same setting that names it absolutely."""
    import os
    import shutil

    from pathlib import Path

    from pica_mi.pva.report import pva_report, seed_groups

    other = tmp_path / "seed1"
    shutil.copytree(tiny_runs["pva"], other)
    info = json.loads((other / "pva.json").read_text())
    corpus = Path(info["corpus"])
    monkeypatch.chdir(corpus.parent)
    info["corpus"], info["seed"] = os.path.relpath(corpus, corpus.parent), 1
    (other / "pva.json").write_text(json.dumps(info))
    data = pva_report({"s0": tiny_runs["pva"], "s1": other}, tmp_path / "report", views=(2,),
                      lpips=None, progress=False)
    assert data["runs"]["s0"]["corpus"] == data["runs"]["s1"]["corpus"] == str(corpus.resolve())
    assert seed_groups(data["runs"]) == [["s0", "s1"]]
