"""The talking-head preset: speech, visemes, audio features, and a tiny capture (ICT head,
32x32, 2 spp, a few short sentences): complete, aligned, deterministic, resumable, and bad
inputs refused with one line before anything is written."""
from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

SENTENCES = "Hi Bob.\nMove it.\nOh, yes.\n"


def _espeak_or_skip():
    from pica_mi.synth.speech import speak

    try:
        speak("a")
    except ValueError as exc:
        pytest.skip(str(exc))


def tiny_config(sentence_file, head, **kw):
    from pica_mi.synth.presets import preset

    base = dict(head=str(head), width=32, height=32, spp=2, albedo_size=64, unwrap_size=64,
                coarse_vertices=500, sentences=str(sentence_file), train_seconds=0.5,
                test_clips=2, test_seconds=0.5)
    base.update(kw)
    return preset("talking-head", **base)


@pytest.fixture(scope="module")
def sentence_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("text") / "sentences.txt"
    path.write_text(SENTENCES)
    return path


@pytest.fixture(scope="module")
def tiny_capture(tmp_path_factory, sentence_file, ict_dir, variant_name):
    _espeak_or_skip()
    from pica_mi.synth.synthesize import synthesize

    out = tmp_path_factory.mktemp("th") / "cap"
    synthesize(tiny_config(sentence_file, ict_dir), out, progress=False)
    return out


# ------------------------------------------------------------------ visemes
def test_viseme_table_covers_espeak_and_the_ict_head(ict_dir):
    _espeak_or_skip()
    from pica_mi.head import load_head
    from pica_mi.synth.speech import BUILTIN_SENTENCES, speak
    from pica_mi.synth.visemes import (PHONEME_VISEMES, VISEME_DOMINANCE, VISEME_WEIGHTS,
                                       VISEMES, viseme_of)

    assert set(VISEME_WEIGHTS) == set(VISEMES) == set(VISEME_DOMINANCE)
    names = set(load_head(ict_dir).expression_names)
    for v, weights in VISEME_WEIGHTS.items():
        assert set(weights) <= names, v
        assert all(0 <= w <= 1 for w in weights.values())
    for v in PHONEME_VISEMES.values():
        assert all(part in VISEMES for part in (v if isinstance(v, tuple) else (v,)))
    # every phoneme espeak-ng speaks in the built-in script is in the table (or its mark-less
    # form is), so no phoneme falls back to the default shape
    spoken = {p for s in BUILTIN_SENTENCES for p, _ in speak(s).phonemes}
    unmapped = {p for p in spoken if p not in PHONEME_VISEMES
                and p.rstrip("0123456789#;-") not in PHONEME_VISEMES}
    assert not unmapped
    # the shapes mean what their names say
    jaw = {v: w.get("jawOpen", 0) for v, w in VISEME_WEIGHTS.items()}
    assert max(jaw, key=jaw.get) == "aa" and jaw["PP"] <= 0.05
    pucker = {v: w.get("mouthPucker", 0) for v, w in VISEME_WEIGHTS.items()}
    assert max(pucker, key=pucker.get) == "ou"
    assert viseme_of("@2") == "E" and viseme_of("aI") == ("aa", "ih")
    assert viseme_of("i@3") == ("ih", "E") and viseme_of("Qx") == "nn"


def test_coarticulation_blends_and_closes_the_lips():
    from pica_mi.synth.visemes import mouth_weights

    # "ma-ha-ma": lips close on m, the weak h takes the open vowels' shape
    ph = [("_", 0.0), ("m", 0.3), ("A:", 0.38), ("h", 0.55), ("A:", 0.6), ("m", 0.8),
          ("A:", 0.88), ("_", 1.05)]
    t = np.arange(0, 1.3, 0.005)
    w = mouth_weights(ph, 1.3, t)
    jaw = w["jawOpen"]
    at = lambda s: jaw[int(round(s / 0.005))]  # noqa: E731
    assert at(0.34) < 0.12 and at(0.84) < 0.12           # closures reached
    assert at(0.46) > 0.45 and at(0.68) > 0.45            # vowels open
    assert at(0.575) > 0.4                                # h coarticulated, not closed
    assert at(0.1) < 0.01 and at(1.25) < 0.01             # neutral in the pauses
    assert np.abs(np.diff(jaw)).max() < 0.2               # ramps, no jumps (0.6 at once)
    # a weight curve is a convex blend of the targets: within [0, max target]
    assert jaw.min() >= 0 and jaw.max() <= 0.6 + 1e-9


