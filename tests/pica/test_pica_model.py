"""PiCA's networks at full size, the smoothness term, S(G), and a whole fit / resume / eval /
render round trip through the CLI on a tiny synthetic capture."""
from __future__ import annotations

import dataclasses

import json

import numpy as np
import pytest
import torch


@pytest.mark.parametrize("name", ["small", "paper"])
def test_configs_run_a_forward_pass_at_full_size(name):
    from pica_mi.pica.config import get_config
    from pica_mi.pica.model import PiCAModel
    from pica_mi.pica.pixel_decoder import _bilinear_torch, evaluate_torch

    cfg = get_config(name).model
    w, T = cfg.position_map_size, cfg.texture_size
    model = PiCAModel(cfg, np.zeros((3, w, w)), np.zeros((3, T, T)), 1.0, 1.0)
    with torch.no_grad():
        mean, logvar = model.encode(torch.rand(1, 3, T, T), torch.rand(1, 3, w, w))
        assert mean.shape == logvar.shape == (1, 4, 8, 8)
        G, E = model.decode(mean, torch.tensor([[0.0, 0.0, 1.0]]))
        assert G.shape == (1, 3, w, w) and E.shape == (1, 4, w, w)
        uv = torch.rand(100, 2)
        e = _bilinear_torch(E[0].permute(1, 2, 0), uv)
        rgb = evaluate_torch(model.pixel_decoder, uv, torch.rand(100, 3), e)
        assert rgb.shape == (100, 3) and torch.isfinite(rgb).all()
    # the first conv of every decoder block has a per-channel, per-location bias
    biases = [b.bias.bias for b in model.geometry_decoder.blocks]
    assert [tuple(b.shape[1:]) for b in biases][-1] == (3, w, w)
    if name == "paper":
        assert [blk.up.out_channels for blk in model.geometry_decoder.blocks] == [32, 16, 16, 8, 3]
        assert [blk.up.out_channels for blk in model.expression_decoder.blocks] == [32, 16, 16, 8, 4]
        assert model.expression_decoder.blocks[0].up.in_channels == 7


def _grid_mesh(n=12):
    y, x = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    uvs = np.stack([x.ravel(), y.ravel()], 1).astype(np.float32)
    verts = np.stack([100 * x.ravel(), 100 * y.ravel(), 10 * np.sin(3 * x.ravel())], 1)
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            f += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    return verts.astype(np.float32), np.array(f), uvs


def test_position_map_sampling_recovers_the_mesh():
    from pica_mi.pica.uvmaps import PositionMapper

    verts, faces, uvs = _grid_mesh()
    mapper = PositionMapper(faces, uvs, faces, len(verts), 64)
    pm = torch.tensor(mapper.position_map(verts)).permute(2, 0, 1)[None]
    back = mapper.sample(pm)[0].numpy()
    np.testing.assert_allclose(back, verts, atol=1.0)  # mm, from a 64 x 64 map of a 100 mm patch
    assert np.abs(back - verts).mean() < 0.3


def test_smoothness_terms():
    from pica_mi.pica.smoothness import GeometricSmoothness

    verts, faces, _ = _grid_mesh()
    w = np.full(len(verts), 0.25, np.float32)
    w[:10] = 1.25
    s = GeometricSmoothness(verts, faces, w, lambda_g=1.0, lambda_l=0.1, lambda_mu=0.5)
    v = torch.tensor(verts)[None]
    assert float(s.laplacian_term(v)) == pytest.approx(0.0, abs=1e-12)
    # a rigid translation leaves the Laplacian coordinates unchanged
    assert float(s.laplacian_term(v + 5.0)) == pytest.approx(0.0, abs=1e-10)
    bumped = v.clone()
    bumped[0, 60, 2] += 5.0
    assert float(s.laplacian_term(bumped)) > 1e-9
    # weighting: the same bump on a high-weight vertex costs more
    hi, lo = v.clone(), v.clone()
    hi[0, 5, 2] += 5.0
    lo[0, 30, 2] += 5.0
    assert float(s.laplacian_term(hi)) > float(s.laplacian_term(lo))
    assert float(s.gradient_term(torch.ones(1, 3, 8, 8))) == 0.0
    assert float(s.gradient_term(torch.randn(1, 3, 8, 8))) > 0.0
    # moving average (eq. 3)
    before = s.v_mu.clone()
    s.update_target(v + 2.0)
    np.testing.assert_allclose(s.v_mu.numpy(), (0.5 * before + 0.5 * (v[0] + 2.0) / 1000).numpy(),
                               atol=1e-7)


