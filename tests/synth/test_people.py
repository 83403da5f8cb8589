"""People who differ where a global code fails (``synth --preset pva --head ict``): identities
at the head model's natural scale, head sizes, glasses, beards with volume; and the stage's
shared wall with plates as the cameras record them."""
import json

import numpy as np
import pytest


@pytest.fixture(scope="module")
def ict():
    from pica_mi.head import load_head

    return load_head("ict")


def test_pva_preset_on_a_scanned_head_draws_realistic_people():
    from pica_mi.synth.presets import REALISTIC_PEOPLE, preset

    ict = preset("pva", head="ict")
    for k, v in REALISTIC_PEOPLE.items():
        assert getattr(ict, k) == v, k
    procedural = preset("pva")
    assert procedural.identity_modes == 12 and not procedural.glasses
    assert not procedural.beard_volume and procedural.head_size_sd == 0
    assert ict.backdrop == procedural.backdrop == "shared"
    assert ict.plates == procedural.plates == "observed"
    # an explicit option still wins
    assert preset("pva", head="ict", hair_volume=False).hair_volume is False
    assert preset("pica").backdrop == "per-camera" and preset("pica").plates == "linear"


def test_identities_at_natural_scale_use_every_mode(ict):
    from pica_mi.synth.capture_stage import identity_weights

    w = np.stack([identity_weights(ict, k, 0, modes=0, sigma=1.0) for k in range(200)])
    assert np.all(w != 0)  # all 80 modes
    assert np.std(w) == pytest.approx(1.0, abs=0.08)
    assert np.abs(w).max() <= 2.2
    legacy = identity_weights(ict, 3, 0)
    assert np.count_nonzero(legacy) == 12
    np.testing.assert_array_equal(identity_weights(ict, 3, 0, 0, 1.0),
                                  identity_weights(ict, 3, 0, 0, 1.0))


def test_head_sizes():
    from pica_mi.synth.capture_stage import head_scale
    from pica_mi.synth.presets import preset

    cfg = preset("pva", head="ict")
    s = np.array([head_scale(cfg, k) for k in range(300)])
    assert s.std() == pytest.approx(0.04, rel=0.2) and 0.92 <= s.min() and s.max() <= 1.08
    assert head_scale(preset("pva"), 5) == 1.0


def test_glasses_sit_in_front_of_the_eyes_clear_of_the_head(ict):
    from scipy.spatial import cKDTree

    from pica_mi.synth.capture_stage import identity_weights
    from pica_mi.synth.glasses import glasses_mesh, glasses_params

    worn = [glasses_params(k, 1 / 3).worn for k in range(600)]
    assert np.mean(worn) == pytest.approx(1 / 3, abs=0.05)
    assert glasses_params(7, 1 / 3) == glasses_params(7, 1 / 3)
    assert not glasses_params(7, 0.0).worn
    for k in range(3):
        v = ict.shape(identity=identity_weights(ict, k, 0, 0, 1.0), expression={})
        prm = glasses_params(k, 1.0)
        pos, faces = glasses_mesh(v, ict.landmarks, prm)
        assert faces.min() == 0 and faces.max() == len(pos) - 1 and np.isfinite(pos).all()
        eyes = v[[ict.landmarks["eye_L"], ict.landmarks["eye_R"]]]
        # the rims are in front of the eyes, the temples reach back past the ears
        assert pos[:, 2].max() > eyes[:, 2].max() + 10
        assert pos[:, 2].min() < eyes[:, 2].min() - 80
        assert np.abs(pos[:, 0]).max() > np.abs(eyes[:, 0]).max() + 30
        dist, _ = cKDTree(v).query(pos)
        assert np.mean(dist < 1.0) < 0.05  # resting on the nose and ears at most


def test_beards_stand_off_the_skin_where_they_grow(ict):
    from pica_mi.synth.albedo import make_albedo
    from pica_mi.synth.capture_stage import beard_setup
    from pica_mi.synth.hair import displace_along_normals
    from pica_mi.synth.presets import preset
    from pica_mi.synth.styles import style_params

    cfg = preset("pva", head="ict")
    seed = next(s for s in range(50) if style_params(s).beard == "full")
    layers = {}
    make_albedo(ict, seed=seed, size=128, styles=True, layers=layers)
    beard = layers["beard"]
    assert beard.shape == (128, 128) and 0.5 < beard.max() <= 1.0
    offsets = beard_setup(cfg, ict, seed, beard)
    assert offsets is not None and offsets.max() <= 14.0 + 1e-9
    grown = offsets > 1.0
    v = ict.vertices
    chin = v[ict.landmarks["chin"]]
    # the grown vertices are skin around the chin, mouth and cheeks (sideburns at most up to
    # the eyes), never eyes, the shells over them or the mouth's inside
    assert grown.sum() > 50
    eye_y = v[[ict.landmarks["eye_L"], ict.landmarks["eye_R"]], 1].mean()
    assert np.all(v[grown, 1] < eye_y)
    # jaw, cheeks and under the chin; the sideburns of a full beard reach the ears
    assert np.median(np.linalg.norm(v[grown] - chin, axis=1)) < 90
    assert v[grown, 2].min() > chin[2] - 90  # not the nape
    for name, idx in ict.parts.items():
        if any(w in name for w in ("eye", "lacrimal", "mouth", "teeth", "lips")):
            assert not grown[idx].any(), name
    moved = displace_along_normals(v, ict.faces, offsets)
    np.testing.assert_allclose(np.linalg.norm(moved - v, axis=1), offsets, atol=1e-3)
    clean = next(s for s in range(50) if style_params(s).beard == "none")
    assert beard_setup(cfg, ict, clean, beard) is None
    assert beard_setup(preset("pva"), ict, seed, beard) is None  # beard_volume off


def test_shared_wall_and_plates_as_recorded(tmp_path, variant_name):
    """Every camera sees one evenly lit wall; the plates went through each camera's colour
    as its images did; a person written before these settings existed still resumes."""
    from pica_mi.capture.multiface import MultifaceCapture
    from pica_mi.synth.presets import preset
    from pica_mi.synth.stage import background_image, camera_colours, stage_wall
    from pica_mi.synth.synthesize import synthesize

    cfg = preset("pva", n_identities=1, n_cameras=4, width=24, height=24, spp=1,
                 albedo_size=64, unwrap_size=64, coarse_vertices=500,
                 segments={"E001_neutral": {}})
    out = synthesize(cfg, tmp_path / "cap", progress=False)
    cap = MultifaceCapture(out)
    colours = camera_colours(4, cfg.seed)
    for k, cam in enumerate(sorted(cap.cameras)):
        bg = background_image(24, 24, cfg.seed * 100 + k, stage_wall(cfg.seed))
        np.testing.assert_allclose(cap.background(cam), colours[k].apply(bg), atol=6e-3)
    walls = np.array([background_image(64, 64, k, stage_wall(0)).reshape(-1, 3).mean(0)
                      for k in range(12)])
    assert (walls.std(0) / walls.mean(0)).max() < 0.03
    own = np.array([background_image(64, 64, k).reshape(-1, 3).mean(0) for k in range(12)])
    assert (own.std(0) / own.mean(0)).max() > 0.1

    manifest = json.loads((out / "manifest.json").read_text())
    for k in ("beard_volume", "glasses", "identity_modes", "identity_sigma", "head_size_sd"):
        manifest["config"].pop(k)
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert synthesize(cfg, out, progress=False, resume=True) == out
