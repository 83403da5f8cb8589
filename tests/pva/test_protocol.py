"""PVA's evaluation protocol: held-out cameras over the rig's yaw range, the colour of cameras
training never saw from their plates, the loss on the metrics' scale, cNeRF's encoders, the
person-level statistics and the cNeRF a run is compared with."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch


# ------------------------------------------------------------------ colour from plates
def _wall_plates(cameras, gains, biases, seed=0, H=48, W=40, flat=False):
    """Plates of one evenly lit wall with a top-to-bottom falloff and a few stands, as each
    camera records it (gain, bias), quantised to 8 bits like a stored plate."""
    from pica_mi.capture.images import linear_to_srgb, srgb_to_linear

    rng = np.random.default_rng(seed)
    wall = np.array([0.2, 0.19, 0.17])
    y = np.linspace(0, 1, H)[:, None, None]
    out = {}
    for c in cameras:
        img = wall * (1.0 if flat else (1.0 + 0.35 * (0.5 - y))) * np.ones((H, W, 3))
        img = img + rng.normal(0, 0.004, img.shape)
        x0 = rng.integers(0, W - 3)
        img[:, x0:x0 + 2] = rng.uniform(0.05, 0.6, 3)  # a stand
        observed = np.clip(img * gains[c] + biases[c], 0, 1)
        out[c] = srgb_to_linear(np.round(linear_to_srgb(observed) * 255) / 255)
    return out


def test_plate_colour_recovers_a_held_out_cameras_response():
    from pica_mi.pva.colour import plate_colour, response_error

    rng = np.random.default_rng(3)
    cams = [f"c{k}" for k in range(12)]
    gains = {c: rng.normal(1.0, 0.04, 3) for c in cams}
    biases = {c: rng.normal(0.0, 0.008, 3) for c in cams}
    plates = _wall_plates(cams, gains, biases)
    trained = {c: (gains[c], biases[c]) for c in cams[2:]}
    est = plate_colour(plates, trained, cams[:2])
    for c in cams[:2]:
        g, b = est[c]
        err = response_error(g, b, gains[c], biases[c])
        assert err < 0.012, (c, err)
        # gain 1, bias 0 is several times worse
        assert response_error(np.ones(3), np.zeros(3), gains[c], biases[c]) > 2 * err


def test_plate_colour_on_a_flat_wall_matches_the_level():
    """Without the falloff gain and bias cannot be told apart: the bias is the training
    cameras' mean and the gain matches the plate's level."""
    from pica_mi.pva.colour import plate_colour

    cams = ["a", "b", "c", "h"]
    gains = {"a": np.ones(3), "b": np.full(3, 1.02), "c": np.full(3, 0.98),
             "h": np.array([1.08, 0.95, 1.0])}
    biases = {c: np.zeros(3) for c in cams}
    plates = _wall_plates(cams, gains, biases, flat=True)
    g, b = plate_colour(plates, {c: (gains[c], biases[c]) for c in "abc"}, ["h"])["h"]
    np.testing.assert_allclose(g, gains["h"], atol=0.02)
    np.testing.assert_allclose(b, 0.0, atol=0.01)


def test_plate_colour_needs_every_plate():
    from pica_mi.pva.colour import plate_colour

    with pytest.raises(ValueError, match="no background plate"):
        plate_colour({"a": np.ones((4, 4, 3)), "h": None},
                     {"a": (np.ones(3), np.zeros(3))}, ["h"])


# ------------------------------------------------------------------ held-out cameras
class _Cam:
    def __init__(self, center):
        self.center = np.asarray(center, float)


def _ring(n=24, cap=70.0):
    yaws = np.radians(np.linspace(-cap, cap, n))
    return {f"{400000 + k}": _Cam(1000 * np.array([np.sin(y), 0.1 * (k % 3), np.cos(y)]))
            for k, y in enumerate(yaws)}


def test_heldout_cameras_spread_over_the_yaw_range():
    from pica_mi.pva.datamanager import camera_yaw, make_pva_splits

    class Capture:
        cameras = _ring()
        camera_ids = sorted(cameras)
        segments = {"E001_neutral": ["0"], "E002_jaw_open": ["1"]}

    ids = [f"p{k}" for k in range(6)]
    sp = make_pva_splits(ids, Capture, 2, 6, 1, 8, seed=0, heldout_cameras="spread")
    yaw = camera_yaw(Capture.cameras, Capture.camera_ids)
    held = sorted(yaw[c] for c in sp.heldout_cameras)
    assert len(held) == 6 and held[0] < -45 and held[-1] > 45
    assert min(abs(y) for y in held) < 20  # a near-frontal test camera too
    assert not set(sp.heldout_cameras) & set(sp.conditioning_cameras)
    rest = [c for c in Capture.camera_ids if c not in sp.heldout_cameras]
    assert max(abs(yaw[c]) for c in sp.conditioning_cameras) <= \
        sorted(abs(yaw[c]) for c in rest)[7] + 1e-9  # the most frontal of the rest
    # the older protocol keeps the frontal pool first and draws test cameras outside it
    old = make_pva_splits(ids, Capture, 2, 6, 1, 8, seed=0, heldout_cameras="off-pool")
    assert min(abs(yaw[c]) for c in old.heldout_cameras) > \
        max(abs(yaw[c]) for c in old.conditioning_cameras) - 1e-9
    with pytest.raises(ValueError, match="spread or off-pool"):
        make_pva_splits(ids, Capture, 2, 6, 1, 8, seed=0, heldout_cameras="random")


def test_older_run_files_keep_their_meaning():
    """A run written before the protocol changes reads back as it was trained: linear loss,
    off-pool test cameras, no colour for unseen cameras, the gain on the background."""
    from pica_mi.pva.config import PVARunConfig

    data = PVARunConfig().to_json()
    for k in ("loss", "heldout_cameras", "heldout_colour", "encoder"):
        data.pop(k)
    data["volume"].pop("background_gain")
    old = PVARunConfig.from_json(json.loads(json.dumps(data)))
    assert (old.loss, old.heldout_cameras, old.heldout_colour, old.encoder) == \
        ("linear", "off-pool", "none", "pool")
    assert old.volume.background_gain is True
    new = PVARunConfig()
    assert (new.loss, new.heldout_cameras, new.heldout_colour) == ("srgb", "spread", "plates")
    assert new.volume.background_gain is False and new.cnerf.code_size == 64
    with pytest.raises(ValueError, match="loss"):
        PVARunConfig(loss="l1")


# ------------------------------------------------------------------ networks and loss
def test_srgb_loss_curve_matches_the_metrics():
    from pica_mi.capture.images import linear_to_srgb, srgb_torch

    x = torch.linspace(-0.1, 1.2, 301)
    np.testing.assert_allclose(srgb_torch(x).numpy(),
                               linear_to_srgb(np.clip(x.numpy(), 0, 1)), atol=1e-6)
    x = torch.tensor([0.001, 0.2, 0.7], requires_grad=True)
    srgb_torch(x).sum().backward()
    assert torch.all(x.grad > 0)


def test_cnerf_encoders():
    from pica_mi.pva.networks import ImageEncoder

    torch.manual_seed(0)
    images = torch.rand(2, 3, 32, 24)
    for kind in ("pool", "fc"):
        enc = ImageEncoder(64, (8, 16), kind, image_size=(32, 24))
        assert enc(images).shape == (64,)
    # pooling forgets where a feature was; the flattened map does not
    shifted = torch.roll(images, 8, dims=3)
    pool = ImageEncoder(16, (8,), "pool", image_size=(32, 24))
    fc = ImageEncoder(16, (8,), "fc", image_size=(32, 24))
    with torch.no_grad():
        assert float((fc(images) - fc(shifted)).abs().max()) > \
            10 * float((pool(images) - pool(shifted)).abs().max())
    with pytest.raises(ValueError, match="image size"):
        ImageEncoder(8, (8,), "fc")


# ------------------------------------------------------------------ statistics
def _records(people, cams, value):
    return [{"name": f"{p}/E001/0/{c}", "mse": value(p, c)} for p in people for c in cams]


def test_person_level_intervals_are_wider_than_image_level_ones():
    """Images of one person are not independent: with person effects the person-level
    bootstrap's interval is wider than the image-level one."""
    from pica_mi.metrics.report import paired_comparison
    from pica_mi.pva.report import person_of

    rng = np.random.default_rng(0)
    people, cams = [f"p{k}" for k in range(6)], [str(k) for k in range(12)]
    effect = {p: rng.normal(0, 30) for p in people}
    a = _records(people, cams, lambda p, c: 100 + effect[p] + rng.normal(0, 2))
    b = _records(people, cams, lambda p, c: 150 + rng.normal(0, 2))
    img = paired_comparison(a, b)
    per = paired_comparison(a, b, cluster_of=person_of)
    assert per["n_clusters"] == 6 and "n_clusters" not in img
    assert per["ratio"] == pytest.approx(img["ratio"])
    width = lambda c: c["ratio_ci95"][1] - c["ratio_ci95"][0]  # noqa: E731
    assert width(per) > 2 * width(img)


