"""``pica-mi reenact RUN --driver-input INPUT --out OUT``: an HFA-GP avatar driven by another
clip's frames, expression coefficients or speech.

**Inputs** (``INPUT``), and the driver each can feed (``--driver``; default the first of
those the run trained that the input feeds):

* a **capture** folder in the talking-head layout (``synth --preset talking-head``, ``pica-mi
  track``; ``--segment``, default its first held-out clip): its frames at its full-view
  camera (``rgb``), the manifest's expression coefficients (``3dmm``), the clip's audio
  (``audio``), and its head poses;
* a **WAV** file (``audio``);
* a **JSON** file of expression coefficients (``3dmm``): a list with one ``{name: weight}``
  per frame, or ``{"fps": F, "frames": [...]}`` of the same; names the run never saw are
  ignored, absent ones are 0;
* any other file is read as a **video** (through ffmpeg): its frames (``rgb``; each resized
  whole to the RGB encoder's input, so the face should be framed as in the training video)
  and its sound (``audio``).

**Head pose** (``--pose``): ``input`` the capture input's poses, carried over relative to its
camera (the head sits before the run's camera as it sat before the input's); ``video`` the
run's own video's poses of the ``--truth`` clip, frame by frame; ``fixed`` the first training
frame's. Default: ``input`` for a capture, else ``video`` with ``--truth``, else ``fixed``.

**Truth** (``--truth SEGMENT``, a clip of the run's video; default the input's clip when the
input is the run's own video): the k-th rendered frame is scored against the clip's k-th
frame at the video's camera over its head mask (8-bit sRGB, as ``eval``: PSNR, SSIM, alpha
IoU), intervals over blocks of 40 frames.

**Lip sync** (``--track``): the written MP4 is tracked (:func:`pica_mi.track.tracker.
track_video`) and the rendered avatar's ``jawOpen`` correlated with the true one (the truth
clip's coefficients, else the capture input's) at lags of -3 to 3 frames
(:func:`pica_mi.metrics.stats.lagged_correlation`). ``--shuffle-audio SEED`` permutes the
audio driver's per-frame windows in time (the sound track stays as it was): the control
whose correlation should vanish.

Written: ``OUT/reenact.mp4`` (H.264, with the input's sound as AAC when it has any),
``OUT/reenact.gif`` and ``OUT/frames/<k>.png`` as ``--formats`` asks, ``OUT/audio.wav`` (the
sound muxed), ``OUT/tracked/`` (``--track``) and ``OUT/reenact.json`` (input, driver, pose,
frames, seconds, scores, lip sync).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

__all__ = ["DriverClip", "load_driver_input", "reenact", "BLOCK"]

BLOCK = 40
MAX_LAG = 3


@dataclass
class DriverClip:
    """One driver's inputs for F frames.

    ``inputs`` (F, ...) as the driver's encoder reads them; ``fps``; ``audio`` (samples,
    rate) to mux, or None; ``poses`` F (3, 4) head poses in the run's world, or None;
    ``jaw_open`` (F,) the input's own jawOpen weights, or None; ``source`` what it came from.
    """

    driver: str
    inputs: torch.Tensor
    fps: float
    audio: tuple | None = None
    poses: list | None = None
    jaw_open: np.ndarray | None = None
    source: dict = field(default_factory=dict)


def _driver_for(method, feeds: tuple, driver: str | None, what: str) -> str:
    trained = method.cfg.drivers
    if driver is not None:
        if driver not in trained:
            raise ValueError(f"--driver {driver}: the run trained only {', '.join(trained)}")
        if driver not in feeds:
            raise ValueError(f"--driver {driver}: {what} feeds only {', '.join(feeds)}")
        return driver
    usable = [d for d in trained if d in feeds]
    if not usable:
        raise ValueError(f"{what} feeds the {'/'.join(feeds)} driver(s); the run trained "
                         f"{', '.join(trained)}")
    return usable[0]


def _relative_pose(pose: np.ndarray, source_camera, target_camera) -> np.ndarray:
    """(3, 4) head pose ``pose`` before ``source_camera`` moved to sit likewise before
    ``target_camera``."""
    head = np.eye(4)
    head[:3] = pose
    moved = target_camera.camera_to_world() @ source_camera.world_to_camera() @ head
    return moved[:3]


def _shuffled(features: np.ndarray, seed: int) -> np.ndarray:
    return features[np.random.default_rng(seed).permutation(len(features))]


def _audio_inputs(method, samples, rate, n_frames, fps, shuffle_audio):
    from pica_mi.capture.audio import frame_features
    from pica_mi.hfagp.datamanager import Frame

    feats = frame_features(samples, rate, n_frames, fps)
    if shuffle_audio is not None:
        feats = _shuffled(feats, shuffle_audio)
    return torch.stack([method.data.audio_input(Frame("input", str(i)), features=feats)
                        for i in range(n_frames)])


def load_driver_input(method, path, driver: str | None = None, segment: str | None = None,
                      max_frames: int | None = None, shuffle_audio: int | None = None
                      ) -> DriverClip:
    """Read ``path`` (module docstring) into the inputs of one of ``method``'s drivers."""
    from pica_mi.capture.errors import CaptureError

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    fps = method.data.fps
    if path.is_dir():
        return _capture_input(method, path, driver, segment, max_frames, shuffle_audio)
    if segment is not None:
        raise ValueError("--segment applies to a capture input only")
    suffix = path.suffix.lower()
    if suffix == ".wav":
        from pica_mi.capture.audio import read_wav

        driver = _driver_for(method, ("audio",), driver, f"{path.name} (a WAV file)")
        samples, rate = read_wav(path)
        n = int(np.floor(len(samples) / rate * fps))
        if n < 1:
            raise CaptureError(path, f"shorter than one frame at {fps:g} fps")
        n = min(n, max_frames or n)
        return DriverClip(driver, _audio_inputs(method, samples, rate, n, fps, shuffle_audio),
                          fps, audio=(samples[:int(np.ceil(n / fps * rate))], rate),
                          source={"kind": "wav", "path": str(path)})
    if suffix == ".json":
        driver = _driver_for(method, ("3dmm",), driver, f"{path.name} (coefficients)")
        return _coefficient_file(method, path, driver, max_frames)
    from pica_mi.track.video import frames as video_frames
    from pica_mi.track.video import probe, read_audio

    info = probe(path)
    feeds = ("rgb", "audio") if info.has_audio else ("rgb",)
    driver = _driver_for(method, feeds, driver, f"{path.name} (a video"
                         f"{'' if info.has_audio else ' without sound'})")
    n = min(info.num_frames, max_frames or info.num_frames)
    audio = None
    if info.has_audio:
        rate = 16000
        audio = (read_audio(info, rate, int(round(n / info.fps * rate))), rate)
    if driver == "rgb":
        from pica_mi.capture.images import srgb_to_linear
        from pica_mi.hfagp.datamanager import Frame

        xs = []
        for i, rgb in enumerate(video_frames(info)):
            if i >= n:
                break
            linear = srgb_to_linear(rgb.astype(np.float32) / 255.0)
            xs.append(method.data.rgb_input(Frame("input", str(i)), image=linear))
        inputs = torch.stack(xs)
    else:
        inputs = _audio_inputs(method, audio[0], audio[1], n, info.fps, shuffle_audio)
    return DriverClip(driver, inputs, info.fps, audio=audio,
                      source={"kind": "video", "path": str(path), "frames": len(inputs)})


