"""The ``talking-head`` synthetic capture: a head speaking sentences to one camera.

What is rendered (deterministic by ``cfg.seed``):

* **Clips** (segments): ``SEN_train`` (sentences spoken until about ``train_seconds``) and
  ``SEN_test_01`` ... (``test_clips`` clips of other sentences, each about
  ``test_seconds``; the last one, when there are two or more, by ``test_voice`` at
  ``test_rate``). Test sentences come from the end of the sentence list and are never in
  the training clip; training takes the others in order (repeating them if the list is
  short). Speech is espeak-ng's (:mod:`pica_mi.synth.speech`); the face moves by
  :mod:`pica_mi.synth.visemes` (coarticulated visemes, blinks, head motion).
* **Frames** at ``fps`` (25): frame ``i`` of a clip shows time ``i / fps`` s of its audio;
  frame ids run on through the clips (``000000`` ...). The one camera, ``000000``, is
  fixed; the head moves (per-frame head poses, as a face tracker reports them).
* **Off-view ground truth**: every ``offview_every``-th frame of each test clip (its
  frames 0, k, 2k, ...) is also rendered from the cameras ``offview_yaw+20``,
  ``offview_yaw-20``, ``offview_yaw+30``, ``offview_yaw-30`` and ``offview_pitch+15``: the
  main camera turned about the vertical axis through its aim point (``+``: towards the
  subject's left, +X) or raised above it, same distance and field of view. They are in
  ``KRT`` with the main camera; ``manifest.json``'s ``camera_frames`` lists the frames each
  of them sees (:meth:`pica_mi.capture.Capture.expects_view`).

Layout additions to the Multiface layout (:mod:`pica_mi.capture.multiface`):
``audio/<segment>.wav`` (16 kHz 16-bit mono, exactly ``num_frames / fps`` s long),
``preview/<segment>.mp4`` (the main camera with the clip's audio, AAC), and in
``manifest.json``: ``fps``; ``clips`` {segment: split, voice, rate, sentences [{text,
start, end}], phonemes [{phoneme, viseme, start}], words, blinks, turns, first_frame,
num_frames, audio, sample_rate, preview}; ``frames`` {segment: {frame: time, expression
(the ICT blendshape weights: the 3DMM coefficients), head_pose, cameras}};
``camera_frames``; ``offview``; ``audio_features`` (:mod:`pica_mi.capture.audio`).

Resume: the configuration is written to ``manifest.json`` first; a frame is finished when
its head pose (``tracked_mesh/<segment>/<frame>_transform.txt``, written last) exists. A
resumed run renders the unfinished frames only; its files are the same as an
uninterrupted run's.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from pica_mi.synth.presets import SynthConfig

__all__ = ["OFFVIEWS", "plan_clips", "frame_plan", "offview_cameras", "synthesize_talking_head"]

#: off-view cameras: (name, yaw degrees, pitch degrees)
OFFVIEWS = (("offview_yaw+20", 20.0, 0.0), ("offview_yaw-20", -20.0, 0.0),
            ("offview_yaw+30", 30.0, 0.0), ("offview_yaw-30", -30.0, 0.0),
            ("offview_pitch+15", 0.0, 15.0))
MAIN_CAMERA = "000000"
FORMAT = "pica-mi synthetic capture"


def _check(cfg: SynthConfig) -> None:
    if cfg.width < 8 or cfg.height < 8 or cfg.spp < 1:
        raise ValueError("synth needs at least 8x8 pixels and 1 sample per pixel")
    if not cfg.fps > 0 or not cfg.train_seconds > 0 or not cfg.test_seconds > 0:
        raise ValueError("talking-head: fps, train_seconds and test_seconds must be positive")
    if cfg.test_clips < 0 or cfg.offview_every < 1:
        raise ValueError("talking-head: test_clips must be >= 0 and offview_every >= 1")


def plan_clips(cfg: SynthConfig) -> list[dict]:
    """[{segment, split, voice, rate, clip (:class:`~pica_mi.synth.speech.Clip`)}]: the
    speech of every clip, spoken now (before anything is written)."""
    from pica_mi.synth.speech import BUILTIN_SENTENCES, compose_clip, read_sentences, speak

    sentences = list(read_sentences(cfg.sentences) if cfg.sentences else BUILTIN_SENTENCES)
    where = cfg.sentences or "the built-in script"
    if len(sentences) < cfg.test_clips + 1:
        raise ValueError(f"{where}: {len(sentences)} sentence(s); the talking-head preset "
                         f"needs at least {cfg.test_clips + 1} (one for training and one "
                         "for each test clip)")
    cache: dict = {}

    def utter(text, voice, rate):
        key = (text, voice, rate)
        if key not in cache:
            cache[key] = speak(text, voice, rate)
        return cache[key]

    # both voices first: an unknown voice fails before anything is spoken at length
    utter(sentences[0], cfg.voice, cfg.rate)
    if cfg.test_clips >= 2:
        utter(sentences[0], cfg.test_voice, cfg.test_rate)
    pool = list(sentences)
    tests = []
    for k in range(cfg.test_clips):
        other = cfg.test_clips >= 2 and k == cfg.test_clips - 1
        voice, rate = (cfg.test_voice, cfg.test_rate) if other else (cfg.voice, cfg.rate)
        chosen, total = [], 0.0
        reserve = cfg.test_clips - k  # sentences kept for the later test clips and training
        while len(pool) > reserve and (not chosen or total < cfg.test_seconds):
            u = utter(pool.pop(), voice, rate)
            if chosen and total + u.duration > cfg.test_seconds + 0.5 * u.duration:
                pool.append(u.text)
                break
            chosen.append(u)
            total += u.duration
        tests.append((f"SEN_test_{k + 1:02d}", "test", voice, rate, chosen))
    train, total, i = [], 0.0, 0
    while not train or total < cfg.train_seconds:
        u = utter(pool[i % len(pool)], cfg.voice, cfg.rate)
        if train and total + u.duration > cfg.train_seconds + 0.5 * u.duration:
            break
        train.append(u)
        total += u.duration
        i += 1
    clips = []
    for index, (segment, split, voice, rate, utterances) in enumerate(
            [("SEN_train", "train", cfg.voice, cfg.rate, train)] + tests):
        rng = np.random.default_rng([cfg.seed, 11, index])
        clip = compose_clip(utterances, rng, lead=0.3, tail=0.2, frame_rate=cfg.fps)
        clips.append({"segment": segment, "split": split, "voice": voice, "rate": rate,
                      "clip": clip})
    return clips


def frame_plan(cfg: SynthConfig, clips: list[dict], expression_names) -> list[dict]:
    """Per frame: {segment, frame, index (in its clip), time, expression, head_pose (3, 4),
    cameras}; also fills each clip's ``first_frame``, ``num_frames``, ``blinks``,
    ``turns``."""
    from pica_mi.synth.capture_stage import euler_rotation
    from pica_mi.synth.speech import SAMPLE_RATE
    from pica_mi.synth.visemes import blink_weights, head_motion, mouth_weights

    names = set(expression_names)
    frames, frame_no = [], 0
    offview_names = [name for name, _, _ in OFFVIEWS]
    for index, c in enumerate(clips):
        clip = c["clip"]
        n = int(round(len(clip.samples) * cfg.fps / SAMPLE_RATE))
        times = np.arange(n) / cfg.fps
        rng = np.random.default_rng([cfg.seed, 12, index])
        mouth = mouth_weights(clip.phonemes, clip.duration, times, names)
        blink, blinks = blink_weights(clip.duration, times, rng)
        angles, trans, turns = head_motion(
            clip.duration, times, rng, cfg.head_motion_deg, cfg.head_motion_mm,
            (cfg.turn_deg * 2 / 3, cfg.turn_deg * 4 / 3))
        c.update(first_frame=frame_no, num_frames=n, blinks=blinks, turns=turns)
        for i in range(n):
            weights = {k: float(v[i]) for k, v in mouth.items() if v[i] > 1e-4}
            for side in ("eyeBlink_L", "eyeBlink_R"):
                if side in names and blink[i] > 1e-4:
                    weights[side] = float(blink[i])
            yaw, pitch, roll = np.radians(angles[i])
            pose = np.zeros((3, 4))
            pose[:, :3] = euler_rotation(yaw, pitch, roll)
            pose[:, 3] = trans[i]
            cams = [MAIN_CAMERA]
            if c["split"] == "test" and i % cfg.offview_every == 0:
                cams += offview_names
            frames.append({"segment": c["segment"], "frame": f"{frame_no:06d}", "index": i,
                           "time": round(float(times[i]), 6), "expression": weights,
                           "head_pose": pose, "cameras": cams})
            frame_no += 1
    return frames


def offview_cameras(main, width: int, height: int, fov_y_deg: float = 26.0) -> list:
    """The off-view cameras of :data:`OFFVIEWS` around ``main``'s aim point."""
    from pica_mi.capture.camera import make_camera

    centre = main.center
    axis = main.R[2]  # viewing direction in world
    target = centre + axis * float(np.dot(-centre, axis))
    v = centre - target
    out = []
    for name, yaw, pitch in OFFVIEWS:
        a, p = np.radians(yaw), np.radians(pitch)
        Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        Rx = np.array([[1, 0, 0], [0, np.cos(p), np.sin(p)], [0, -np.sin(p), np.cos(p)]])
        eye = target + Ry @ Rx @ v
        out.append(make_camera(name, eye, target, width, height, fov_y_deg))
    return out