def test_blinks_and_head_motion_are_natural():
    from pica_mi.synth.visemes import blink_weights, head_motion

    rng = np.random.default_rng(3)
    t = np.arange(0, 120, 0.002)
    w, blinks = blink_weights(120.0, t, rng)
    starts = np.array([b[0] for b in blinks])
    assert 10 <= len(blinks) <= 70  # 5-35 a minute
    assert np.diff(starts).min() >= 0.8
    assert 0.85 <= w.max() <= 1.0 and w.min() == 0.0
    assert (w > 0.5).mean() < 0.1  # eyes open most of the time
    angles, trans, turns = head_motion(120.0, np.arange(0, 120, 0.04), rng, 3.0, 3.0)
    assert turns and all(10 <= abs(tr[3]) <= 20 for tr in turns)
    wander = angles[:, 1:]  # pitch and roll: no turns
    assert 0.3 < wander.std() < 2.0 and np.abs(wander).max() < 6
    assert 0.5 < trans.std() < 3.0
    assert np.abs(angles[:, 0]).max() < 20 + 3 * 3.0


# ------------------------------------------------------------------ speech and audio
def test_phoneme_onsets_agree_with_the_energy_onsets():
    """The measurement of the issue: phrase-initial phoneme onsets vs the WAV's energy
    onsets, median within 20 ms, for both voices; onsets shifted by 60 ms do not pass."""
    _espeak_or_skip()
    from pica_mi.synth.onsets import onset_errors
    from pica_mi.synth.speech import BUILTIN_SENTENCES, SAMPLE_RATE, compose_clip, speak

    for voice, rate in (("en-us", 160), ("en+f3", 130)):
        clip = compose_clip([speak(s, voice, rate) for s in BUILTIN_SENTENCES[:6]],
                            np.random.default_rng(0))
        err = onset_errors(clip.phonemes, clip.samples, SAMPLE_RATE)
        assert len(err) >= 6
        assert np.median(err) <= 0.020, (voice, err)
        late = [(p, t + 0.06) for p, t in clip.phonemes]
        assert np.median(onset_errors(late, clip.samples, SAMPLE_RATE)) > 0.040