def _coefficient_file(method, path: Path, driver: str, max_frames) -> DriverClip:
    from pica_mi.capture.errors import CaptureError

    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(path, f"not JSON ({exc})") from None
    fps = method.data.fps
    if isinstance(data, dict):
        fps = float(data.get("fps", fps))
        data = data.get("frames")
    if not isinstance(data, list) or not data or not all(isinstance(f, dict) for f in data):
        raise CaptureError(path, "expected a list of {name: weight} per frame, or "
                                 "{\"frames\": [...]}")
    names = method.data.coefficient_names
    data = data[:max_frames] if max_frames else data
    try:
        rows = [[float(f.get(n, 0.0)) for n in names] for f in data]
    except (TypeError, ValueError):
        raise CaptureError(path, "coefficient weights must be numbers") from None
    x = np.asarray(rows, np.float32)
    if not np.isfinite(x).all():
        raise CaptureError(path, "coefficient weights must be finite")
    if not any(n in f for f in data for n in names):
        raise CaptureError(path, f"no coefficient the run knows (it knows {len(names)}, e.g. "
                                 f"{', '.join(names[:3])})")
    jaw = np.array([float(f.get("jawOpen", 0.0)) for f in data]) if "jawOpen" in names else None
    return DriverClip(driver, torch.from_numpy(x), fps, jaw_open=jaw,
                      source={"kind": "coefficients", "path": str(path)})


