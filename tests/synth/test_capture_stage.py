"""End to end: a small synthetic capture is complete, deterministic, and consistent with its
own cameras (tracked-mesh vertices projected with the KRT land on the rendered masks)."""
from __future__ import annotations

import json

import numpy as np
import pytest


def small_config(**kw):
    from pica_mi.synth.presets import preset

    base = dict(n_cameras=4, width=40, height=40, spp=2, frames_per_segment=1,
                albedo_size=64, unwrap_size=64, coarse_vertices=600,
                segments={"E001_neutral": {}, "E002_jaw_open": {"jawOpen": 1.0}})
    base.update(kw)
    return preset("pica", **base)


@pytest.fixture(scope="module")
def small_capture(tmp_path_factory, variant_name):
    from pica_mi.synth.synthesize import synthesize

    out = tmp_path_factory.mktemp("synth") / "cap"
    synthesize(small_config(), out, progress=False)
    return out


def test_capture_is_complete(small_capture):
    from pica_mi.capture import Capture

    cap = Capture.open(small_capture)
    info = cap.summary()
    assert info["num_cameras"] == 4 and info["num_frames"] == 2
    for key in ("images", "masks", "tracked_meshes", "head_poses", "textures", "backgrounds"):
        assert info[key]["missing"] == 0, key
    assert cap.validate(check_images=True) == []
    manifest = json.loads((small_capture / "manifest.json").read_text())
    assert manifest["frames"]["E002_jaw_open"]["000001"]["expression"]["jawOpen"] > 0.9
    assert set(manifest["cameras"]) == set(cap.camera_ids)


def test_tracked_mesh_projects_onto_the_mask(small_capture):
    from scipy.ndimage import binary_dilation

    from pica_mi.capture import Capture

    cap = Capture.open(small_capture)
    for segment, frame in cap.frames():
        verts = cap.tracked_mesh(segment, frame)
        pose = cap.head_pose(segment, frame)
        world = verts @ pose[:, :3].T + pose[:, 3]
        for cid in cap.camera_ids:
            cam = cap.camera(cid)
            mask = cap.mask(segment, frame, cid)
            uv, z = cam.project(world)
            inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width - 1) & (uv[:, 1] >= 0) & \
                     (uv[:, 1] < cam.height - 1) & (z > 0)
            assert inside.mean() > 0.95
            px = np.round(uv[inside]).astype(int)
            # the coarse tracking mesh is a decimation of the rendered head: its vertices fall
            # on the rendered head (up to a pixel at the silhouette)
            near_mask = binary_dilation(mask > 0.05, iterations=1)
            assert near_mask[px[:, 1], px[:, 0]].mean() > 0.995, cid
            # while the same vertices shifted by a few pixels do not
            shifted = np.clip(px + [6, 0], 0, cam.width - 1)
            assert near_mask[shifted[:, 1], shifted[:, 0]].mean() < 0.95
            # and the mask is not trivially everything
            assert 0.1 < (mask > 0.5).mean() < 0.9


def test_images_show_colour_differences_between_cameras(small_capture):
    from pica_mi.capture import Capture

    cap = Capture.open(small_capture)
    manifest = cap.manifest
    gains = np.array([manifest["cameras"][c]["gain"] for c in cap.camera_ids])
    assert np.ptp(gains, axis=0).max() > 0.01
    bgs = [cap.background(c) for c in cap.camera_ids]
    assert not np.allclose(bgs[0], bgs[1])


def test_expression_changes_the_images(small_capture):
    from pica_mi.capture import Capture

    cap = Capture.open(small_capture)
    cid = cap.camera_ids[0]
    a = cap.image("E001_neutral", "000000", cid)
    b = cap.image("E002_jaw_open", "000001", cid)
    assert np.abs(a - b).mean() > 0.005


def test_synthesis_is_deterministic(small_capture, tmp_path, variant_name):
    from pica_mi.capture import Capture
    from pica_mi.synth.synthesize import synthesize

    cfg = small_config(segments={"E001_neutral": {}})
    again = synthesize(cfg, tmp_path / "again", progress=False)
    a, b = Capture.open(small_capture), Capture.open(again)
    cid = a.camera_ids[1]
    np.testing.assert_array_equal(a.image("E001_neutral", "000000", cid),
                                  b.image("E001_neutral", "000000", cid))
    np.testing.assert_allclose(a.tracked_mesh("E001_neutral", "000000"),
                               b.tracked_mesh("E001_neutral", "000000"), atol=1e-4)


def test_cli_info_and_render(small_capture, tmp_path, variant_name):
    from pica_mi.cli.main import main

    assert main(["info", str(small_capture)]) == 0
    out = tmp_path / "preview"
    assert main(["render", str(small_capture), "--orbit", "3", "--out", str(out),
                 "--formats", "png,exr,gif,mp4", "--quiet"]) == 0
    assert (out / "orbit.gif").stat().st_size > 100 and (out / "orbit.mp4").stat().st_size > 100
    assert len(list(out.glob("orbit*.png"))) == 3 and len(list(out.glob("orbit*.exr"))) == 3
    cam_out = tmp_path / "cams"
    cid = json.loads((small_capture / "manifest.json").read_text())["cameras"]
    first = sorted(cid)[0]
    assert main(["render", str(small_capture), "--camera", first, "--out", str(cam_out),
                 "--formats", "png", "--quiet"]) == 0
    assert (cam_out / f"{first}.png").exists()