def test_mel_filterbank_and_frame_alignment():
    from pica_mi.capture import audio

    fb = audio.mel_filterbank()
    assert fb.shape == (audio.N_MELS, audio.N_FFT // 2 + 1) and (fb >= 0).all()
    assert (fb.sum(1) > 0).all()  # no empty band
    sr = audio.SAMPLE_RATE
    t = np.arange(2 * sr) / sr
    tone = 0.5 * np.sin(2 * np.pi * 1000 * t)
    mel = audio.log_mel(tone, sr)
    assert mel.shape == (2 * sr // audio.HOP_LENGTH + 1, audio.N_MELS)
    centre = (fb * np.linspace(0, sr / 2, fb.shape[1])).sum(1) / fb.sum(1)
    assert abs(centre[np.argmax(mel[100])] - 1000) < 60
    # a burst at 1.0 s is at the centre of video frame 25's window
    x = np.zeros(2 * sr, np.float32)
    x[sr - 80:sr + 80] = 0.8
    feats = audio.frame_features(x, sr, 50, fps=25.0)
    assert feats.shape == (50, audio.CONTEXT, audio.N_MELS)
    energy = feats[25].mean(1)
    assert abs(int(np.argmax(energy)) - audio.CONTEXT // 2) <= 1
    assert feats[0, 0].max() == audio.SILENCE_DB  # before the start: silence
    # resampled input lands on the same time line
    from scipy.signal import resample_poly

    x44 = resample_poly(x, 441, 160)
    f44 = audio.frame_features(x44, 44100, 50, fps=25.0)
    assert abs(int(np.argmax(f44[25].mean(1))) - audio.CONTEXT // 2) <= 1


def test_mel_filterbank_matches_librosa_where_installed():
    librosa = pytest.importorskip("librosa")
    from pica_mi.capture import audio

    ref = librosa.filters.mel(sr=audio.SAMPLE_RATE, n_fft=audio.N_FFT, n_mels=audio.N_MELS)
    np.testing.assert_allclose(audio.mel_filterbank(), ref, rtol=1e-4, atol=1e-7)


def test_wav_round_trip_and_bad_wav(tmp_path):
    from pica_mi.capture.audio import read_wav, write_wav
    from pica_mi.capture.errors import CaptureError

    x = np.sin(np.linspace(0, 100, 1600)).astype(np.float32) * 0.5
    write_wav(tmp_path / "a.wav", x, 16000)
    y, sr = read_wav(tmp_path / "a.wav")
    assert sr == 16000 and np.abs(x - y).max() < 1e-4
    (tmp_path / "b.wav").write_bytes(b"RIFF0000WAVEjunk")
    with pytest.raises(CaptureError, match="b.wav"):
        read_wav(tmp_path / "b.wav")


# ------------------------------------------------------------------ the capture
def test_capture_is_complete_and_checks(tiny_capture):
    from pica_mi.capture import Capture
    from pica_mi.capture.audio import read_wav
    from pica_mi.cli.main import main
    from pica_mi.synth.talking_head import OFFVIEWS

    cap = Capture.open(tiny_capture)
    assert cap.validate(check_images=True) == []
    assert main(["info", str(tiny_capture), "--check"]) == 0
    m = cap.manifest
    assert list(m["clips"]) == ["SEN_train", "SEN_test_01", "SEN_test_02"]
    assert cap.camera_ids == ["000000"] + [name for name, _, _ in OFFVIEWS]
    train, t1, t2 = (m["clips"][k] for k in m["clips"])
    assert train["split"] == "train" and t1["split"] == t2["split"] == "test"
    assert (t1["voice"], t1["rate"]) == ("en-us", 160) and (t2["voice"], t2["rate"]) == ("en+f3", 130)
    used = {s["text"] for c in m["clips"].values() for s in c["sentences"]}
    assert not ({s["text"] for s in train["sentences"]} & {s["text"] for s in t1["sentences"]})
    assert used <= set(SENTENCES.split("\n"))
    for seg, clip in m["clips"].items():
        samples, sr = read_wav(tiny_capture / clip["audio"])
        assert sr == 16000 and len(samples) == clip["num_samples"]
        assert len(samples) == clip["num_frames"] * sr // 25  # audio as long as the video
        assert len(cap.segments[seg]) == clip["num_frames"]
        assert clip["phonemes"] and all(p["viseme"] for p in clip["phonemes"])
        frames = m["frames"][seg]
        for k, f in enumerate(sorted(frames)):
            assert frames[f]["time"] == pytest.approx(k / 25)
            want = ["000000"] + ([n for n, _, _ in OFFVIEWS]
                                 if clip["split"] == "test" and k % 4 == 0 else [])
            assert frames[f]["cameras"] == want
            for cid in cap.camera_ids:
                assert cap.has_image(seg, f, cid) == (cid in want)
        # the mouth opens while speaking and rests in the lead-in silence
        jaw = np.array([frames[f]["expression"].get("jawOpen", 0) for f in sorted(frames)])
        assert jaw[:3].max() < 0.02 and jaw.max() > 0.12
        assert (tiny_capture / clip["preview"]).stat().st_size > 1000


def test_offview_cameras_look_at_the_head(tiny_capture):
    from pica_mi.capture import Capture

    cap = Capture.open(tiny_capture)
    main = cap.camera("000000")
    seg = "SEN_test_01"
    f = cap.segments[seg][0]
    for cid in cap.camera_ids[1:]:
        cam = cap.camera(cid)
        assert np.linalg.norm(cam.center) == pytest.approx(np.linalg.norm(main.center), rel=0.05)
        mask = cap.mask(seg, f, cid)
        assert 0.1 < (mask > 0.5).mean() < 0.9
    yaw = np.degrees(np.arctan2(cap.camera("offview_yaw+30").center[0],
                                cap.camera("offview_yaw+30").center[2]))
    assert 25 < yaw < 35  # towards the subject's left (+X)
    assert cap.camera("offview_pitch+15").center[1] > main.center[1] + 100
    colours = json.loads((tiny_capture / "manifest.json").read_text())["cameras"]
    assert len(colours) == 6 and all(c == colours["000000"] for c in colours.values())


def test_preview_has_an_audio_track(tiny_capture):
    import imageio_ffmpeg

    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i",
                            str(tiny_capture / "preview" / "SEN_train.mp4")],
                           capture_output=True, text=True)
    assert "Audio: aac" in probe.stderr and "Video: h264" in probe.stderr


def test_resume_renders_the_rest_and_matches(tiny_capture, sentence_file, ict_dir, tmp_path,
                                             monkeypatch, variant_name):
    """A run stopped after a few images, resumed, gives the files of the uninterrupted run
    (same seed: synthesis is deterministic); resuming with other settings is refused."""
    from pica_mi.synth import capture_stage
    from pica_mi.synth.synthesize import synthesize

    cfg = tiny_config(sentence_file, ict_dir)
    out = tmp_path / "cap"
    render = capture_stage.CaptureStage.render
    calls = {"n": 0}

    def stop_after_some(self, *a, **kw):
        calls["n"] += 1
        if calls["n"] > 30:
            raise KeyboardInterrupt
        return render(self, *a, **kw)

    monkeypatch.setattr(capture_stage.CaptureStage, "render", stop_after_some)
    with pytest.raises(KeyboardInterrupt):
        synthesize(cfg, out, progress=False)
    monkeypatch.setattr(capture_stage.CaptureStage, "render", render)
    done = sorted(out.glob("tracked_mesh/*/*_transform.txt"))
    assert 0 < len(done) <= 30
    stamp = {p: p.stat().st_mtime_ns for p in done}
    synthesize(cfg, out, progress=False, resume=True)
    assert all(p.stat().st_mtime_ns == t for p, t in stamp.items())  # kept, not re-rendered

    def files(root):
        return sorted(p.relative_to(root) for p in root.rglob("*")
                      if p.is_file() and p.suffix != ".mp4" and p.name != "manifest.json")

    assert files(out) == files(tiny_capture)
    for rel in files(out):
        assert (out / rel).read_bytes() == (tiny_capture / rel).read_bytes(), rel
    a = json.loads((out / "manifest.json").read_text())
    b = json.loads((tiny_capture / "manifest.json").read_text())
    a.pop("seconds"), b.pop("seconds")
    assert a == b
    with pytest.raises(ValueError, match="other synth settings"):
        synthesize(tiny_config(sentence_file, ict_dir, seed=5), out, progress=False,
                   resume=True)


def test_the_plan_is_deterministic_by_seed(sentence_file, ict_dir):
    _espeak_or_skip()
    from pica_mi.head import load_head
    from pica_mi.synth.talking_head import frame_plan, plan_clips

    names = load_head(ict_dir).expression_names

    def plan(seed):
        cfg = tiny_config(sentence_file, ict_dir, seed=seed)
        clips = plan_clips(cfg)
        return clips, frame_plan(cfg, clips, names)

    (c1, p1), (c2, p2), (_, p3) = plan(0), plan(0), plan(1)
    for a, b in zip(c1, c2):
        np.testing.assert_array_equal(a["clip"].samples, b["clip"].samples)
        assert a["clip"].phonemes == b["clip"].phonemes
    assert [f["expression"] for f in p1] == [f["expression"] for f in p2]
    np.testing.assert_array_equal(np.array([f["head_pose"] for f in p1]),
                                  np.array([f["head_pose"] for f in p2]))
    n = min(len(p1), len(p3))
    assert not np.allclose(np.array([f["head_pose"] for f in p1[:n]]),
                           np.array([f["head_pose"] for f in p3[:n]]))


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("case", ["empty sentences", "comments only", "missing sentences",
                                  "too few sentences", "unknown voice", "unknown test voice",
                                  "espeak missing", "option of another preset"])
def test_bad_input_is_one_line_and_writes_nothing(case, tmp_path, capsys, monkeypatch,
                                                  ict_dir, variant_name):
    from pica_mi.cli.main import main

    text = tmp_path / "s.txt"
    text.write_text(SENTENCES)
    out = tmp_path / "out"
    argv = ["synth", "--preset", "talking-head", "--out", str(out), "--size", "16",
            "--spp", "1", "--head", str(ict_dir), "--train-seconds", "0.5",
            "--test-seconds", "0.5", "--test-clips", "2", "--quiet", "--sentences", str(text)]
    expect = str(text)
    if case == "empty sentences":
        text.write_text("")
    elif case == "comments only":
        text.write_text("# a comment\n\n   \n")
    elif case == "missing sentences":
        text.unlink()
    elif case == "too few sentences":
        text.write_text("Hi.\nYes.\n")
        expect = "needs at least 3"
    elif case == "unknown voice":
        _espeak_or_skip()
        argv += ["--voice", "xx-nonexistent"]
        expect = "xx-nonexistent"
    elif case == "unknown test voice":
        _espeak_or_skip()
        argv += ["--test-voice", "yy-nonexistent"]
        expect = "yy-nonexistent"
    elif case == "espeak missing":
        monkeypatch.setenv("PICA_MI_ESPEAK_LIB", str(tmp_path / "libespeak-ng.so.1"))
        expect = "espeak-ng is not installed"
    elif case == "option of another preset":
        argv = ["synth", "--out", str(out), "--voice", "en-us"]
        expect = "--voice"
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pica-mi: error:") and expect in err[0], err
    assert not out.exists()


def test_setup_script_installs_espeak():
    from pathlib import Path

    setup = (Path(__file__).resolve().parents[2] / "scripts" / "setup.sh").read_text()
    assert "espeak-ng" in setup and "libespeak-ng" in setup
    assert shutil.which("bash")
