"""HFA-GP on a tiny talking-head video and a tiny untrained prior: the video's splits and
driver inputs, the two stages (the generator untouched in stage one, tuned in stage two), a
fit that lowers its loss, the basis initialised from inversions, resume, and the command
line from fit to eval and render."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("variant")


def _method(video, prior_dir, **kw):
    import torch

    from pica_mi.hfagp.config import MonocularConfig
    from pica_mi.hfagp.datamanager import MonocularData
    from pica_mi.hfagp.method import MonocularMethod
    from pica_mi.prior.generator import load_generator

    base = dict(k=4, batch_size=2, ray_grid=6, encoder_size=16, basis_init="random",
                drivers=("rgb",))
    base.update(kw)
    cfg = MonocularConfig(**base)
    torch.manual_seed(0)
    return MonocularMethod(MonocularData(video, cfg.encoder_size, cfg.audio_window),
                           load_generator(prior_dir), cfg)


def test_the_video_its_splits_and_driver_inputs(tiny_video):
    from pica_mi.hfagp.datamanager import MonocularData

    d = MonocularData(tiny_video, encoder_size=16, audio_window=4)
    assert d.camera_id == "000000" and len(d.offview_cameras) == 5
    assert d.train_frames and d.heldout_frames
    assert {f.segment for f in d.train_frames} == {"SEN_train"}
    assert {f.segment for f in d.heldout_frames} == {"SEN_test_01"}
    fr = d.train_frames[3]
    x = d.rgb_input(fr)
    assert x.shape == (3, 16, 16) and -1.0 <= float(x.min()) and float(x.max()) <= 1.0
    assert "jawOpen" in d.coefficient_names
    coeffs = np.stack([d.coefficients(f).numpy() for f in d.train_frames])
    assert coeffs[:, d.coefficient_names.index("jawOpen")].max() > 0.1   # the mouth moves
    mel = d.audio_input(fr)
    assert mel.shape == (4, 32, 80)
    first = d.audio_input(d.train_frames[0])
    assert np.array_equal(first[0].numpy(), first[1].numpy())     # the clip's start repeated
    items = d.offview_items()
    assert items and all(cam in d.offview_cameras for _, cam in items)
    box = d.head_box(fr)
    assert box is not None and 0 <= box[0] < box[2] <= 32 and 0 <= box[1] < box[3] <= 32
    pix = d.sample_pixels(np.random.default_rng(0), fr, 4)
    ys, xs = np.divmod(pix.astype(int), 32)
    assert ((xs >= box[0]) & (xs < box[2]) & (ys >= box[1]) & (ys < box[3])).all()


def test_stage_one_leaves_the_generator_and_stage_two_tunes_it(tiny_video, tiny_prior_dir,
                                                               tmp_path):
    import torch

    from pica_mi.train import Trainer, TrainerConfig
    from pica_mi.train.checkpoint import load_checkpoint

    method = _method(tiny_video, tiny_prior_dir, drivers=("rgb", "3dmm", "audio"),
                     finetune_from=20)
    start = {k: v.clone() for k, v in method.model.state_dict().items()}
    run = tmp_path / "run"
    Trainer(run, method, TrainerConfig(iters=40, lr=3e-3, log_every=5, checkpoint_every=20,
                                       keep_checkpoints=2, image_every=0, progress=False,
                                       param_groups={"generator.": 0.3})).fit()
    at20 = load_checkpoint(run / "checkpoints" / "step_00000020.pt")["model"]
    gen = [k for k in start if k.startswith("generator.")]
    assert gen and all(torch.equal(at20[k], start[k]) for k in gen)
    for part in ("basis.raw", "encoders.rgb.", "encoders.3dmm.", "encoders.audio."):
        keys = [k for k in start if k.startswith(part)]
        assert any(not torch.equal(at20[k], start[k]) for k in keys), part
    end = method.model.state_dict()
    assert any(not torch.equal(end[k], start[k]) for k in gen)
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["stage"] for r in records][:4] == [1.0] * 4 and records[-1]["stage"] == 2.0


def test_a_tiny_fit_lowers_its_error(tiny_video, tiny_prior_dir, tmp_path):
    """40 steps from the start of stage two lower the full-image error of fixed training
    frames (13 % when written; a broken gradient leaves it or raises it)."""
    from pica_mi.train import Trainer, TrainerConfig

    method = _method(tiny_video, tiny_prior_dir, finetune_from=0)
    frames = method.data.train_frames[::4][:3]

    def error():
        return float(np.mean([((p["rgb"] - p["gt"]) ** 2).mean()
                              for p in map(method.predict, frames)]))

    before = error()
    Trainer(tmp_path / "run", method, TrainerConfig(
        iters=40, lr=1e-3, log_every=4, checkpoint_every=40, image_every=0, progress=False,
        param_groups={"generator.": 3.0})).fit()
    assert error() < 0.95 * before


def test_the_basis_from_inversions_starts_at_the_frames_mean_latent(tiny_video,
                                                                    tiny_prior_dir):
    import torch

    from pica_mi.hfagp.run import farthest_frames, initial_basis

    method = _method(tiny_video, tiny_prior_dir, basis_init="inversion", init_steps=6, k=3,
                     init_frames=3)
    frames = farthest_frames(method.data, 3)
    assert len({(f.segment, f.frame) for f in frames}) == 3
    done = initial_basis(method, method.cfg, progress=False)
    assert done["basis_init"] == "inversion" and len(done["frames"]) == 3
    mean = method.model.generator.mean_ws().reshape(-1)
    assert not torch.allclose(method.model.basis.delta, mean)    # the inversions moved it
    q = method.model.basis.q()
    assert torch.allclose(q.T @ q, torch.eye(3), atol=1e-5)


@pytest.mark.usefixtures("serial_drjit")
def test_a_resumed_fit_continues_where_it_stopped(tiny_video, tiny_prior_dir, tmp_path):
    import torch

    from pica_mi.train import Trainer, TrainerConfig

    def fit(run, iters, resume=False):
        method = _method(tiny_video, tiny_prior_dir, finetune_from=2)
        Trainer(run, method, TrainerConfig(iters=iters, lr=1e-2, log_every=1,
                                           checkpoint_every=3, image_every=0, progress=False,
                                           param_groups={"generator.": 0.3})).fit(resume=resume)
        return method

    whole = fit(tmp_path / "whole", 6)
    fit(tmp_path / "part", 3)
    resumed = fit(tmp_path / "part", 6, resume=True)
    a, b = whole.model.state_dict(), resumed.model.state_dict()
    for k in a:
        assert torch.allclose(a[k], b[k], rtol=1e-4, atol=1e-6), k


def test_fit_eval_and_render_from_the_command_line(tiny_video, tiny_prior_dir, tmp_path,
                                                   variant_name):
    from pica_mi.cli.main import main

    run = tmp_path / "run"
    assert main(["--variant", variant_name, "fit", "monocular", "--video", str(tiny_video),
                 "--prior", str(tiny_prior_dir), "--out", str(run), "--quiet", "--iters", "3",
                 "--batch", "2", "--k", "3", "--init-frames", "3", "--init-steps", "2",
                 "--finetune-from", "2",
                 "--ray-grid", "4", "--encoder-size", "16", "--driver", "rgb", "3dmm",
                 "--checkpoint-every", "3", "--image-every", "0"]) == 0
    info = json.loads((run / "monocular.json").read_text())
    assert info["config"]["drivers"] == ["rgb", "3dmm"] and info["basis_init"] == "inversion"
    assert (run / "init.pt").is_file()
    assert len(json.loads((run / "basis_init.json").read_text())["frames"]) == 3
    out = tmp_path / "m.json"
    assert main(["--variant", variant_name, "eval", str(run), "--split", "off-view", "--out",
                 str(out), "--lpips", "none", "--max-images", "2", "--quiet"]) == 0
    result = json.loads(out.read_text())["off-view"]
    assert result["n_images"] == 2 and 0.0 <= result["alpha_iou"] <= 1.0
    views = tmp_path / "views"
    assert main(["--variant", variant_name, "render", str(run), "--out", str(views),
                 "--formats", "png", "--quiet"]) == 0
    assert len(list(views.glob("*.png"))) == 6         # the video's camera and 5 off-views
    # a second fit into the same folder is refused and leaves it as it was
    before = sorted(p.name for p in run.iterdir())
    assert main(["fit", "monocular", "--video", str(tiny_video), "--prior",
                 str(tiny_prior_dir), "--out", str(run)]) == 2
    assert sorted(p.name for p in run.iterdir()) == before


def test_the_lpips_patch_term_enters_the_loss(tiny_video, tiny_prior_dir):
    from pica_mi.metrics.lpips import lpips_weights_present

    if not lpips_weights_present("alex"):
        pytest.skip("LPIPS weights not converted (pica-mi assets lpips)")
    method = _method(tiny_video, tiny_prior_dir, finetune_from=0, lambda_lpips=1.0,
                     lpips_patch=32, lpips_stride=1)
    out = method.training_step(1, np.random.default_rng(0))
    lp = float(out["lpips_patch"])
    assert 0 < lp < 2 and float(out["loss"]) > float(out["l2"]) + 0.9 * lp
    out["loss"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0
               for p in method.model.generator.parameters())


def test_the_no_prior_baseline_learns_through_its_latent(tiny_video, tiny_prior_dir):
    """A fresh generator has zero style maps and a zero mean latent: the baseline's offset
    starts away from 0, so its first step already reaches the style maps, and the second
    the encoder."""
    import torch

    from pica_mi.hfagp.run import initial_basis

    method = _method(tiny_video, tiny_prior_dir, no_prior=True, finetune_from=0)
    fresh = type(method.model.generator).from_config(method.model.generator.config_dict())
    method.model.generator.load_state_dict(fresh.state_dict())
    initial_basis(method, method.cfg, progress=False)
    assert float(method.model.basis.delta.abs().max()) > 0
    opt = torch.optim.Adam(method.model.parameters(), lr=1e-2)
    rng = np.random.default_rng(0)
    for step in (1, 2):
        out = method.training_step(step, rng)
        opt.zero_grad()
        out["loss"].backward()
        styles = method.model.generator.synthesis.to_planes.affine.weight.grad
        assert styles is not None and float(styles.abs().max()) > 0
        opt.step()
    last = method.model.encoders["rgb"].fc[-1].weight.grad
    assert last is not None and float(last.abs().max()) > 0


def test_training_on_the_mildest_frames_only(tiny_video, tiny_prior_dir):
    m = _method(tiny_video, tiny_prior_dir, train_frames=4)
    assert len(m.data.train_frames) == 4
    ext = m.data.extremity(m.data.train_frames)
    assert ext.shape == (4,)
    with pytest.raises(ValueError, match="train_frames"):
        _method(tiny_video, tiny_prior_dir, train_frames=-1)


def test_the_srgb_loss_is_the_squared_error_of_the_encoded_colours(tiny_video, tiny_prior_dir):
    import torch

    from pica_mi.prior.method import srgb_torch

    from pica_mi.hfagp.config import MonocularConfig

    assert MonocularConfig().loss_space == "srgb"
    assert MonocularConfig.from_json({"k": 4}).loss_space == "linear"    # an older run's record
    lin = _method(tiny_video, tiny_prior_dir, loss_space="linear")
    srgb = _method(tiny_video, tiny_prior_dir, loss_space="srgb")
    out_l = lin.training_step(1, np.random.default_rng(0))
    out_s = srgb.training_step(1, np.random.default_rng(0))
    assert "psnr_linear" in out_l and "psnr_srgb" in out_s
    x = torch.tensor([0.0, 0.001, 0.2, 1.0])
    assert torch.allclose(srgb._encode(x), srgb_torch(x)) and torch.equal(lin._encode(x), x)
    # the same rays and latents (seeded alike): only the space differs, and dark errors weigh more
    assert float(out_s["loss"]) > float(out_l["loss"])
    with pytest.raises(ValueError, match="loss_space"):
        _method(tiny_video, tiny_prior_dir, loss_space="log")


def test_refined_planes_are_recorded_reopened_and_trained(tiny_video, tiny_prior_dir, tmp_path):
    """``plane_refine``: the run wraps the prior's generator (recorded by class name, so that
    the run reopens with it), starts at the prior's render up to the upsampling's smoothing,
    and a step from the start of stage two reaches the CNN; without stage two it is refused."""
    import torch

    from pica_mi.hfagp.config import MonocularConfig
    from pica_mi.hfagp.run import create_run, open_run
    from pica_mi.prior.generator import RefinedTriplaneGenerator, load_generator

    cfg = MonocularConfig(k=3, batch_size=2, ray_grid=4, encoder_size=16, basis_init="random",
                          finetune_from=0, plane_refine=2, refine_width=4)
    run = tmp_path / "run"
    method = create_run(tiny_video, tiny_prior_dir, run, cfg, progress=False)
    gen = method.model.generator
    info = json.loads((run / "monocular.json").read_text())
    assert info["generator"] == "RefinedTriplaneGenerator"
    assert info["generator_config"]["factor"] == 2 and gen.field_cfg.resolution == 16
    prior = load_generator(tiny_prior_dir)
    fr = method.data.train_frames[0]
    ws = method.driver_ws("rgb", fr).detach()
    with torch.no_grad():
        cam = method.data.capture.camera(method.data.camera_id)
        coarse = prior.synthesize(ws, cam, method.data.head_pose(fr))["rgb"]
        fine = gen.synthesize(ws, cam, method.data.head_pose(fr))["rgb"]
    assert float((coarse - fine).abs().mean()) < 0.05 * float(coarse.abs().mean())

    out = method.training_step(1, np.random.default_rng(0))
    out["loss"].backward()
    grad = gen.refine[-1].weight.grad
    assert grad is not None and float(grad.abs().max()) > 0
    again = open_run(run, load_weights=False)          # from init.pt, as a fresh fit's resume
    assert isinstance(again.model.generator, RefinedTriplaneGenerator)
    for k, v in method.model.state_dict().items():
        assert torch.equal(v, again.model.state_dict()[k]), k
    with pytest.raises(ValueError, match="plane_refine trains with the generator"):
        MonocularConfig(plane_refine=2, finetune_from=-1)
    with pytest.raises(ValueError, match="plane_refine must be 1, 2 or 4"):
        MonocularConfig(plane_refine=3)


def test_the_refinement_cnn_gets_its_own_learning_rate_and_stage(tiny_video, tiny_prior_dir,
                                                                   tmp_path):
    """``refine_lr_scale``: the CNN an optimiser group of its own at that multiple of the
    generator's rate, frozen in stage one with it; at 1 no group of its own (the refined runs'
    optimiser, as recorded)."""
    from pica_mi.hfagp.config import MonocularConfig
    from pica_mi.hfagp.spec import trainer_options
    from pica_mi.prior.generator import RefinedTriplaneGenerator
    from pica_mi.train import Trainer, TrainerConfig

    assert MonocularConfig(plane_refine=2).param_groups() == {"generator.": 0.3}
    assert MonocularConfig(refine_lr_scale=0.1).param_groups() == {"generator.": 0.3}
    with pytest.raises(ValueError, match="refine_lr_scale must be > 0"):
        MonocularConfig(refine_lr_scale=0.0)
    method = _method(tiny_video, tiny_prior_dir, finetune_from=1, plane_refine=2,
                     refine_width=4, refine_lr_scale=0.1)
    gen = method.model.generator
    assert isinstance(gen, RefinedTriplaneGenerator) and gen.refine_cfg.width == 4
    assert method.lr_scales(1) == {"generator.": 0.0, "generator.refine.": 0.0}
    assert method.lr_scales(2) == {"generator.": 1.0, "generator.refine.": 1.0}
    opts = trainer_options(method.cfg)
    trainer = Trainer(tmp_path / "run", method, TrainerConfig(
        iters=1, lr=opts["lr"], param_groups=opts["param_groups"], progress=False,
        image_every=0))
    trainer.optimizer = trainer.build_optimizer()
    lrs = {g["group"]: g["lr"] for g in trainer.optimizer.param_groups}
    assert lrs["generator.refine."] == pytest.approx(opts["lr"] * 0.03)
    assert lrs["generator."] == pytest.approx(opts["lr"] * 0.3)
    refine = {id(p) for p in gen.refine.parameters()}
    groups = {g["group"]: {id(p) for p in g["params"]} for g in trainer.optimizer.param_groups}
    assert groups["generator.refine."] == refine and not groups["generator."] & refine


@pytest.mark.skipif(not __import__("torch").distributed.is_available(),
                    reason="no torch.distributed")
def test_two_processes_match_one_process_with_the_same_global_batch(tiny_video, tiny_prior_dir,
                                                                     tmp_path, variant_name):
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    import torch

    from pica_mi.train import CheckpointDir, read_metrics

    torchrun = Path(sys.executable).with_name("torchrun")
    torchrun = str(torchrun) if torchrun.exists() else shutil.which("torchrun")
    assert torchrun, "torchrun not found next to the interpreter or on PATH"
    env = dict(os.environ, PICA_MI_VARIANT=variant_name, OMP_NUM_THREADS="1")
    fit = ["fit", "monocular", "--video", str(tiny_video), "--prior", str(tiny_prior_dir),
           "--quiet", "--iters", "4", "--batch", "2", "--k", "3", "--basis-init", "random",
           "--finetune-from", "2", "--ray-grid", "4", "--encoder-size", "16",
           "--checkpoint-every", "4", "--log-every", "1", "--image-every", "0"]
    runs = {}
    for n in (1, 2):
        runs[n] = tmp_path / f"p{n}"
        done = subprocess.run([torchrun, "--standalone", "--nproc-per-node", str(n), "-m",
                               "pica_mi.cli.main", *fit, "--out", str(runs[n])], env=env,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
    assert "2 processes" in done.stdout
    models = [torch.load(CheckpointDir(runs[n] / "checkpoints").list()[-1][1],
                         weights_only=True)["model"] for n in (1, 2)]
    init = torch.load(runs[1] / "init.pt", weights_only=True)
    moved = 0
    for k, v in models[0].items():
        assert torch.allclose(v, models[1][k], rtol=1e-3, atol=1e-5), k
        moved += not torch.equal(v, init[k])
    assert moved > 0                                     # the fit changed the model
    for a, b in zip(read_metrics(runs[1]), read_metrics(runs[2])):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-3)