@pytest.mark.parametrize("argv, message", [
    (["render", "{cap}", "--camera", "999999", "--out", "{tmp}/x"], "unknown camera id"),
    (["render", "{cap}", "--segment", "nope", "--out", "{tmp}/x"], "no segment"),
    (["render", "{cap}", "--formats", "bmp", "--out", "{tmp}/x"], "unknown output format"),
    (["info", "{tmp}/does-not-exist"], "does-not-exist"),
    (["synth", "--out", "{cap}"], "not empty"),
    (["synth", "--preset", "prior", "--out", "{tmp}/x", "--cap-deg", "0"], "--cap-deg must be"),
])
def test_cli_bad_input(small_capture, tmp_path, capsys, argv, message, variant_name):
    from pica_mi.cli.main import main

    argv = [a.format(cap=small_capture, tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pica-mi: error:") and message in err[0]
    assert not (tmp_path / "x").exists()


def test_corpus_and_monocular_presets(tmp_path, variant_name):
    from pica_mi.capture import Capture
    from pica_mi.synth.synthesize import synthesize
    from pica_mi.synth.presets import preset

    small = dict(n_cameras=3, width=32, height=32, spp=2, albedo_size=64, unwrap_size=64,
                 coarse_vertices=500)
    corpus = synthesize(preset("pva", n_identities=2, **small,
                               segments={"E001_neutral": {}}), tmp_path / "corpus",
                        progress=False)
    listing = json.loads((corpus / "corpus.json").read_text())
    assert listing["identities"] == ["identity000", "identity001"]
    a = Capture.open(corpus / "identity000")
    b = Capture.open(corpus / "identity001")
    assert a.manifest["identity"]["weights"] != b.manifest["identity"]["weights"]
    # the pva preset gives people styles, recorded per person; the pica preset does not
    assert a.manifest["config"]["styles"] is True
    assert a.manifest["styles"]["beard"] in ("none", "moustache", "goatee", "circle", "full")
    assert a.manifest["config"]["hair_volume"] is False and a.manifest["hair_volume"] is None
    cid = a.camera_ids[0]
    assert np.abs(a.image("E001_neutral", "000000", cid)
                  - b.image("E001_neutral", "000000", cid)).mean() > 0.01

    mono = synthesize(preset("monocular", frames_per_segment=5, **small), tmp_path / "mono",
                      progress=False)
    cap = Capture.open(mono)
    assert cap.manifest["styles"] is None and cap.manifest["hair_volume"] is None
    assert len(cap.cameras) == 1 and cap.num_frames == 5
    poses = np.stack([cap.head_pose(s, f) for s, f in cap.frames()])
    assert np.ptp(poses[:, 0, 2]) > 0.05  # the head turns relative to the camera


def test_prior_preset_covers_people_expressions_and_a_40_degree_dome(ict_dir, tmp_path,
                                                                     variant_name):
    """The generative prior's corpus: ICT people with styles and hair volumes, the twelve
    expressions (every weight an ICT blendshape), cameras within 40 degrees of the front."""
    from pica_mi.capture import Capture
    from pica_mi.head import load_ict_npz
    from pica_mi.synth.presets import preset, prior_segments
    from pica_mi.synth.synthesize import synthesize

    head = load_ict_npz(ict_dir)
    segments = prior_segments()
    assert len(segments) == 12
    for name, weights in segments.items():
        assert set(weights) <= set(head.expression_names), name
    cfg = preset("prior", head=str(ict_dir), n_identities=2, n_cameras=12, width=24, height=24,
                 spp=1, albedo_size=64, unwrap_size=32, coarse_vertices=400,
                 segments={k: segments[k] for k in ("E001_neutral", "V002_ou")})
    assert preset("prior").cap_deg == 40.0 and preset("prior").n_identities == 32
    corpus = synthesize(cfg, tmp_path / "prior", progress=False)
    people = [Capture.open(corpus / n) for n in
              json.loads((corpus / "corpus.json").read_text())["identities"]]
    assert len(people) == 2
    for cap in people:
        assert cap.manifest["config"]["styles"] and cap.manifest["hair_volume"] is not None
        assert sorted(cap.segments) == ["E001_neutral", "V002_ou"] and not cap.validate()
        for cam in cap.cameras.values():
            c = cam.center
            assert np.degrees(np.arccos(c[2] / np.linalg.norm(c))) <= 40.0 + 3.0
        yaws = [np.degrees(np.arctan2(c.center[0], c.center[2])) for c in cap.cameras.values()]
        assert max(yaws) > 25 and min(yaws) < -25        # both sides of the face are seen
    a = people[0]
    cid = a.camera_ids[0]
    ou, neutral = a.segments["V002_ou"][0], a.segments["E001_neutral"][0]
    assert np.abs(a.image("V002_ou", ou, cid) - a.image("E001_neutral", neutral, cid)
                  ).mean() > 1e-3


@pytest.mark.parametrize("styles", ["on", "off"])
def test_synth_cli_styles_switch(tmp_path, capsys, styles, variant_name):
    from pica_mi.cli.main import main

    out = tmp_path / "corpus"
    rc = main(["synth", "--preset", "pva", "--out", str(out), "--identities", "1",
               "--cameras", "1", "--size", "16", "--spp", "1", "--styles", styles, "--quiet"])
    capsys.readouterr()
    assert rc == 0
    manifest = json.loads((out / "manifest.json").read_text())  # one person: a plain capture
    assert manifest["config"]["styles"] is (styles == "on")
    assert (manifest["styles"] is None) is (styles == "off")


def test_synth_cli_hair_volume_switch(tmp_path, capsys, variant_name):
    from pica_mi.capture import Capture
    from pica_mi.cli.main import main

    masks = {}
    for h in ("on", "off"):
        out = tmp_path / f"corpus_{h}"
        rc = main(["synth", "--preset", "pva", "--out", str(out), "--identities", "1",
                   "--cameras", "2", "--size", "32", "--spp", "1", "--hair-volume", h,
                   "--quiet"])
        capsys.readouterr()
        assert rc == 0
        manifest = json.loads((out / "manifest.json").read_text())
        assert manifest["config"]["hair_volume"] is (h == "on")
        assert (manifest["hair_volume"] is None) is (h == "off")
        if h == "on":
            assert 1 <= len(manifest["hair_volume"]["lobes"]) <= 3
        cap = Capture.open(out)
        masks[h] = np.stack([cap.mask("E001_neutral", "000000", c) for c in cap.camera_ids])
    # hair volume only adds to the silhouette
    grown = (masks["on"] > 0.5) & ~(masks["off"] > 0.5)
    shrunk = ~(masks["on"] > 0.5) & (masks["off"] > 0.5)
    assert grown.sum() > 10 and shrunk.sum() <= 2


def _tiny_corpus(n: int, **kw):
    from pica_mi.synth.presets import preset

    small = dict(n_cameras=2, width=24, height=24, spp=1, albedo_size=64, unwrap_size=64,
                 coarse_vertices=500, segments={"E001_neutral": {}})
    small.update(kw)
    return preset("pva", n_identities=n, **small)


def _images(root):
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*.png"))}


def test_parallel_jobs_and_resume_give_the_same_corpus(tmp_path, variant_name):
    """Two jobs render the same images as one; an interrupted corpus resumed (a finished
    person kept as it is, a half-written one rendered over, a missing one added) ends as
    the corpus rendered in one go; extending it to more people keeps the first ones."""
    from pica_mi.synth.synthesize import synthesize

    one = synthesize(_tiny_corpus(3), tmp_path / "one", progress=False)
    two = synthesize(_tiny_corpus(3), tmp_path / "two", progress=False, jobs=2)
    reference = _images(one)
    assert len(reference) == 3 * 7  # per person: 2 images, masks, backgrounds; a texture
    assert _images(two) == reference
    assert json.loads((two / "corpus.json").read_text())["identities"] == [
        "identity000", "identity001", "identity002"]

    # interrupted: person 0 finished, person 1 half-written (manifest without its ground
    # truth, one image lost), person 2 never started, no corpus.json
    cut = tmp_path / "cut"
    synthesize(_tiny_corpus(2), cut, progress=False)
    (cut / "corpus.json").unlink()
    half = cut / "identity001"
    manifest = json.loads((half / "manifest.json").read_text())
    (half / "manifest.json").write_text(json.dumps({"image_sizes": manifest["image_sizes"]}))
    lost = sorted((half / "images").rglob("*.png"))[0]
    lost.unlink()
    kept = cut / "identity000" / "manifest.json"
    kept_time = kept.stat().st_mtime_ns
    synthesize(_tiny_corpus(3), cut, progress=False, resume=True)
    assert kept.stat().st_mtime_ns == kept_time  # the finished person was not rendered again
    assert lost.exists()
    assert _images(cut) == reference
    assert json.loads((cut / "corpus.json").read_text())["identities"] == [
        "identity000", "identity001", "identity002"]
    assert "frames" in json.loads((half / "manifest.json").read_text())


def test_resume_with_other_settings_is_refused(tmp_path, capsys, variant_name):
    from pica_mi.cli.main import main

    out = tmp_path / "corpus"
    args = ["synth", "--preset", "pva", "--out", str(out), "--identities", "2", "--cameras",
            "1", "--size", "16", "--spp", "1", "--quiet"]
    assert main(args) == 0
    capsys.readouterr()
    before = _images(out)
    assert main(args[:-1] + ["--size", "24", "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rendered with other synth settings" in err[0]
    assert "height" in err[0] and "width" in err[0]
    assert _images(out) == before
    assert main(args + ["--resume"]) == 0  # the same settings: nothing left to render
    assert _images(out) == before
    assert main(args + ["--jobs", "0"]) == 2
    assert "--jobs must be >= 1" in capsys.readouterr().err
