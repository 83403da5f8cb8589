"""``pica-mi track``: the fit on exact landmarks (no MediaPipe), a tiny synthetic
talking-head clip tracked as if real (against its manifest), a photo warped by known
similarity transforms (rotation and scale), a video without audio, and the capture it
writes read back. Bad inputs are in tests/test_bad_input_commands.py."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


def _mediapipe_or_skip():
    from pica_mi.track.mediapipe_mesh import mediapipe_missing

    why = mediapipe_missing()
    if why:
        pytest.skip(why)


def _bench():
    if str(BENCH) not in sys.path:
        sys.path.insert(0, str(BENCH))
    import track as bench

    return bench


# ------------------------------------------------------------------ the fit alone
def test_fit_recovers_pose_expression_and_identity_from_exact_landmarks(ict_dir):
    from pica_mi.head import load_ict_npz
    from pica_mi.track.fit import R_FRONT, Fitter, estimate_focal, rotation_from_vec
    from pica_mi.track.ict_map import landmark_basis, load_map

    head = load_ict_npz(ict_dir)
    lmap = load_map()
    fitter = Fitter(landmark_basis(head, lmap), lmap.weights, 256, 256)
    rng = np.random.default_rng(3)
    a_true = np.zeros(len(fitter.a))
    a_true[:6] = rng.normal(0, 0.8, 6)
    fitter.set_identity(a_true)
    f_true = 550.0
    jaw = fitter.expression_names.index("jawOpen")
    truth, obs = [], []
    for k in range(8):
        R = rotation_from_vec(np.radians(rng.uniform(-12, 12, 3))) @ R_FRONT
        t = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), 650.0])
        e = np.zeros(len(fitter.expression_names))
        e[jaw] = k / 8
        uv, _, _ = fitter._project(fitter.points(e), R, t, f_true)
        truth.append((R, e))
        obs.append(uv)
    f = estimate_focal(fitter, obs)
    assert 1 / 1.5 < f / f_true < 1.5      # weakly determined by +-12 degree turns
    frames, _ = fitter.calibrate(obs, f_true)
    for (R, e), fr in zip(truth, frames):
        angle = np.degrees(np.arccos(np.clip((np.trace(fr.R.T @ R) - 1) / 2, -1, 1)))
        assert angle < 0.5
        assert abs(fr.e[jaw] - e[jaw]) < 0.08
        assert fr.rms < 0.3


def _fitter_and_frame(ict_dir):
    from pica_mi.head import load_ict_npz
    from pica_mi.track.fit import R_FRONT, Fitter, Frame, rotation_from_vec
    from pica_mi.track.ict_map import landmark_basis, load_map

    lmap = load_map()
    fitter = Fitter(landmark_basis(load_ict_npz(ict_dir), lmap), lmap.weights, 256, 256)
    rng = np.random.default_rng(5)
    fitter.set_identity(rng.normal(0, 0.5, len(fitter.a)))
    fr = Frame(rotation_from_vec([0.1, -0.2, 0.05]) @ R_FRONT, np.array([5.0, -3.0, 620.0]),
               rng.uniform(0, 0.3, len(fitter.expression_names)))
    return fitter, fr, rng


def test_fit_jacobians_match_finite_differences_with_and_without_depth(ict_dir):
    from pica_mi.track.fit import Frame, rotation_from_vec

    fitter, fr, rng = _fitter_and_frame(ict_dir)
    f = 560.0
    uv = rng.uniform(80, 180, (468, 2))
    for obs in (uv, np.concatenate([uv, rng.normal(0, 10, (468, 1))], axis=1)):
        r, J, Ja = fitter._linearise(obs, fr, f, identity=True)
        assert r.shape == (len(obs) * obs.shape[1],) and J.shape[0] == Ja.shape[0] == len(r)
        eps = 1e-6
        num = np.empty_like(J)
        for i in range(J.shape[1]):
            d = np.zeros(J.shape[1])
            d[i] = eps
            moved = Frame(rotation_from_vec(d[:3]) @ fr.R, fr.t + d[3:6], fr.e + d[6:])
            num[:, i] = (fitter._linearise(obs, moved, f, expression=False)[0] - r) / eps
        assert np.abs(num - J).max() < 1e-4 * np.abs(J).max()
        a0 = fitter.a.copy()
        num_a = np.empty_like(Ja)
        for i in range(Ja.shape[1]):
            d = np.zeros_like(a0)
            d[i] = eps
            fitter.set_identity(a0 + d)
            num_a[:, i] = (fitter._linearise(obs, fr, f, expression=False)[0] - r) / eps
        fitter.set_identity(a0)
        assert np.abs(num_a - Ja).max() < 1e-4 * np.abs(Ja).max()


def test_fit_with_depths_recovers_pitch_and_the_focal_search_refines_between_grid_points(
        ict_dir):
    """Exact landmarks with MediaPipe-style depths (weak-perspective, any offset): the pose
    comes back; the focal search's parabola lands between its grid points."""
    from pica_mi.track.fit import R_FRONT, estimate_focal, focal_from_fov, rotation_from_vec

    fitter, _, rng = _fitter_and_frame(ict_dir)
    f_true = 600.0
    truth, obs = [], []
    for k in range(8):
        R = rotation_from_vec(np.radians([rng.uniform(-15, 15), rng.uniform(-12, 12), 0])) \
            @ R_FRONT
        t = np.array([rng.uniform(-15, 15), rng.uniform(-15, 15), 640.0])
        e = np.zeros(len(fitter.expression_names))
        uv, Q, _ = fitter._project(fitter.points(e), R, t, f_true)
        z = (Q + t)[:, 2]
        depth = f_true * (z / z.mean() - 1.0) + rng.uniform(-50, 50)
        truth.append(R)
        obs.append(np.concatenate([uv, depth[:, None]], axis=1))
    f = estimate_focal(fitter, obs)
    grid = [focal_from_fov(v, 256) for v in (10, 14, 18, 21, 24, 27, 30, 34, 38, 43, 48, 56, 64)]
    assert min(abs(f - g) for g in grid) > 1e-3 * f       # refined, not a grid point
    assert 0.8 < f / f_true < 1.25
    frames, _ = fitter.calibrate(obs, f_true)
    for R, fr in zip(truth, frames):
        assert np.degrees(np.arccos(np.clip((np.trace(fr.R.T @ R) - 1) / 2, -1, 1))) < 0.5


