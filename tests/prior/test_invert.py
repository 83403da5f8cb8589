"""Inversion and pivotal tuning on a tiny random prior: the latent of a known head is
recovered from two of its images, pivotal tuning lowers the error further without touching
the prior, the stopping rule, and bad inputs."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.prior.test_generator import _triplane
from tests.pva.conftest import HEAD_POSE, ring_camera

pytestmark = pytest.mark.usefixtures("variant")


def _image_error(gen, ws, images, cams):
    with torch.no_grad():
        return float(np.mean([((gen.synthesize(ws, c, HEAD_POSE)["rgb"].numpy() - img) ** 2)
                              .mean() for img, c in zip(images, cams)]))


def _known_head():
    """A random prior, two cameras, a latent away from its mean and that latent's images."""
    gen = _triplane(seed=1)
    cams = [ring_camera("a", -0.3), ring_camera("b", 0.35)]
    g = torch.Generator().manual_seed(5)
    truth = gen.mean_ws() + 0.8 * torch.randn(gen.num_ws, gen.latent_dim, generator=g)
    with torch.no_grad():
        images = [gen.synthesize(truth, c, HEAD_POSE)["rgb"].numpy() for c in cams]
    return gen, cams, truth, images


def test_inversion_recovers_a_known_latent_and_tuning_refines_it():
    from pica_mi.prior.invert import InversionConfig, invert, pivotal_tuning

    gen, cams, truth, images = _known_head()
    mean = gen.mean_ws()
    cfg = InversionConfig(steps=120, lr=0.05, ray_grid=8, lambda_mean=0.0, check_every=20,
                          patience=4, pti_steps=40, pti_lr=3e-3, lambda_anchor=0.0,
                          loss_space="linear")
    ws, history = invert(gen, images, cams, HEAD_POSE, cfg)
    e_mean, e_inv = _image_error(gen, mean, images, cams), _image_error(gen, ws, images, cams)
    assert e_inv < 0.2 * e_mean, (e_mean, e_inv)
    # W+ has directions no image sees, so "recovered" means: the head looks right from a
    # camera the inversion never saw
    novel = [ring_camera("c", 0.05)]
    with torch.no_grad():
        unseen = [gen.synthesize(truth, novel[0], HEAD_POSE)["rgb"].numpy()]
    assert _image_error(gen, ws, unseen, novel) < 0.2 * _image_error(gen, mean, unseen, novel)
    assert len(history) >= 2 and history[-1] < history[0]
    assert all(p.requires_grad for p in gen.parameters())       # restored
    # another person's images, which the random prior cannot reach by its latent alone
    other = _triplane(seed=2)
    with torch.no_grad():
        images = [other.synthesize(other.mean_ws() + 0.5, c, HEAD_POSE)["rgb"].numpy()
                  for c in cams]
    ws, _ = invert(gen, images, cams, HEAD_POSE, cfg)
    before = {k: v.clone() for k, v in gen.state_dict().items()}
    tuned, pti_history = pivotal_tuning(gen, ws, images, cams, HEAD_POSE, cfg)
    assert _image_error(tuned, ws, images, cams) < 0.8 * _image_error(gen, ws, images, cams)
    assert pti_history and all(torch.equal(before[k], v) for k, v in gen.state_dict().items())


def test_the_srgb_loss_is_the_error_of_encoded_colours_and_inverts_as_well():
    from pica_mi.capture.images import linear_to_srgb
    from pica_mi.prior.invert import InversionConfig, _ray_loss, _targets, invert

    gen, cams, _, images = _known_head()
    renders = []

    class Recording:                               # the rays _ray_loss rendered, kept
        def synthesize(self, *args, **kwargs):
            out = gen.synthesize(*args, **kwargs)
            renders.append((out["rgb"].detach().numpy(), kwargs["pixels"]))
            return out

    mean = gen.mean_ws()
    got, want = {}, {}
    encode = {"linear": lambda x: x, "srgb": linear_to_srgb}
    for space in ("linear", "srgb"):
        with torch.no_grad():
            got[space] = float(_ray_loss(Recording(), mean, _targets(images[:1], None, "cpu"),
                                         cams[:1], HEAD_POSE, np.random.default_rng(0), 8,
                                         space))
        rgb, pixels = renders[-1]
        truth = images[0].reshape(-1, 3)[pixels.astype(np.int64)]
        want[space] = float(((encode[space](rgb) - encode[space](truth)) ** 2).mean())
    assert got["srgb"] == pytest.approx(want["srgb"], rel=1e-4)
    assert got["linear"] == pytest.approx(want["linear"], rel=1e-4)
    assert got["srgb"] != pytest.approx(got["linear"], rel=0.05)
    cfg = InversionConfig(steps=120, lr=0.05, ray_grid=8, lambda_mean=0.0, check_every=20,
                          patience=4)
    assert cfg.loss_space == "srgb"                   # the default
    ws, _ = invert(gen, images, cams, HEAD_POSE, cfg)
    assert _image_error(gen, ws, images, cams) < 0.2 * _image_error(gen, mean, images, cams)
    with pytest.raises(ValueError, match="loss_space"):
        InversionConfig(loss_space="log")