def _capture_input(method, root: Path, driver, segment, max_frames, shuffle_audio
                   ) -> DriverClip:
    from pica_mi.capture.audio import clip_audio
    from pica_mi.capture.errors import CaptureError
    from pica_mi.hfagp.datamanager import MonocularData, frames_of

    cfg = method.cfg
    same = root.resolve() == Path(method.data.root).resolve()
    data = method.data if same else MonocularData(
        root, cfg.encoder_size, cfg.audio_window,
        coefficient_names=method.data.coefficient_names)
    if segment is None:
        segment = (data.heldout_frames or data.train_frames)[0].segment
    frames = frames_of(data, segment)[:max_frames]
    feeds = ("rgb",) + (("3dmm",) if data.has_coefficients else ()) + ("audio",)
    driver = _driver_for(method, feeds, driver, f"capture {root.name}")
    audio = None
    try:
        audio = clip_audio(data.root, segment)
    except (CaptureError, OSError):
        if driver == "audio":
            raise
    if driver == "audio":
        inputs = _audio_inputs(method, audio[0], audio[1], len(frames), data.fps, shuffle_audio)
    else:
        inputs = torch.stack([data.driver_input(driver, fr) for fr in frames])
    if audio is not None:
        audio = (audio[0][:int(np.ceil(len(frames) / data.fps * audio[1]))], audio[1])
    poses = [_relative_pose(data.head_pose(fr), data.camera, method.data.camera)
             for fr in frames]
    jaw = None
    if data.has_coefficients:
        jaw = np.array([data.weight(fr, "jawOpen") for fr in frames])
    return DriverClip(driver, inputs, data.fps, audio=audio, poses=poses, jaw_open=jaw,
                      source={"kind": "capture", "path": str(root), "segment": segment,
                              "same_video": same, "frames": len(frames)})


def _truth_frames(method, segment: str, n: int) -> list:
    from pica_mi.capture.errors import CaptureError
    from pica_mi.hfagp.datamanager import frames_of

    frames = frames_of(method.data, segment)
    if len(frames) < n:
        raise CaptureError(method.data.root, f"--truth {segment} has {len(frames)} frames, "
                                             f"the input {n}")
    return frames[:n]


def reenact(method, clip: DriverClip, out, pose: str | None = None, truth: str | None = None,
            formats=("mp4",), size: int | None = None, track: bool = False,
            progress: bool = True) -> dict:
    """Drive ``method`` (an opened HFA-GP run) with ``clip`` and write ``out`` (module
    docstring); returns the record written to ``reenact.json``."""
    from tqdm.auto import tqdm

    from pica_mi.io import atomic_write_text
    from pica_mi.render.outputs import to_uint8, write_animation, write_video, write_views

    t0 = time.time()
    out = Path(out)
    d, F = method.data, len(clip.inputs)
    if truth is None and clip.source.get("same_video"):
        truth = clip.source["segment"]
    truth_frames = _truth_frames(method, truth, F) if truth is not None else None
    pose = pose or ("input" if clip.poses is not None else
                    "video" if truth_frames is not None else "fixed")
    if pose == "input":
        if clip.poses is None:
            raise ValueError("--pose input needs a capture input (a file carries no head pose)")
        poses = clip.poses
    elif pose == "video":
        if truth_frames is None:
            raise ValueError("--pose video needs --truth SEGMENT (whose poses to take)")
        poses = [d.head_pose(fr) for fr in truth_frames]
    elif pose == "fixed":
        poses = [d.head_pose(d.train_frames[0])] * F
    else:
        raise ValueError(f"--pose must be input, video or fixed, got {pose!r}")
    if track and "mp4" not in formats:
        raise ValueError("--track tracks the written MP4: keep mp4 in --formats")
    camera = d.camera if not size else d.camera.scaled(size / d.camera.width)
    bg = d.background().permute(2, 0, 1)[None]
    if size:
        bg = torch.nn.functional.interpolate(bg, size=(camera.height, camera.width),
                                             mode="area")
    bg = bg[0].permute(1, 2, 0).to(method.device)
    out.mkdir(parents=True, exist_ok=True)
    gen = method.model.generator
    rgbs, alphas = [], []
    with torch.no_grad():
        ws = torch.cat([method.model.ws(clip.driver, clip.inputs[i:i + 64].to(method.device))
                        for i in range(0, F, 64)])
        for k in tqdm(range(F), desc=f"reenact ({clip.driver})", unit="frame",
                      disable=not progress):
            r = gen.synthesize(ws[k], camera, poses[k])
            rgbs.append((r["rgb"] + (1.0 - r["alpha"])[..., None] * bg).cpu().numpy())
            alphas.append(r["alpha"].cpu().numpy())
    t_render = time.time() - t0
    audio_path = None
    if clip.audio is not None:
        from pica_mi.capture.audio import write_wav

        audio_path = write_wav(out / "audio.wav", *clip.audio)
    written = []
    if "mp4" in formats:
        written.append(write_video(out / "reenact.mp4", (to_uint8(x) for x in rgbs), clip.fps,
                                   audio=audio_path))
    if "gif" in formats:
        written.append(write_animation(out / "reenact.gif", rgbs, fps=clip.fps))
    stills = [f for f in formats if f in ("png", "exr")]
    if stills:
        written += write_views(out / "frames", [f"{k:06d}" for k in range(F)], rgbs, stills)
    record = {"format": "pica-mi reenact", "version": 1,
              "run": str(getattr(method, "run_dir", "")), "input": clip.source,
              "driver": clip.driver, "frames": F, "fps": clip.fps, "pose": pose,
              "truth": truth, "camera": d.camera_id, "size": [camera.width, camera.height],
              "sound": audio_path is not None,
              "files": [str(Path(p).relative_to(out)) for p in written],
              "render_seconds": round(t_render, 2)}
    if truth_frames is not None:
        record["scores"] = _scores(method, truth_frames, rgbs, alphas, size)
    if track:
        record["lip_sync"] = _lip_sync(method, clip, truth_frames, out, progress)
    record["seconds"] = round(time.time() - t0, 2)
    atomic_write_text(out / "reenact.json", json.dumps(record, indent=1))
    return record


