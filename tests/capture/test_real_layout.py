"""A real Multiface download's layout (no masks, plates or manifest; .bin vertices, a frame
list, statistics, a camera split), read as it comes and completed by ``pica-mi prepare``."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from pica_mi.capture import Capture, CaptureError
from pica_mi.capture import prepare as P
from pica_mi.capture.multiface import read_camera_split, read_frame_list
from pica_mi.cli.main import main as cli
from pica_mi.synth.real_layout import SPLIT_NAME, to_real_layout


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory, variant_name):
    from pica_mi.synth.presets import preset
    from pica_mi.synth.synthesize import synthesize

    cfg = preset("pica", n_cameras=6, width=48, height=48, spp=2, frames_per_segment=2,
                 albedo_size=64, unwrap_size=64, coarse_vertices=500,
                 segments={"E001_neutral": {}, "E002_jaw_open": {"jawOpen": 1.0}})
    return synthesize(cfg, tmp_path_factory.mktemp("synthetic") / "cap", progress=False)


@pytest.fixture(scope="module")
def real(synthetic, tmp_path_factory):
    return to_real_layout(synthetic, tmp_path_factory.mktemp("real") / "cap", heldout_cameras=2)


def _copy(src, tmp_path, name="cap"):
    dst = tmp_path / name
    shutil.copytree(src, dst)
    return dst


def test_the_real_layout_has_what_a_download_has_and_nothing_more(real, synthetic):
    names = {p.name for p in real.iterdir()}
    assert {"KRT", "frame_list.txt", "images", "tracked_mesh", "unwrapped_uv_1024",
            "tex_mean.png", "tex_var.txt", "vert_mean.bin", "vert_var.txt", SPLIT_NAME} == names
    assert not list((real / "tracked_mesh").glob("parts.json"))
    cap, ref = Capture.open(real), Capture.open(synthetic)
    assert cap.manifest == {} and cap.size_source["400001"] == "image"
    assert cap.segments == ref.segments
    s = cap.summary()
    assert s["masks"]["present"] == 0 and s["backgrounds"]["present"] == 0
    assert s["frame_list"] and s["statistics"] == ["tex_mean", "tex_var", "vert_mean",
                                                    "vert_var"]
    assert cap.validate(check_images=True) == []
    for seg, f in ref.frames():
        assert cap.mesh_path(seg, f).suffix == ".bin"
        np.testing.assert_array_equal(cap.tracked_mesh(seg, f), ref.tracked_mesh(seg, f))
    np.testing.assert_array_equal(cap.mesh_topology()[0], ref.mesh_topology()[0])
    stats = cap.statistics()
    verts = np.stack([ref.tracked_mesh(s_, f) for s_, f in ref.frames()])
    np.testing.assert_allclose(stats["vert_mean"], verts.mean(0), atol=1e-4)
    assert stats["vert_var"] == pytest.approx(((verts - verts.mean(0)) ** 2).mean(), rel=1e-4)
    assert stats["tex_mean"].shape == (64, 64, 3) and 0 < stats["tex_mean"].mean() < 255


def test_bin_vertices_without_obj_take_the_first_obj_s_topology(synthetic, tmp_path):
    real = to_real_layout(synthetic, tmp_path / "cap", obj="first")
    objs = sorted((real / "tracked_mesh").rglob("*.obj"))
    assert len(objs) == 1
    cap, ref = Capture.open(real), Capture.open(synthetic)
    for seg, f in ref.frames():
        np.testing.assert_array_equal(cap.tracked_mesh(seg, f, check_topology=True),
                                      ref.tracked_mesh(seg, f))
    assert cap.validate(check_images=True) == []


def test_a_frame_list_decides_which_frames_exist(real, tmp_path):
    root = _copy(real, tmp_path)
    lines = (root / "frame_list.txt").read_text().splitlines()
    (root / "frame_list.txt").write_text("\n".join(lines[:3]) + "\n")
    cap = Capture.open(root)
    assert cap.num_frames == 3
    assert read_frame_list(root / "frame_list.txt") == {
        "E001_neutral": {"000000": 1, "000001": 2}, "E002_jaw_open": {"000002": 3}}


def test_a_frame_list_naming_a_missing_frame_is_one_error_naming_its_line(real, tmp_path):
    root = _copy(real, tmp_path)
    with open(root / "frame_list.txt", "a") as fh:
        fh.write("E002_jaw_open 000099\n")
    with pytest.raises(CaptureError, match=r"frame_list.txt:5: segment 'E002_jaw_open' frame "
                                           r"'000099' is listed but the capture has no images"):
        Capture.open(root)
    (root / "frame_list.txt").write_text("E001_neutral\n")
    with pytest.raises(CaptureError, match=r"frame_list.txt:1: expected '<segment> <frame>'"):
        Capture.open(root)


def test_a_bin_of_the_wrong_length_is_one_error(real, tmp_path, capsys):
    root = _copy(real, tmp_path)
    path = root / "tracked_mesh" / "E002_jaw_open" / "000003.bin"
    path.write_bytes(path.read_bytes()[:-12])
    cap = Capture.open(root)
    with pytest.raises(CaptureError, match=r"000003.bin: mesh has 501 vertices, the topology .* has 502"):
        cap.tracked_mesh("E002_jaw_open", "000003")
    path.write_bytes(path.read_bytes()[:-4])
    with pytest.raises(CaptureError, match=r"not a whole number of vertices"):
        cap.tracked_mesh("E002_jaw_open", "000003")
    assert cli(["info", str(root), "--check"]) == 1
    assert "000003.bin" in capsys.readouterr().out


def test_the_camera_split_json_names_training_and_held_out_cameras(real, tmp_path):
    cap = Capture.open(real)
    train, held = read_camera_split(real / SPLIT_NAME, cap.camera_ids)
    assert len(held) == 2 and set(train) | set(held) == set(cap.camera_ids)
    assert not set(train) & set(held)
    # Multiface's own files repeat the training cameras as test cameras
    same = tmp_path / "same.json"
    same.write_text(json.dumps({"full": {"train": train[:3], "test": train[:3]}}))
    assert read_camera_split(same, cap.camera_ids) == (train[:3], [c for c in cap.camera_ids
                                                                   if c not in train[:3]])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"full": {"train": ["400001", "999999"], "test": []}}))
    with pytest.raises(CaptureError, match=r"bad.json: full.train names camera\(s\) 999999"):
        read_camera_split(bad, cap.camera_ids)
    every = tmp_path / "every.json"
    every.write_text(json.dumps({"full": {"train": cap.camera_ids, "test": cap.camera_ids}}))
    with pytest.raises(CaptureError, match="none is left to hold out"):
        read_camera_split(every, cap.camera_ids)


def test_fit_takes_the_split_json_and_refuses_unknown_cameras_before_writing(real, tmp_path,
                                                                            capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"full": {"train": ["nope"], "test": []}}))
    run = tmp_path / "run"
    args = ["fit", "pica", "--capture", str(real), "--out", str(run), "--iters", "1",
            "--batch", "1", "--image-every", "0", "--quiet"]
    assert cli(args + ["--heldout-cameras-from", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.json: full.train names camera(s) nope" in err and not run.exists()
    assert cli(args + ["--heldout-cameras-from", str(real / SPLIT_NAME)]) == 0
    err = capsys.readouterr().err
    assert "has no masks" in err and "has no background plates" in err
    splits = json.loads((run / "splits.json").read_text())
    train, held = read_camera_split(real / SPLIT_NAME, Capture.open(real).camera_ids)
    assert splits["heldout_cameras"] == held and splits["train_cameras"] == train


def test_per_camera_textures_are_averaged_where_a_frame_has_no_average(real, tmp_path):
    from pica_mi.capture.multiface import MultifaceWriter

    root = _copy(real, tmp_path)
    cap = Capture.open(root)
    seg, f = next(cap.frames())
    avg = cap.texture(seg, f)
    (root / "unwrapped_uv_1024" / seg / "average" / f"{f}.png").unlink()
    w = MultifaceWriter(root)
    half = avg.copy()
    half[:, : avg.shape[1] // 2] = 0.0  # camera A sees the right half only
    w.write_view_texture(seg, f, "400001", half)
    w.write_view_texture(seg, f, "400002", avg)
    cap = Capture.open(root)
    assert cap.has_texture(seg, f) and cap.summary()["view_textures"]["present"] == 2
    got = cap.texture(seg, f)
    np.testing.assert_allclose(got, avg, atol=2e-3)  # 8-bit PNG rounding, not a halved mean


# ---------------------------------------------------------------------------- prepare
def _iou(a, b):
    a, b = a >= 0.5, b >= 0.5
    return (a & b).sum() / max(1, (a | b).sum())


def test_mesh_silhouette_covers_a_triangle_s_area():
    from pica_mi.capture.camera import Camera

    K = np.array([[100.0, 0, 49.5], [0, 100.0, 49.5], [0, 0, 1]])
    cam = Camera("c", K, np.eye(3), np.zeros(3), 100, 100)
    z = 1000.0
    tri_px = np.array([[10.3, 20.7], [80.2, 25.1], [40.6, 90.4]])  # pixel coordinates
    world = np.concatenate([(tri_px - 49.5) / 100.0 * z, np.full((3, 1), z)], 1)
    cov = P.mesh_silhouette(cam, world, np.array([[0, 1, 2]]), supersample=8)
    a, b, c = tri_px
    area = abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0]) / 2
    assert cov.sum() == pytest.approx(area, rel=0.01)
    assert cov.max() == 1.0 and cov.min() == 0.0


def test_soft_mask_is_one_inside_and_falls_over_the_band():
    sil = np.zeros((41, 41), np.float32)
    sil[15:26, 15:26] = 1.0
    m = P.soft_mask(sil, dilate_px=2.0, band_px=4.0)
    assert m[20, 20] == 1.0 and m[20, 27] == 1.0  # 2 px out: dilated
    assert m[20, 29] == pytest.approx(0.5, abs=0.01)  # 4 px out: half-way across the band
    assert m[20, 32] == 0.0 and m[0, 0] == 0.0
    row = m[20, 25:35]
    assert np.all(np.diff(row) <= 0)


def test_prepare_estimates_masks_and_plates_close_to_the_truth_and_resumes(real, synthetic,
                                                                          tmp_path, capsys):
    root = _copy(real, tmp_path)
    assert cli(["info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "`pica-mi prepare` would rasterize them" in out and "would estimate them" in out
    assert cli(["prepare", str(root), "--quiet"]) == 0
    assert "24 masks written (0 kept), 6 plates written (0 kept)" in capsys.readouterr().out
    cap, truth = Capture.open(root), Capture.open(synthetic)
    ious = [_iou(cap.mask(s, f, c), truth.mask(s, f, c)) for s, f in cap.frames()
            for c in cap.camera_ids]
    assert min(ious) > 0.95, ious
    rec = json.loads((root / "prepare.json").read_text())
    gains = truth.manifest["cameras"]
    for c in cap.camera_ids:
        plate = cap.background(c)
        seen = np.zeros(plate.shape[:2], bool)
        # pixels the head leaves free in some frame: there the plate is the median backdrop,
        # which the camera recorded through its colour gain and bias
        gained = np.clip(truth.background(c) * gains[c]["gain"] + gains[c]["bias"], 0, 1)
        hole_fraction = rec["background_hole_fraction"][c]
        err = np.abs(plate - gained).max(axis=2)
        seen = err < 0.02
        assert seen.mean() >= 1.0 - hole_fraction - 0.02
    assert cli(["prepare", str(root), "--quiet"]) == 0  # resumed: nothing left to do
    assert "0 masks written (24 kept), 0 plates written (6 kept)" in capsys.readouterr().out
    assert cli(["info", str(root)]) == 0
    assert "would" not in capsys.readouterr().out


def test_prepare_refuses_a_capture_without_tracked_meshes_before_writing(real, tmp_path,
                                                                       capsys):
    root = _copy(real, tmp_path)
    for p in (root / "tracked_mesh").rglob("*.obj"):
        p.unlink()
    assert cli(["prepare", str(root), "--quiet"]) == 2
    assert "capture has none with faces" in capsys.readouterr().err
    assert not (root / "masks").exists() and not (root / "backgrounds").exists()
    assert cli(["prepare", str(root), "--band", "0"]) == 2
    assert "--band must be > 0" in capsys.readouterr().err


# ---------------------------------------------------------------------------- --size
def test_a_distorted_capture_read_at_its_size_is_the_undistorted_one(synthetic, tmp_path):
    from pica_mi.capture.resample import ResampledCapture

    dist = [0.08, -0.02, 0.001, -0.001, 0.0]
    real = to_real_layout(synthetic, tmp_path / "cap", distortion=dist)
    raw, ref = Capture.open(real), Capture.open(synthetic)
    assert raw.cameras["400001"].has_distortion
    view = (*next(ref.frames()), "400001")
    assert np.abs(raw.image(*view) - ref.image(*view)).max() > 0.03  # the lens moved things
    cap = ResampledCapture(raw, 48, cache_dir=tmp_path / "cache")
    cam = cap.cameras["400001"]
    assert not cam.has_distortion and cam.size == (48, 48) and cam.fx == cam.fy
    np.testing.assert_allclose(cam.K, ref.cameras["400001"].K, rtol=1e-12)
    err = np.abs(cap.image(*view) - ref.image(*view))[4:-4, 4:-4]  # borders: rays left
    assert err.mean() < 0.01 and err.max() < 0.12, (err.mean(), err.max())
    assert list((tmp_path / "cache").rglob("*.png"))  # written once into the cache
    again = ResampledCapture(Capture.open(real), 48, cache_dir=tmp_path / "cache")
    np.testing.assert_allclose(again.image(*view), cap.image(*view), atol=1e-4)


def test_a_capture_read_at_half_size_is_its_box_filtered_image(synthetic):
    import cv2

    from pica_mi.capture.resample import ResampledCapture

    ref = Capture.open(synthetic)
    cap = ResampledCapture(ref, 24, cache_dir=None)
    view = (*next(ref.frames()), "400003")
    cam, big = cap.cameras["400003"], ref.cameras["400003"]
    assert cam.size == (24, 24)
    assert cam.cx == pytest.approx((big.cx + 0.5) / 2 - 0.5)
    box = cv2.resize(ref.image(*view), (24, 24), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(cap.image(*view), box, atol=2e-3)
    np.testing.assert_allclose(cap.mask(*view), cv2.resize(ref.mask(*view), (24, 24),
                                                           interpolation=cv2.INTER_AREA),
                               atol=2e-3)
    assert cap.background("400003").shape == (24, 24, 3)
    assert cap.tracked_mesh(*view[:2]) is not None and cap.summary()["resampled_to"] == 24


def test_fit_refuses_lens_distortion_without_size_and_fits_with_it(synthetic, tmp_path,
                                                                   capsys):
    real = to_real_layout(synthetic, tmp_path / "cap", distortion=[0.05, 0, 0, 0, 0])
    args = ["fit", "pica", "--capture", str(real), "--iters", "2", "--batch", "1",
            "--image-every", "0", "--heldout-cameras", "1", "--quiet"]
    assert cli(args + ["--out", str(tmp_path / "a")]) == 2
    assert "has lens distortion" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    assert cli(args + ["--out", str(tmp_path / "b"), "--size", "32"]) == 0
    info = json.loads((tmp_path / "b" / "pica.json").read_text())
    assert info["image_size"] == 32 and info["data"]["size"] == [32, 32]
    assert cli(["eval", str(tmp_path / "b"), "--split", "heldout-cameras", "--lpips", "none",
                "--out", str(tmp_path / "b" / "m.json"), "--quiet"]) == 0


def test_eval_scores_a_prepared_capture_s_fit_against_the_true_masks(real, synthetic, tmp_path,
                                                                     capsys):
    root = _copy(real, tmp_path)
    assert cli(["prepare", str(root), "--quiet", "--dilate", "3"]) == 0
    run = tmp_path / "run"
    assert cli(["fit", "pica", "--capture", str(root), "--out", str(run), "--iters", "2",
                "--batch", "1", "--image-every", "0", "--heldout-cameras", "2",
                "--quiet"]) == 0
    common = ["eval", str(run), "--split", "heldout-cameras", "--lpips", "none", "--quiet"]
    assert cli(common + ["--out", str(tmp_path / "own.json")]) == 0
    assert cli(common + ["--out", str(tmp_path / "true.json"), "--masks-from",
                         str(synthetic)]) == 0
    own = json.loads((tmp_path / "own.json").read_text())["heldout-cameras"]
    true = json.loads((tmp_path / "true.json").read_text())["heldout-cameras"]
    assert own["n_images"] == true["n_images"] and own["mse"] != pytest.approx(true["mse"])
    other = tmp_path / "other"
    shutil.copytree(synthetic, other)
    shutil.rmtree(other / "images" / "E002_jaw_open")
    shutil.rmtree(other / "tracked_mesh" / "E002_jaw_open")
    shutil.rmtree(other / "unwrapped_uv_1024" / "E002_jaw_open")
    shutil.rmtree(other / "masks" / "E002_jaw_open")
    capsys.readouterr()
    assert cli(common + ["--out", str(tmp_path / "x.json"), "--masks-from", str(other)]) == 2
    assert "--masks-from: has no segment 'E002_jaw_open'" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_refine_keeps_the_inner_silhouette_and_caps_the_ring_by_the_mesh_mask():
    sil = np.zeros((30, 30), np.float32)
    sil[10:20, 10:20] = 1.0
    mask = P.soft_mask(sil, dilate_px=3.0, band_px=2.0)
    person = np.zeros_like(sil)
    person[5:25, 5:15] = 0.8  # the person reaches further left than the mesh, not right
    out = P.refine_mask(mask, sil, person, dilate_px=3.0)
    assert out[15, 15] == 1.0  # inside the eroded silhouette: kept whatever the segmenter says
    assert out[15, 8] == pytest.approx(0.8)  # the dilated ring, where the person is
    assert out[15, 21] == 0.0  # the dilated ring, where the segmenter sees no person
    assert out[15, 2] == 0.0  # beyond the mesh mask: never, whatever the segmenter says
    assert np.all(out <= np.maximum(mask, sil >= 0.5))


def test_prepare_with_selfie_refinement_writes_masks_near_the_truth(real, synthetic, tmp_path,
                                                                   capsys):
    from pica_mi.track.mediapipe_mesh import mediapipe_missing

    if mediapipe_missing():
        pytest.skip("MediaPipe is not installed")
    root = _copy(real, tmp_path)
    assert cli(["prepare", str(root), "--refine", "selfie", "--dilate", "2", "--no-backgrounds",
                "--quiet"]) == 0
    assert "refine selfie" in capsys.readouterr().out
    cap, truth = Capture.open(root), Capture.open(synthetic)
    ious = [_iou(cap.mask(s, f, c), truth.mask(s, f, c)) for s, f in cap.frames()
            for c in cap.camera_ids]
    assert np.mean(ious) > 0.85 and not (root / "backgrounds").exists()


def test_statistics_of_the_wrong_vertex_count_are_a_problem_of_info(real, tmp_path):
    root = _copy(real, tmp_path)
    (root / "vert_mean.bin").write_bytes((root / "vert_mean.bin").read_bytes()[:-12])
    problems = Capture.open(root).validate()
    assert any("vert_mean.bin" in p and "the topology has 502" in p for p in problems), problems
    (root / "tex_var.txt").write_text("a lot\n")
    with pytest.raises(CaptureError, match="tex_var.txt: expected one number"):
        Capture.open(root).statistics()


def test_sentence_audio_of_the_real_layout_is_found_per_segment(real, tmp_path):
    from pica_mi.capture.audio import clip_audio

    root = _copy(real, tmp_path)
    (root / "audio").mkdir()
    rate = 16000
    t = np.arange(rate // 2) / rate
    samples = (0.3 * np.sin(2 * np.pi * 220 * t) * 32767).astype("<i2")
    import wave

    with wave.open(str(root / "audio" / "E002_jaw_open.wav"), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(samples.tobytes())
    cap = Capture.open(root)
    assert cap.summary()["audio"] == ["E002_jaw_open"]
    audio, got_rate = clip_audio(root, "E002_jaw_open")
    assert got_rate == rate and len(audio) == len(samples)
    with pytest.raises(CaptureError, match="has no audio file"):
        clip_audio(root, "E001_neutral")