def _status(out: Path, cfg: SynthConfig) -> str:
    """'new', 'partial' (an interrupted run of ``cfg``) or 'complete'; ValueError when the
    folder holds a run of other settings."""
    try:
        written = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return "new"
    config = written.get("config") if isinstance(written, dict) else None
    if not isinstance(config, dict):
        return "new"
    wanted = json.loads(json.dumps(cfg.to_json()))
    changed = sorted(k for k in set(config) | set(wanted) if config.get(k) != wanted.get(k))
    if changed:
        raise ValueError(f"{out}: rendered with other synth settings ({', '.join(changed[:4])} "
                         "differ); resume with the same settings or choose another --out")
    return "complete" if "frames" in written else "partial"


def _write_json(path: Path, data: dict) -> None:
    from pica_mi.io import atomic_write_text

    atomic_write_text(path, json.dumps(data, indent=1))


def synthesize_talking_head(cfg: SynthConfig, out: str | Path, progress: bool = True,
                            resume: bool = False) -> Path:
    """Render the talking-head capture of ``cfg`` into ``out`` (module docstring)."""
    from pica_mi.capture.audio import feature_description, write_wav
    from pica_mi.capture.multiface import MultifaceWriter
    from pica_mi.synth.albedo import make_albedo
    from pica_mi.synth.capture_stage import (CaptureStage, _load_heads, hair_setup,
                                             identity_weights)
    from pica_mi.synth.hair import displace_hair
    from pica_mi.synth.styles import style_params
    from pica_mi.synth.rig import dome_rig
    from pica_mi.synth.speech import SAMPLE_RATE
    from pica_mi.synth.stage import background_image, camera_colours
    from pica_mi.synth.unwrap import TextureUnwrapper
    from pica_mi.synth.visemes import viseme_of

    out = Path(out)
    t0 = time.time()
    _check(cfg)
    status = _status(out, cfg) if resume else "new"
    if status == "complete":
        return out
    # everything that can fail on bad input happens before the first file is written
    clips = plan_clips(cfg)
    head, coarse = _load_heads(cfg)
    plan = frame_plan(cfg, clips, head.expression_names)

    seed = cfg.seed * 1000
    id_w = identity_weights(head, 0, cfg.seed)
    albedo = make_albedo(head, seed=seed, size=cfg.albedo_size, styles=cfg.styles)
    hair = hair_setup(cfg, head, id_w, seed)
    main = dome_rig(1, cfg.width, cfg.height, radius=700.0, cap_deg=1.0, fov_y_deg=26.0,
                    seed=cfg.seed, first_id=0)[0]
    cameras = [main] + offview_cameras(main, cfg.width, cfg.height)
    index_of = {cam.id: k for k, cam in enumerate(cameras)}
    # the off-view cameras are the main camera turned: they share its colour response
    colours = camera_colours(1, cfg.seed) * len(cameras)
    backgrounds = [background_image(cfg.width, cfg.height, cfg.seed * 100 + k)
                   for k in range(len(cameras))]

    writer = MultifaceWriter(out)
    writer.write_cameras(cameras)
    writer.write_manifest({"format": FORMAT, "version": 1, "config": cfg.to_json(),
                           "in_progress": True})
    _write_json(out / "tracked_mesh" / "parts.json",
                {name: [int(i) for i in idx] for name, idx in coarse.parts.items()})
    for cam, bg in zip(cameras, backgrounds):
        writer.write_background(cam.id, bg)
    for c in clips:
        write_wav(out / "audio" / f"{c['segment']}.wav", c["clip"].samples, SAMPLE_RATE)

    def finished(f):
        return (out / "tracked_mesh" / f["segment"] / f"{f['frame']}_transform.txt").is_file()

    todo = [f for f in plan if not finished(f)] if status == "partial" else plan
    total = sum(len(f["cameras"]) for f in plan)
    bar = tqdm(total=total, initial=total - sum(len(f["cameras"]) for f in todo),
               disable=not progress, unit="img", desc=f"synth {out.name}")
    if todo:
        stage = CaptureStage(head, albedo, cameras, cfg.spp, seed)
        unwrapper = TextureUnwrapper(coarse.faces, coarse.uvs, coarse.face_uvs,
                                     cfg.unwrap_size)
    for f in todo:
        segment, frame, pose = f["segment"], f["frame"], f["head_pose"]
        f_index = int(frame)
        dense = head.shape(identity=id_w, expression=f["expression"])
        if hair is not None:
            dense = displace_hair(dense, *hair)
        stage.set_shape(dense @ pose[:, :3].T + pose[:, 3])
        main_image = main_mask = None
        for cid in f["cameras"]:
            c = index_of[cid]
            rgb, alpha = stage.render(c, seed=(f_index * 7919 + c) & 0x7FFFFFFF)
            observed = colours[c].apply(rgb + (1.0 - alpha[..., None]) * backgrounds[c])
            writer.write_image(segment, frame, cid, observed)
            writer.write_mask(segment, frame, cid, alpha)
            if c == 0:
                main_image, main_mask = observed, alpha
            bar.update(1)
        tracked = coarse.shape(identity=id_w, expression=f["expression"]).astype(np.float32)
        writer.write_tracked_mesh(segment, frame, tracked, coarse.faces, coarse.uvs,
                                  coarse.face_uvs)
        texture, _ = unwrapper([main_image], [main], tracked @ pose[:, :3].T + pose[:, 3],
                               masks=[main_mask])
        writer.write_texture(segment, frame, texture)
        writer.write_head_pose(segment, frame, pose)  # last: the frame is finished
    bar.close()
    for c in clips:
        c["preview"] = _write_preview(out, c["segment"], [f["frame"] for f in plan
                                                          if f["segment"] == c["segment"]],
                                      cfg.fps)

    frames_meta: dict = {}
    for f in plan:
        frames_meta.setdefault(f["segment"], {})[f["frame"]] = {
            "time": f["time"], "expression": f["expression"],
            "head_pose": f["head_pose"].tolist(), "cameras": f["cameras"]}
    camera_frames = {name: {} for name, _, _ in OFFVIEWS}
    for f in plan:
        for cid in f["cameras"][1:]:
            camera_frames[cid].setdefault(f["segment"], []).append(f["frame"])

    def viseme_name(p):
        v = viseme_of(p)
        return "+".join(v) if isinstance(v, tuple) else v

    clips_meta = {}
    for c in clips:
        clip = c["clip"]
        clips_meta[c["segment"]] = {
            "split": c["split"], "voice": c["voice"], "rate": c["rate"],
            "audio": f"audio/{c['segment']}.wav", "sample_rate": SAMPLE_RATE,
            "num_samples": int(len(clip.samples)), "duration": round(clip.duration, 6),
            "first_frame": c["first_frame"], "num_frames": c["num_frames"],
            "sentences": clip.sentences,
            "words": [{"word": w, "start": t} for w, t in clip.words],
            "phonemes": [{"phoneme": p, "viseme": viseme_name(p), "start": t}
                         for p, t in clip.phonemes],
            "blinks": [{"start": round(b[0], 4), "close": round(b[1], 4),
                        "hold": round(b[2], 4), "open": round(b[3], 4),
                        "depth": round(b[4], 4)} for b in c["blinks"]],
            "turns": [{"start": round(t[0], 4), "ramp": round(t[1], 4), "hold": round(t[2], 4),
                       "yaw_deg": round(t[3], 3)} for t in c["turns"]],
            "preview": c["preview"]}
    writer.write_manifest({
        "format": FORMAT,
        "version": 1,
        "units": "mm",
        "config": cfg.to_json(),
        "fps": cfg.fps,
        "identity": {"index": 0, "seed": seed,
                     "weights": {n: float(w) for n, w in zip(head.identity_names, id_w) if w}},
        "albedo_seed": seed,
        "styles": style_params(seed).to_json() if cfg.styles else None,
        "hair_volume": hair[2].to_json() if hair is not None else None,
        "clips": clips_meta,
        "frames": frames_meta,
        "camera_frames": camera_frames,
        "offview": {"every": cfg.offview_every, "of": "test clips",
                    "cameras": {name: {"yaw_deg": yaw, "pitch_deg": pitch}
                                for name, yaw, pitch in OFFVIEWS}},
        "audio_features": feature_description(cfg.fps),
        "cameras": {cam.id: colours[k].to_json() for k, cam in enumerate(cameras)},
        "tracked_mesh": {"vertices": int(len(coarse.vertices)), "faces": int(len(coarse.faces))},
        "texture_size": cfg.unwrap_size,
        "seconds": round(time.time() - t0, 1),
    })
    return out


def _write_preview(out: Path, segment: str, frames: list[str], fps: float) -> str | None:
    """``preview/<segment>.mp4``: the main camera's frames with the clip's audio (H.264 +
    AAC); its path relative to ``out``."""
    from PIL import Image

    from pica_mi.render.outputs import write_video

    rel = f"preview/{segment}.mp4"
    images = (np.asarray(Image.open(out / "images" / segment / MAIN_CAMERA / f"{fr}.png")
                         .convert("RGB")) for fr in frames)
    write_video(out / rel, images, fps, audio=out / "audio" / f"{segment}.wav")
    return rel