def _scores(method, truth_frames, rgbs, alphas, size) -> dict:
    from pica_mi.hfagp.report import alpha_iou
    from pica_mi.metrics.image_metrics import image_metrics
    from pica_mi.metrics.stats import clustered_mean

    if size:
        return {"skipped": "--size: the renders are not at the video's resolution"}
    d = method.data
    records = []
    for k, fr in enumerate(truth_frames):
        mask = d.mask(fr)
        m = image_metrics(np.clip(rgbs[k], 0, 1), d.image(fr).numpy(),
                          None if mask is None else mask > 0.5)
        if mask is not None:
            m["alpha_iou"] = alpha_iou(alphas[k], mask)
        records.append({"frame": fr.frame, "block": k // BLOCK, **m})
    summary = {}
    for name in ("psnr", "ssim", "alpha_iou"):
        vals = [r[name] for r in records if name in r]
        if len(vals) != len(records):
            continue
        blocks = [r["block"] for r in records]
        summary[name] = clustered_mean(vals, blocks) if len(set(blocks)) > 1 else \
            {"mean": float(np.mean(vals)), "ci95": None, "n": len(vals)}
        summary[name].pop("cluster_means", None)
    return {"block": BLOCK, "summary": summary, "records": records}


def _lip_sync(method, clip: DriverClip, truth_frames, out: Path, progress: bool) -> dict:
    from pica_mi.metrics.stats import lagged_correlation
    from pica_mi.track.tracker import track_video

    tracked_dir = out / "tracked"
    s = track_video(out / "reenact.mp4", tracked_dir, segment="reenact", overwrite=True,
                    progress=progress)
    manifest = json.loads((tracked_dir / "manifest.json").read_text())
    per_frame = (manifest.get("frames") or {}).get("reenact", {})
    F = len(clip.inputs)
    measured = np.full(F, np.nan)
    for fid, rec in per_frame.items():
        k = int(fid)
        if k < F:
            measured[k] = float((rec.get("expression") or {}).get("jawOpen", 0.0))
    if truth_frames is not None:
        d = method.data
        truth = np.array([d.weight(fr, "jawOpen") for fr in truth_frames]) \
            if d.has_coefficients else None
        truth_from = f"truth clip {truth_frames[0].segment}"
    else:
        truth, truth_from = clip.jaw_open, "the input's coefficients"
    result = {"tracked_frames": int(np.isfinite(measured).sum()), "frames": F,
              "track_seconds": s.get("seconds"),
              "jaw_open_tracked": [None if not np.isfinite(v) else float(v) for v in measured]}
    if truth is None:
        result["correlation"] = None
        result["note"] = "no true jawOpen to correlate with (give --truth or a capture input)"
        return result
    result["truth_from"] = truth_from
    result["jaw_open_true"] = [float(v) for v in truth]
    result["correlation"] = lagged_correlation(truth, measured, MAX_LAG)
    return result