@pytest.mark.slow
def test_fit_resume_eval_render(tiny_capture, tmp_path, variant_name, capsys):
    from pica_mi.cli.main import main
    from pica_mi.train import read_metrics

    run = tmp_path / "run"
    base = ["fit", "pica", "--out", str(run), "--checkpoint-every", "10", "--log-every", "5",
            "--image-every", "0", "--quiet"]
    assert main(base + ["--capture", str(tiny_capture), "--iters", "20",
                        "--heldout-cameras", "2", "--heldout-segments", "1"]) == 0
    splits = json.loads((run / "splits.json").read_text())
    assert len(splits["heldout_cameras"]) == 2 and len(splits["heldout_segments"]) == 1
    assert main(base + ["--iters", "30", "--resume"]) == 0
    log = read_metrics(run)
    steps = [r["step"] for r in log]
    assert steps == sorted(set(steps)) and steps[-1] == 30
    assert log[-1]["loss"] < log[0]["loss"]
    assert (run / "loss.png").exists()

    metrics = tmp_path / "metrics.json"
    for split in ("heldout-cameras", "heldout-expressions"):
        assert main(["eval", str(run), "--split", split, "--out", str(metrics), "--quiet"]) == 0
    m = json.loads(metrics.read_text())
    for split in ("heldout-cameras", "heldout-expressions"):
        assert set(m[split]) >= {"mse", "psnr", "ssim", "n_images"} and m[split]["n_images"] > 0
        assert 0 < m[split]["mse"] < 255 ** 2 and m[split]["psnr"] > 5
    from pica_mi.metrics import default_lpips_cache

    if (default_lpips_cache() / "alex.safetensors").exists():  # installed by scripts/setup.sh
        assert all(0 < m[split]["lpips"] < 1 for split in m)
    assert (tmp_path / "metrics_heldout-cameras_grid.png").stat().st_size > 1000

    out = tmp_path / "render"
    assert main(["render", str(run), "--orbit", "2", "--out", str(out), "--formats", "png,gif",
                 "--mesh-out", str(tmp_path / "meshes"), "--quiet"]) == 0
    assert (out / "orbit.gif").exists() and len(list(out.glob("*.png"))) == 2
    objs = sorted((tmp_path / "meshes").glob("*.obj"))
    assert len(objs) == 2 and len(list((tmp_path / "meshes").glob("*.ply"))) == 2
    assert "vt " in objs[0].read_text()[:200000]
    assert main(["render", str(run), "--interpolate", "E001_neutral/000000",
                 "E002_jaw_open/000003", "--steps", "3", "--out", str(tmp_path / "interp"),
                 "--formats", "png", "--quiet"]) == 0
    assert len(list((tmp_path / "interp").glob("interp*.png"))) == 3