def test_smoothing_keeps_a_constant_track_and_respects_gaps():
    from pica_mi.track.fit import R_FRONT, Frame, rotation_from_vec, smooth_track

    frames = [Frame(rotation_from_vec([0, 0.1 * (i % 2), 0]) @ R_FRONT, np.array([0, 0, 600.0]),
                    np.full(3, 0.5)) for i in range(10)]
    out = smooth_track(frames, np.array([0, 1, 2, 3, 4, 10, 11, 12, 13, 14]), 1.0)
    assert len(out) == 10
    for fr in out:
        assert np.allclose(fr.e, 0.5) and np.allclose(fr.t, [0, 0, 600])
    # alternating yaw 0 / 0.1 rad is pulled towards its mean
    yaw = [np.arctan2(-(fr.R @ R_FRONT.T)[2, 0], (fr.R @ R_FRONT.T)[0, 0]) for fr in out]
    assert max(abs(y - 0.05) for y in yaw[1:4]) < 0.03


# ------------------------------------------------------------------ tiny synthetic clip
@pytest.fixture(scope="session")
def tiny_talking_head(tmp_path_factory, ict_dir, variant_name):
    """A 2-second talking-head capture at 192 x 192, 2 spp (cached for the session)."""
    from pica_mi.synth.speech import speak

    try:
        speak("a")
    except ValueError as exc:
        pytest.skip(str(exc))
    from pica_mi.synth.synthesize import synthesize
    from pica_mi.synth.presets import preset

    root = tmp_path_factory.mktemp("track")
    text = root / "sentences.txt"
    text.write_text("Open your mouth wide.\nHello.\n")
    out = root / "cap"
    cfg = preset("talking-head", head=str(ict_dir), width=192, height=192, spp=2,
                 albedo_size=256, unwrap_size=64, coarse_vertices=500, sentences=str(text),
                 train_seconds=1.5, test_clips=0, turn_deg=12.0)
    synthesize(cfg, out, progress=False)
    return out


