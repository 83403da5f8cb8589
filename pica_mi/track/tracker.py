"""``pica-mi track VIDEO --out DIR``: a video of one face -> a capture in the layout of the
talking-head synthetic preset, so that ``fit`` reads a tracked real video and a synthetic one
alike.

Steps: the video is probed (:func:`pica_mi.track.video.probe`: bad files fail here, before
anything is written); every frame goes through MediaPipe's face mesh (tracking mode) and, for
the masks, its selfie segmentation (``--mask selfie``, the default) or the convex hull of the
468 landmarks (``--mask hull``); frames without a face are listed in ``manifest.json``
(``skipped``) and have no files. The ICT head is fitted (:mod:`pica_mi.track.fit`): focal
length (``--focal`` px, else estimated on key frames), identity on key frames, then head pose
and expression per frame, warm-started from the frame before, smoothed along time
(``--smooth`` frames).

Written (into a temporary folder beside ``--out``, renamed to it at the end, so a failure
leaves nothing half-written): ``KRT`` (one camera ``000000`` at ``(0, 0, D)`` looking down
-Z with +Y up, ``D`` the median head distance: head poses are near the identity, as in the
synthetic preset), ``images/<segment>/000000/<frame>.png`` (the video's frames as they are),
``masks/...``, ``tracked_mesh/<segment>/<frame>.obj`` (the fitted coarse ICT tracking mesh,
head-local mm) and ``<frame>_transform.txt`` (head pose, head -> world), ``tracked_mesh/
parts.json``, ``audio/<segment>.wav`` (16 kHz mono, exactly ``num_frames / fps`` s) when the
video has sound, and ``manifest.json``: ``fps``, ``clips`` (one clip per video), per frame
``frames.<segment>.<frame>`` (``time``, ``expression`` = the fitted ICT blendshape weights,
``head_pose``, ``cameras``, ``landmark_rms_px``), ``identity``, ``camera``, ``skipped``,
``source`` and ``tracker`` (settings, timings). Frame ``i`` is video frame ``i`` (the id
``%06d``), shown at ``i / fps`` s.
"""
from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import time
from pathlib import Path

import numpy as np

from pica_mi.track.fit import R_FRONT, FitConfig

__all__ = ["track_video", "CAMERA", "FORMAT", "segment_name"]

CAMERA = "000000"
FORMAT = "pica-mi tracked video"
SAMPLE_RATE = 16000