@pytest.mark.parametrize("argv, message", [
    (["fit", "pica", "--out", "{tmp}/r"], "--capture is required"),
    (["fit", "pica", "--out", "{tmp}/r", "--resume"], "no PiCA run to resume"),
    (["eval", "{tmp}", "--split", "test", "--out", "{tmp}/m.json"], "unknown split"),
    (["eval", "{tmp}", "--split", "train", "--out", "{tmp}/m.json"], "not a fitted run"),
])
def test_cli_bad_input(tmp_path, capsys, argv, message):
    from pica_mi.cli.main import main

    assert main([a.format(tmp=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("pica-mi: error:") and message in err[-1]
    assert not (tmp_path / "m.json").exists() and not (tmp_path / "r" / "pica.json").exists()


def test_every_parameter_gets_a_gradient(tiny_capture, variant_name):
    """A training step reaches every trainable parameter (torch and Dr.Jit-evaluated alike)."""
    from pica_mi.capture import Capture
    from pica_mi.pica.config import small
    from pica_mi.pica.method import PiCAMethod
    from pica_mi.train import make_splits

    cap = Capture.open(tiny_capture)
    splits = make_splits(cap.camera_ids, list(cap.segments), 1, 1, seed=0)
    cfg = dataclasses.replace(small(), batch_size=2)
    torch.manual_seed(0)
    method = PiCAMethod(cap, splits, cfg)
    losses = method.training_step(1, np.random.default_rng(0))
    losses["loss"].backward()
    missing = [n for n, p in method.model.named_parameters()
               if p.grad is None or float(p.grad.abs().sum()) == 0.0]
    assert not missing, missing


def test_unknown_heldout_policy_is_refused(tmp_path):
    from pica_mi.pica.config import small
    from pica_mi.pica.run import create_run

    with pytest.raises(ValueError, match="held-out policy"):
        create_run(tmp_path / "nothing", tmp_path / "run", small(), heldout_policy="best")
    assert not (tmp_path / "run").exists()


def test_batch_gradient_is_the_mean_of_per_view_gradients(tiny_capture, variant_name):
    """Every view of a batch renders into its own scene: Mitsuba replays the scene in the
    backward pass, and a shared scene gave every view the last view's gradients."""
    from pica_mi.capture import Capture
    from pica_mi.pica.config import small
    from pica_mi.pica.method import PiCAMethod
    from pica_mi.train import make_splits

    cap = Capture.open(tiny_capture)
    splits = make_splits(cap.camera_ids, list(cap.segments), 1, 1, seed=0)
    torch.manual_seed(0)
    method = PiCAMethod(cap, splits, small())
    views = method.data.sample(np.random.default_rng(3), 2)
    assert views[0].camera_id != views[1].camera_id or views[0].frame is not views[1].frame

    def grads(batch):
        method.model.zero_grad(set_to_none=True)
        out = method.decode_views(batch, None)
        loss = 0.0
        for b, view in enumerate(batch):
            img = method.render_view(out["vertices"][b], out["E"][b], view.frame.pose,
                                     cap.camera(view.camera_id), slot=b)
            loss = loss + ((img[..., :3] - view.image) ** 2 * view.mask[..., None]).mean()
        (loss / len(batch)).backward()
        return {n: p.grad.clone() for n, p in method.model.named_parameters()
                if p.grad is not None}

    together = grads(views)
    alone = [grads([v]) for v in views]
    for name in ("pixel_decoder.net.3.weight", "pixel_decoder.uv_map",
                 "geometry_decoder.blocks.2.conv.bias"):
        mean = (alone[0][name] + alone[1][name]) / 2
        assert float((alone[0][name] - alone[1][name]).norm()) > 0.1 * float(mean.norm())
        torch.testing.assert_close(together[name], mean, rtol=1e-3,
                                   atol=1e-3 * float(mean.abs().max()))


def test_avatar_is_composited_over_the_background_plate(tiny_capture, variant_name):
    from pica_mi.capture import Capture
    from pica_mi.pica.config import small
    from pica_mi.pica.method import PiCAMethod
    from pica_mi.train import make_splits

    cap = Capture.open(tiny_capture)
    splits = make_splits(cap.camera_ids, list(cap.segments), 1, 1, seed=0)
    torch.manual_seed(0)
    method = PiCAMethod(cap, splits, small())
    assert method.background == "capture" and method.cfg.render_subpixels == 2
    seg, frame, cam = method.data.views_of("train")[0]
    p = method.predict(seg, frame, cam)
    plate = cap.background(cam)[..., :3]
    outside, inside = p["alpha"] == 0, p["alpha"] == 1
    assert outside.sum() > 50 and inside.sum() > 50
    np.testing.assert_allclose(p["rgb"][outside], plate[outside], atol=1e-6)
    # 2 x 2 rays per pixel: the silhouette has fractional coverage
    assert np.isin(np.round(p["alpha"][~outside & ~inside] * 4), [1, 2, 3]).all()
    assert (~outside & ~inside).sum() > 10

    cfg = dataclasses.replace(small(), background="black")
    torch.manual_seed(0)
    black = PiCAMethod(cap, splits, cfg).predict(seg, frame, cam)
    assert np.abs(black["rgb"][outside]).max() == 0.0


@pytest.mark.parametrize("field, value, message", [
    ("background", "white", "background must be"), ("render_subpixels", 0, "render_subpixels must be")])
def test_bad_render_options_are_refused(field, value, message):
    from pica_mi.pica.config import PiCAConfig

    with pytest.raises(ValueError, match=message):
        PiCAConfig(**{field: value})