def _meta(model, seed, **kw):
    return {"model": model, "seed": seed, "corpus": "c", "trained_on": ["a", "b"],
            "checkpoint_step": 100, "samples_per_ray": 64, "setting": kw.pop("setting", model),
            "method": model, **kw}


def test_cnerf_reference_is_matched_by_people_seed_and_step():
    from pica_mi.pva.report import cnerf_references

    meta = {"cn0": _meta("cnerf", 0), "cn1": _meta("cnerf", 1),
            "pva1": _meta("pva", 1), "pva0": _meta("pva", 0),
            "pva_late": _meta("pva", 1, checkpoint_step=200),
            "other_people": {**_meta("pva", 0), "trained_on": ["z"]}}
    ref = cnerf_references(meta)
    assert ref["pva1"] == "cn1" and ref["pva0"] == "cn0"
    assert ref["pva_late"] == "cn0"  # no cNeRF of that step: the first on the same people
    assert "other_people" not in ref


def test_seed_groups_and_the_best_cnerf():
    from pica_mi.pva.report import against_best_cnerf, seed_groups

    people, cams = [f"p{k}" for k in range(5)], ["0", "1"]
    meta, table, images = {}, {}, {}
    level = {"pva": 50.0, "cn_pool": 120.0, "cn_fc": 100.0}
    for name, model in (("pva", "pva"), ("cn_pool", "cnerf"), ("cn_fc", "cnerf")):
        for seed in (0, 1, 2):
            lab = f"{name}_s{seed}"
            meta[lab] = _meta(model, seed, setting=name)
            recs = _records(people, cams, lambda p, c: level[name] + int(p[1:]) + seed)
            images[lab] = {2: recs}
            table[lab] = {"mse": float(np.mean([r["mse"] for r in recs])), "ssim": 0.9,
                          "psnr": 30.0, "lpips": 0.1}
    # another setting (a learning rate) never joins a seed group
    meta["pva_lr_s0"] = _meta("pva", 0, setting="pva-lr")
    groups = seed_groups(meta)
    assert sorted(len(g) for g in groups) == [3, 3, 3]
    assert not any("pva_lr_s0" in g for g in groups)
    best = against_best_cnerf(meta, table, images, 2)
    assert best["best"]["runs"] == ["cn_fc_s0", "cn_fc_s1", "cn_fc_s2"]
    (row,) = best["rows"]
    assert row["mse_vs_best_cnerf"] == pytest.approx(53 / 103)
    pl = row["person_level"]
    assert pl["people"] == 5 and pl["a_better_people"] == 5
    assert pl["ratio_ci95"][0] <= row["mse_vs_best_cnerf"] <= pl["ratio_ci95"][1]
