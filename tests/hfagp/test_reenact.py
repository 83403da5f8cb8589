"""``pica-mi reenact``: a tiny run driven by its own video's clip (scored against it), a WAV
file, a JSON file of coefficients and an MP4; the head pose carried over between cameras;
the shuffled-audio control; the lip-sync bookkeeping (tracked frames aligned, missing ones
left out) and the lagged correlation; bad inputs refused with nothing written."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.usefixtures("variant")


@pytest.fixture(scope="module")
def tiny_run(tiny_video, tiny_prior_dir, tmp_path_factory, variant_name):
    from pica_mi.cli.main import main

    run = tmp_path_factory.mktemp("reenact") / "run"
    assert main(["--variant", variant_name, "fit", "monocular", "--video", str(tiny_video),
                 "--prior", str(tiny_prior_dir), "--out", str(run), "--quiet", "--iters", "2",
                 "--batch", "3", "--k", "3", "--basis-init", "random", "--ray-grid", "4",
                 "--encoder-size", "16", "--audio-window", "4",
                 "--driver", "rgb", "3dmm", "audio", "--checkpoint-every", "2",
                 "--image-every", "0"]) == 0
    return run


def _video_facts(path):
    import imageio_ffmpeg

    from pica_mi.track.video import probe

    n, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    return n, probe(path).has_audio


def test_lagged_correlation_finds_the_shift_and_skips_missing_frames():
    from pica_mi.metrics.stats import lagged_correlation

    rng = np.random.default_rng(0)
    truth = rng.normal(size=60)
    measured = np.roll(truth, 2)                       # measured follows truth by 2 frames
    measured[:2] = np.nan
    measured[30] = np.nan                              # an untracked frame
    c = lagged_correlation(truth, measured, max_lag=3)
    assert c["best_lag"] == 2 and c["r_best"] == pytest.approx(1.0)
    assert abs(c["r_at_0"]) < 0.5 and c["n"] == 57
    assert lagged_correlation(truth, np.ones(60))["r_best"] is None      # constant: no r
    with pytest.raises(ValueError, match="truth values"):
        lagged_correlation(truth, truth[:-1])


def test_the_head_pose_sits_before_the_new_camera_as_before_the_old():
    from pica_mi.capture.camera import make_camera
    from pica_mi.hfagp.reenact import _relative_pose

    a = make_camera("a", [0, 0, 600], [0, 0, 0], 64, 64, 30.0)
    b = make_camera("b", [300, 100, -400], [10, 0, 0], 64, 64, 30.0)
    pose = np.hstack([np.eye(3), [[5.0], [-3.0], [20.0]]])
    assert np.allclose(_relative_pose(pose, a, a), pose)
    moved = _relative_pose(pose, a, b)
    p = np.array([10.0, 20.0, 30.0])                       # a point of the head
    in_a = a.R @ (pose[:, :3] @ p + pose[:, 3]) + a.t
    in_b = b.R @ (moved[:, :3] @ p + moved[:, 3]) + b.t
    assert np.allclose(in_a, in_b)


def test_reenacting_the_runs_own_clip_scores_it_and_keeps_the_sound(tiny_run, tiny_video,
                                                                    tmp_path, variant_name):
    from pica_mi.capture import Capture
    from pica_mi.cli.main import main

    out = tmp_path / "own"
    assert main(["--variant", variant_name, "reenact", str(tiny_run), "--driver-input",
                 str(tiny_video), "--out", str(out), "--formats", "mp4,png", "--quiet"]) == 0
    rec = json.loads((out / "reenact.json").read_text())
    n_clip = len(Capture.open(tiny_video).segments["SEN_test_01"])
    assert rec["driver"] == "rgb" and rec["frames"] == n_clip and rec["pose"] == "input"
    assert rec["truth"] == "SEN_test_01" and rec["input"]["same_video"]
    assert len(rec["scores"]["records"]) == n_clip
    assert 0 < rec["scores"]["summary"]["psnr"]["mean"] < 60
    assert len(list((out / "frames").glob("*.png"))) == n_clip
    assert _video_facts(out / "reenact.mp4") == (n_clip, True)
    # the 3DMM driver on the same clip's coefficients
    out3 = tmp_path / "coeffs"
    assert main(["--variant", variant_name, "reenact", str(tiny_run), "--driver-input",
                 str(tiny_video), "--driver", "3dmm", "--out", str(out3), "--quiet"]) == 0
    assert json.loads((out3 / "reenact.json").read_text())["driver"] == "3dmm"


def test_a_wav_a_coefficient_file_and_a_video_drive_it(tiny_run, tiny_video, tmp_path,
                                                       variant_name):
    from pica_mi.capture.audio import read_wav
    from pica_mi.cli.main import main

    wav = tiny_video / "audio" / "SEN_test_01.wav"
    samples, rate = read_wav(wav)
    out = tmp_path / "wav"
    assert main(["--variant", variant_name, "reenact", str(tiny_run), "--driver-input",
                 str(wav), "--out", str(out), "--quiet"]) == 0
    rec = json.loads((out / "reenact.json").read_text())
    assert rec["driver"] == "audio" and rec["pose"] == "fixed"
    assert rec["frames"] == int(np.floor(len(samples) / rate * 25.0)) and "scores" not in rec
    assert _video_facts(out / "reenact.mp4") == (rec["frames"], True)

    coeffs = tmp_path / "c.json"
    coeffs.write_text(json.dumps({"fps": 10, "frames": [{"jawOpen": v, "unknown": 1.0}
                                                        for v in (0.0, 0.5, 1.0)]}))
    out = tmp_path / "json"
    assert main(["--variant", variant_name, "reenact", str(tiny_run), "--driver-input",
                 str(coeffs), "--out", str(out), "--truth", "SEN_train", "--formats", "gif",
                 "--quiet"]) == 0
    rec = json.loads((out / "reenact.json").read_text())
    assert rec["driver"] == "3dmm" and rec["frames"] == 3 and rec["fps"] == 10
    assert rec["pose"] == "video" and len(rec["scores"]["records"]) == 3
    assert (out / "reenact.gif").is_file() and not (out / "reenact.mp4").exists()

    out = tmp_path / "mp4"
    assert main(["--variant", variant_name, "reenact", str(tiny_run), "--driver-input",
                 str(tiny_video / "preview" / "SEN_test_01.mp4"), "--out", str(out),
                 "--max-frames", "5", "--quiet"]) == 0
    rec = json.loads((out / "reenact.json").read_text())
    assert rec["driver"] == "rgb" and rec["frames"] == 5 and rec["sound"]


def test_shuffled_audio_permutes_the_windows_in_time(tiny_run, tiny_video):
    import torch

    from pica_mi.hfagp.reenact import load_driver_input
    from pica_mi.hfagp.run import open_run

    method = open_run(tiny_run)
    plain = load_driver_input(method, tiny_video, driver="audio")
    shuffled = load_driver_input(method, tiny_video, driver="audio", shuffle_audio=1)
    assert plain.inputs.shape == shuffled.inputs.shape
    assert not torch.equal(plain.inputs, shuffled.inputs)
    key = lambda x: sorted(map(tuple, x.reshape(len(x), -1)[:, :64].tolist()))  # noqa: E731
    assert key(plain.inputs[:, 2]) == key(shuffled.inputs[:, 2])      # the same windows
    assert np.array_equal(plain.audio[0], shuffled.audio[0])           # the same sound


def test_lip_sync_aligns_the_tracked_frames_with_the_truth(tiny_run, tiny_video, tmp_path,
                                                           monkeypatch):
    """Tracking itself needs faces MediaPipe can find (tests/track); here the tracker's
    output is given, with one frame it missed."""
    import pica_mi.track.tracker as tracker
    from pica_mi.hfagp.reenact import load_driver_input, reenact
    from pica_mi.hfagp.run import open_run

    method = open_run(tiny_run)
    clip = load_driver_input(method, tiny_video, driver="3dmm")
    truth = clip.jaw_open
    F = len(truth)

    def fake_track(video, out, segment, **kw):
        out.mkdir(parents=True)
        frames = {f"{k:06d}": {"expression": {"jawOpen": float(truth[k - 1]) * 0.5}}
                  for k in range(1, F) if k != 4}
        (out / "manifest.json").write_text(json.dumps({"frames": {segment: frames}}))
        return {"seconds": 0.0}

    monkeypatch.setattr(tracker, "track_video", fake_track)
    rec = reenact(method, clip, tmp_path / "lips", track=True, progress=False)
    ls = rec["lip_sync"]
    assert ls["tracked_frames"] == F - 2 and ls["jaw_open_tracked"][4] is None
    assert ls["truth_from"] == "truth clip SEN_test_01"
    assert ls["correlation"]["best_lag"] == 1
    assert ls["correlation"]["r_best"] == pytest.approx(1.0)


@pytest.mark.parametrize("extra, message", [
    (["--driver", "rgb"], "feeds only audio"),
    (["--shuffle-audio", "1", "--driver", "audio", "--segment", "x"], "capture input only"),
    (["--pose", "input"], "needs a capture input"),
    (["--truth", "NOPE"], "no segment"),
    (["--max-frames", "0"], "must be >= 1"),
    (["--track", "--formats", "gif"], "keep mp4"),
])
def test_bad_reenactments_are_refused_with_nothing_written(tiny_run, tiny_video, tmp_path,
                                                           capsys, extra, message):
    from pica_mi.cli.main import main

    out = tmp_path / "out"
    wav = tiny_video / "audio" / "SEN_test_01.wav"
    assert main(["reenact", str(tiny_run), "--driver-input", str(wav), "--out", str(out),
                 "--quiet", *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_inputs_that_are_not_what_reenact_reads(tiny_run, tiny_video, tmp_path, capsys):
    from pica_mi.cli.main import main

    bad_json = tmp_path / "bad.json"
    bad_json.write_text(json.dumps({"frames": [{"notaname": 1.0}]}))
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    cases = [([str(tiny_run), "--driver-input", str(tmp_path / "missing.wav")], "No such file"),
             ([str(tiny_video), "--driver-input", str(bad_json)], "not a fit monocular run"),
             ([str(tiny_run), "--driver-input", str(bad_json)], "no coefficient the run knows"),
             ([str(tiny_run), "--driver-input", str(text)], "notes.txt")]
    for k, (argv, message) in enumerate(cases):
        out = tmp_path / f"out{k}"
        assert main(["reenact", *argv, "--out", str(out), "--quiet"]) == 2
        assert message in capsys.readouterr().err
        assert not out.exists() or not any(out.iterdir())
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("mine")
    assert main(["reenact", str(tiny_run), "--driver-input", str(bad_json), "--out",
                 str(full)]) == 2
    assert "not empty" in capsys.readouterr().err and (full / "keep.txt").read_text() == "mine"


def test_the_mildest_frames_are_kept_and_the_extreme_ones_reported_apart(tiny_run, tiny_video,
                                                                        tmp_path):
    from pica_mi.hfagp.datamanager import MonocularData
    from pica_mi.hfagp.report import VIEW_TRAIN, monocular_report
    from pica_mi.hfagp.run import open_run

    d = MonocularData(tiny_video, encoder_size=16, audio_window=4)
    ext = d.extremity(d.train_frames)
    assert ext.shape == (len(d.train_frames),) and 0 < ext.min() <= ext.max() <= 1
    jaw = np.array([d.coefficients(f)[d.coefficient_names.index("jawOpen")].item()
                    for f in d.train_frames])
    wide = ext > np.median(ext)
    assert jaw[wide].mean() > jaw[~wide].mean()         # an open mouth strays further
    before = list(d.train_frames)
    d.keep_mildest(5)
    assert d.train_frames == [before[k] for k in sorted(np.argsort(ext, kind="stable")[:5])]
    runs = {"a": open_run(tiny_run), "b": open_run(tiny_run)}
    data = monocular_report(runs, tmp_path / "rep", every=1, block=2, lpips=None,
                            large_share=0.5, progress=False)
    group = f"{VIEW_TRAIN}, most extreme 50 %"
    n_train_view = data["summary"]["a"][VIEW_TRAIN]["psnr"]["n"]
    assert group in data["groups"]
    assert data["summary"]["a"][group]["psnr"]["n"] == pytest.approx(n_train_view / 2, abs=1)
    assert data["paired"]["b"][group]["psnr_gain_of_a"]["mean"] == pytest.approx(0.0, abs=1e-9)
    assert "most extreme 50 %" in (tmp_path / "rep" / "report.md").read_text()


def test_the_report_scores_a_run_through_the_driver_it_is_told(tiny_run, tmp_path, capsys,
                                                               variant_name):
    from pica_mi.cli.main import main

    out = tmp_path / "rep"
    assert main(["--variant", variant_name, "report", "monocular", f"rgb={tiny_run}",
                 f"audio={tiny_run}@audio", "--out", str(out), "--every", "1", "--lpips",
                 "none", "--max-frames", "3", "--quiet"]) == 0
    data = json.loads((out / "report.json").read_text())
    assert data["drivers"] == {"rgb": "rgb", "audio": "audio"}
    psnr = {r["run"]: r["psnr"] for r in data["records"] if r["view"] == "train-view"
            and r["frame"] == data["records"][0]["frame"]}
    assert psnr["rgb"] != psnr["audio"]                   # another encoder, another latent
    assert main(["report", "monocular", f"x={tiny_run}@nose", "--out", str(tmp_path / "r2")]) == 2
    assert "@nose is not a driver" in capsys.readouterr().err


def test_a_committed_run_with_only_its_weights_only_checkpoint_opens(tiny_run, tmp_path):
    import shutil

    from pica_mi.hfagp.run import open_run
    from pica_mi.train.checkpoint import weights_only_checkpoint

    small = tmp_path / "committed"
    shutil.copytree(tiny_run, small, ignore=shutil.ignore_patterns("checkpoints", "init.pt"))
    newest = sorted((tiny_run / "checkpoints").glob("step_*.pt"))[-1]
    weights_only_checkpoint(newest, small / "checkpoints" / newest.name)
    a, b = open_run(tiny_run), open_run(small)
    fr = a.data.heldout_frames[0]
    assert b.checkpoint_step == a.checkpoint_step
    assert np.allclose(a.predict(fr)["rgb"], b.predict(fr)["rgb"], atol=5e-3)
    with pytest.raises(FileNotFoundError, match="init.pt"):
        open_run(small, load_weights=False)