@pytest.fixture(scope="session")
def tracked_tiny(tiny_talking_head, tmp_path_factory):
    _mediapipe_or_skip()
    from pica_mi.cli.main import main

    out = tmp_path_factory.mktemp("tracked") / "real"
    video = tiny_talking_head / "preview" / "SEN_train.mp4"
    assert main(["track", str(video), "--out", str(out), "--quiet", "--coarse", "500"]) == 0
    return out


def test_tracking_a_tiny_synthetic_clip_matches_its_ground_truth(tiny_talking_head,
                                                                  tracked_tiny):
    m = _bench().compare_synthetic(tiny_talking_head, tracked_tiny, "SEN_train")
    assert m["face_rate"] >= 0.9, m
    # 2 s at 192 px (its focal length estimated from 10 frames): 2.2 degrees, jawOpen r 0.94
    assert m["rotation_error_median_deg"] <= 4.0, m
    assert m["jaw_open_r"] >= 0.8, m


def test_the_tracked_capture_has_the_synthetic_layout(tiny_talking_head, tracked_tiny):
    from pica_mi.capture import Capture
    from pica_mi.capture.audio import clip_audio

    man = json.loads((tracked_tiny / "manifest.json").read_text())
    synth = json.loads((tiny_talking_head / "manifest.json").read_text())
    seg = "SEN_train"
    n = synth["clips"][seg]["num_frames"]
    assert man["clips"][seg]["num_frames"] == n and man["fps"] == synth["fps"]
    tracked = sorted(man["frames"][seg])
    assert len(tracked) + len(man["skipped"][seg]) == n
    cap = Capture.open(tracked_tiny)
    assert cap.camera_ids == ["000000"]
    assert set(cap.segments) == {seg} and list(cap.segments[seg]) == tracked
    f0 = tracked[0]
    assert cap.image(seg, f0, "000000").shape == (192, 192, 3)
    assert cap.mask(seg, f0, "000000").max() > 0.5
    assert cap.head_pose(seg, f0).shape == (3, 4)
    assert len(cap.tracked_mesh(seg, f0)) == len(cap.tracked_mesh(seg, tracked[-1])) > 100
    assert not cap.validate()
    entry = man["frames"][seg][f0]
    assert set(entry) >= {"time", "expression", "head_pose", "cameras"}
    samples, rate = clip_audio(tracked_tiny, seg)
    assert rate == 16000 and len(samples) == round(n / synth["fps"] * 16000)
    assert not [p for p in tracked_tiny.parent.iterdir() if p.name.startswith(".")]


# ------------------------------------------------------------------ a real photo, warped
def test_a_photo_warped_by_similarity_transforms(tmp_path):
    _mediapipe_or_skip()
    pytest.importorskip("skimage")
    from pica_mi.capture.audio import clip_audio
    from pica_mi.capture.errors import CaptureError
    from pica_mi.track.tracker import track_video

    bench = _bench()
    video = tmp_path / "astronaut.mp4"
    transforms = bench.make_warped_video(video, n=8, size=320)
    out = tmp_path / "out"
    # independent transforms per frame: a jump every frame, so the face is detected afresh
    track_video(video, out, smooth=0.0, follow=False, progress=False, coarse_vertices=500)
    m = bench.compare_warps(out, transforms)
    assert m["tracked"] == 8, m
    assert m["rotation_error_max_deg"] <= 1.5, m
    assert m["scale_error_max"] <= 0.03, m
    # the video has no sound: allowed, and audio-driven training refuses with one line
    man = json.loads((out / "manifest.json").read_text())
    seg = next(iter(man["clips"]))
    assert man["clips"][seg]["audio"] is None and not (out / "audio").exists()
    with pytest.raises(CaptureError, match="no audio"):
        clip_audio(out, seg)


def test_the_face_mesh_loads_its_models_from_the_wheel_without_network(monkeypatch):
    """No download is attempted: Python's sockets refuse to connect, the graphs still run."""
    _mediapipe_or_skip()
    import socket

    pytest.importorskip("skimage")
    import skimage.data

    from pica_mi.track.mediapipe_mesh import FaceMesh, SelfieSegmenter

    def refuse(*args, **kwargs):
        raise AssertionError("network access attempted")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    photo = skimage.data.astronaut()
    with FaceMesh(video=False) as fm:
        assert fm(photo).shape == (468, 3)
    seg = SelfieSegmenter()
    assert 0.1 < seg(photo).mean() < 0.9
    seg.close()