def segment_name(video: Path) -> str:
    """The clip's segment name: the video's file name without extension, characters other
    than letters, digits, ``_``, ``-`` and ``.`` replaced by ``_``."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", video.stem).strip(".") or "video"
    return name


def _hull_mask(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    from PIL import Image, ImageDraw
    from scipy.spatial import ConvexHull

    hull = uv[ConvexHull(uv).vertices]
    img = Image.new("L", (width, height), 0)
    ImageDraw.Draw(img).polygon([(float(x) + 0.5, float(y) + 0.5) for x, y in hull], fill=255)
    return np.asarray(img, np.float32) / 255.0


def track_video(video: str | Path, out: str | Path, *, focal: float | None = None,
                smooth: float = 1.0, segment: str | None = None, mask: str = "selfie",
                head: str = "ict", coarse_vertices: int = 2000, max_frames: int | None = None,
                follow: bool = True, overwrite: bool = False, progress: bool = True,
                config: FitConfig | None = None) -> dict:
    """Track ``video`` into ``out`` (module docstring); returns a summary dict."""
    from tqdm.auto import tqdm

    from pica_mi.capture.audio import feature_description, write_wav
    from pica_mi.capture.camera import Camera
    from pica_mi.capture.images import srgb_to_linear
    from pica_mi.capture.multiface import MultifaceWriter
    from pica_mi.head import coarse_mesh, load_head
    from pica_mi.io import atomic_write_text
    from pica_mi.track.fit import Fitter, estimate_focal, smooth_track
    from pica_mi.track.ict_map import landmark_basis, load_map
    from pica_mi.track.mediapipe_mesh import FaceMesh, SelfieSegmenter, mediapipe_missing
    from pica_mi.track.video import frames as video_frames
    from pica_mi.track.video import probe, read_audio

    t_start = time.time()
    video, out = Path(video), Path(out)
    if mask not in ("selfie", "hull"):
        raise ValueError(f"--mask must be 'selfie' or 'hull', got {mask!r}")
    info = probe(video)
    why = mediapipe_missing()
    if why:
        raise ValueError(f"{video}: {why}")
    segment = segment or segment_name(video)
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", segment) or segment.startswith("."):
        raise ValueError(f"--segment {segment!r}: use letters, digits, '_', '-' and '.'")
    model = load_head(head)
    lmap = load_map()
    basis = landmark_basis(model, lmap)
    n_total = info.num_frames if max_frames is None else min(info.num_frames, max_frames)

    tmp = out.parent / f".{out.name}.track-{os.getpid()}-{secrets.token_hex(3)}"
    tmp.mkdir(parents=True)
    try:
        writer = MultifaceWriter(tmp)
        fm = FaceMesh(video=follow)
        seg = SelfieSegmenter() if mask == "selfie" else None
        landmarks: dict[int, np.ndarray] = {}
        skipped: list[int] = []
        bar = tqdm(total=n_total, disable=not progress, unit="frame",
                   desc=f"track {video.name}")
        t_detect = time.time()
        n_read = 0
        try:
            for i, rgb in enumerate(video_frames(info)):
                if i >= n_total:
                    break
                n_read += 1
                found_landmarks = fm(rgb)
                if found_landmarks is None:
                    skipped.append(i)
                else:
                    landmarks[i] = found_landmarks
                    fid = f"{i:06d}"
                    m = seg(rgb) if seg is not None else _hull_mask(found_landmarks[:, :2],
                                                                        info.width, info.height)
                    writer.write_image(segment, fid, CAMERA,
                                       srgb_to_linear(rgb.astype(np.float32) / 255.0))
                    writer.write_mask(segment, fid, CAMERA, m)
                bar.update(1)
        finally:
            bar.close()
            fm.close()
            if seg is not None:
                seg.close()
        skipped += list(range(n_read, n_total))
        n_total = n_read
        t_detect = time.time() - t_detect
        if n_total == 0:
            raise ValueError(f"{video}: zero-length video (no frames could be decoded)")
        if not landmarks:
            raise ValueError(f"{video}: no face found in any of its {n_total} frames")

        # ---------------------------------------------------------------- the fit
        t_fit = time.time()
        blas = _one_blas_thread()
        fitter = Fitter(basis, lmap.weights, info.width, info.height, config)
        found = np.array(sorted(landmarks))
        nk = min(fitter.cfg.keyframes, len(found))
        keys = found[np.unique(np.linspace(0, len(found) - 1, nk).round().astype(int))]
        key_obs = [landmarks[k] for k in keys]
        if focal is None:
            f = estimate_focal(fitter, key_obs)
        else:
            f = float(focal)
        fitter.calibrate(key_obs, f)
        fitted = []
        prev, prev_i = None, None
        for i in found:
            fr = fitter.fit_frame(landmarks[i], f, prev=prev if prev_i == i - 1 else None)
            fitted.append(fr)
            prev, prev_i = fr, i
        fitted = smooth_track(fitted, found, smooth)
        if blas is not None:
            blas.unregister()
        t_fit = time.time() - t_fit

        # ---------------------------------------------------------------- the capture
        depth = float(np.median([fr.t[2] for fr in fitted]))
        K = np.array([[f, 0.0, info.width / 2 - 0.5], [0.0, f, info.height / 2 - 0.5],
                      [0.0, 0.0, 1.0]])
        R_wc, t_wc = R_FRONT.copy(), np.array([0.0, 0.0, depth])
        cam = Camera(CAMERA, K, R_wc, t_wc, info.width, info.height)
        writer.write_cameras([cam])
        coarse, _ = coarse_mesh(model, target_vertices=coarse_vertices)
        atomic_write_text(tmp / "tracked_mesh" / "parts.json", json.dumps(
            {name: [int(v) for v in idx] for name, idx in coarse.parts.items()}, indent=1))
        identity = np.zeros(len(model.identity_names))
        identity[:len(fitter.a)] = fitter.a
        frames_meta = {}
        for i, fr in zip(found, fitted):
            fid = f"{i:06d}"
            e_full = fitter.full_expression(fr.e)
            pose = np.zeros((3, 4))
            pose[:, :3] = R_wc.T @ fr.R
            pose[:, 3] = R_wc.T @ (fr.t - t_wc)
            verts = coarse.shape(identity=identity, expression=e_full).astype(np.float32)
            writer.write_tracked_mesh(segment, fid, verts, coarse.faces, coarse.uvs,
                                      coarse.face_uvs)
            writer.write_head_pose(segment, fid, pose)
            frames_meta[fid] = {
                "time": round(i / info.fps, 6),
                "expression": {n: round(float(w), 5) for n, w in
                               zip(model.expression_names, e_full) if w > 1e-4},
                "head_pose": pose.tolist(), "cameras": [CAMERA],
                "landmark_rms_px": round(fr.rms, 3)}
        audio_rel = None
        num_samples = int(round(n_total / info.fps * SAMPLE_RATE))
        if info.has_audio:
            samples = read_audio(info, SAMPLE_RATE, num_samples)
            audio_rel = f"audio/{segment}.wav"
            write_wav(tmp / audio_rel, samples, SAMPLE_RATE)
        seconds = time.time() - t_start
        manifest = {
            "format": FORMAT, "version": 1, "units": "mm", "fps": info.fps,
            "source": {"video": str(video), "width": info.width, "height": info.height,
                       "fps": info.fps, "num_frames": n_total, "codec": info.codec,
                       "audio": info.has_audio},
            "camera": {"id": CAMERA, "focal_px": round(f, 4),
                       "focal": "given" if focal is not None else "estimated",
                       "fov_y_deg": round(float(np.degrees(2 * np.arctan(
                           0.5 * info.height / f))), 4),
                       "distance_mm": round(depth, 3)},
            "identity": {"weights": {n: round(float(w), 5) for n, w in
                                     zip(model.identity_names, identity) if w}},
            "clips": {segment: {
                "split": "train", "first_frame": 0, "num_frames": n_total,
                "duration": round(n_total / info.fps, 6), "audio": audio_rel,
                "sample_rate": SAMPLE_RATE if audio_rel else None,
                "num_samples": num_samples if audio_rel else 0,
                "tracked_frames": len(found), "preview": None}},
            "frames": {segment: frames_meta},
            "skipped": {segment: [f"{i:06d}" for i in skipped]},
            "tracker": {"landmarks": "mediapipe face mesh (468)", "mask": mask, "follow": follow,
                        "smooth_frames": smooth, "head": model.name,
                        "identity_modes": len(fitter.a),
                        "expressions": fitter.expression_names,
                        "keyframes": [f"{k:06d}" for k in keys],
                        "seconds": round(seconds, 2),
                        "seconds_landmarks_and_images": round(t_detect, 2),
                        "seconds_fit": round(t_fit, 2),
                        "frames_per_second": round(n_total / max(seconds, 1e-9), 2)},
            "tracked_mesh": {"vertices": int(len(coarse.vertices)),
                             "faces": int(len(coarse.faces))},
        }
        if audio_rel:
            manifest["audio_features"] = feature_description(info.fps)
        writer.write_manifest(manifest)
        _replace_folder(tmp, out, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"out": out, "frames": n_total, "tracked": len(found), "skipped": len(skipped),
            "focal": f, "seconds": seconds, "audio": bool(audio_rel)}


def _one_blas_thread():
    """The fit's matrices are small (936 x 60): BLAS threads only contend, many times slower
    on busy cores. Limits BLAS to one thread while the fit runs (threadpoolctl, part of the
    ``[track]`` extra; without it BLAS keeps its threads)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return None
    return threadpool_limits(limits=1, user_api="blas")


def _replace_folder(tmp: Path, out: Path, overwrite: bool) -> None:
    if out.exists():
        if out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        elif overwrite and out.is_dir():
            old = out.parent / f".{out.name}.old-{os.getpid()}-{secrets.token_hex(3)}"
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
            return
        else:
            raise ValueError(f"{out}: output folder is not empty (use --overwrite)")
    os.replace(tmp, out)