def test_the_stopping_rule_stops_on_a_plateau_only():
    from pica_mi.prior.invert import StopRule

    flat = StopRule(check_every=5, patience=2, min_improvement=0.01)
    stops = [flat.add(1.0) for _ in range(30)]
    assert stops.index(True) == 14                 # the first check sets the best, 2 stale
    falling = StopRule(check_every=5, patience=2, min_improvement=0.01)
    assert not any(falling.add(0.9 ** k) for k in range(100))
    assert len(falling.history) == 20


def test_inversion_refuses_mismatched_images_and_settings():
    from pica_mi.prior.invert import InversionConfig, invert

    gen = _triplane()
    cam = ring_camera("a", 0.0)
    with pytest.raises(ValueError, match="one camera per image"):
        invert(gen, [np.zeros((cam.height, cam.width, 3))] * 2, [cam], HEAD_POSE)
    with pytest.raises(ValueError, match=r"images must be \(H, W, 3\) at the camera's size"):
        invert(gen, [np.zeros((5, 5, 3))], [cam], HEAD_POSE)
    with pytest.raises(ValueError, match="ray_grid must be >= 1"):
        InversionConfig(ray_grid=0)


def test_the_invert_command_writes_latent_tuned_prior_and_preview(tmp_path, variant_name):
    import json

    from pica_mi.capture import Capture
    from pica_mi.cli.main import main
    from pica_mi.prior.generator import load_generator
    from pica_mi.prior.spec import SPEC

    ex = SPEC.example(tmp_path)
    prior = tmp_path / "prior"
    assert main(["--variant", variant_name, "fit", "prior", "--corpus", str(ex["data"]),
                 "--out", str(prior), "--quiet", *ex["fit"]]) == 0
    splits = json.loads((prior / "splits.json").read_text())
    person = splits["heldout_identities"][0]
    cap = Capture.open(ex["data"] / person)
    seg = next(iter(cap.segments))
    frame = cap.segments[seg][0]
    cams = cap.camera_ids[:2]
    images = [str(cap.image_path(seg, frame, c)) for c in cams]
    out = tmp_path / "inv"
    assert main(["--variant", variant_name, "invert", str(prior), "--images", *images,
                 "--cameras", *cams, "--out", str(out), "--steps", "6", "--pti-steps", "4",
                 "--ray-grid", "4", "--quiet"]) == 0
    meta = json.loads((out / "inversion.json").read_text())
    assert meta["cameras"] == cams and meta["inversion"]["history"] is not None
    ws = torch.load(out / "ws.pt")
    gen = load_generator(out / "pti", expect="TriplaneGenerator")
    assert ws.shape == (gen.num_ws, gen.latent_dim)
    assert (out / "preview.png").stat().st_size > 100
    # a camera the rig does not have: one line, nothing written
    bad = tmp_path / "bad"
    assert main(["invert", str(prior), "--images", images[0], "--cameras", "999",
                 "--out", str(bad), "--quiet"]) == 2
    assert not bad.exists()
    # a KRT has no image size: a principal point off the image centre must not change it
    from pica_mi.capture.camera import Camera
    from pica_mi.capture.multiface import write_krt

    shifted = []
    for c in cams:
        cam = cap.cameras[c]
        K = cam.K.copy()
        K[0, 2] += 3.0
        shifted.append(Camera(c, K, cam.R, cam.t, cam.width, cam.height, cam.dist))
    write_krt(tmp_path / "KRT", shifted)
    assert main(["--variant", variant_name, "invert", str(prior), "--images", *images,
                 "--cameras", *cams, "--krt", str(tmp_path / "KRT"), "--out",
                 str(tmp_path / "inv_krt"), "--steps", "2", "--pti-steps", "0",
                 "--ray-grid", "4", "--quiet"]) == 0
