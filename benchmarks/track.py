"""Accuracy and speed of ``pica-mi track`` on two videos with known answers.

1. **Synthetic** (``--capture DIR``: a talking-head synthetic capture, e.g. ``pica-mi synth
   --preset talking-head``): its ``preview/<clip>.mp4`` files are tracked as if they were real
   videos (frames only; the manifest is not read by the tracker) and compared with the
   manifest: the share of frames with a face, the head-rotation error per frame (the angle of
   ``R_tracked^T R_true``, both camera-from-head, in degrees: median and 90th percentile), the
   Pearson correlation of the fitted ``jawOpen`` with the true one, and frames per second
   of the whole command (decoding, landmarks, masks, fit, files).
2. **Photo** (scikit-image's ``astronaut``, a photograph that ships with the package): the
   photo warped by known similarity transforms (rotation about the image centre of -12 ...
   +12 degrees, scale 0.85 ... 1.15, small shifts; one transform per frame) into a short
   video. The tracked head's in-image rotation (the roll of ``R_k R_0^T`` about the optical
   axis) and scale (``z_0 / z_k``) relative to frame 0 are compared with the transforms'.
   Every frame jumps, so this one is tracked with ``follow=False`` (``--no-follow``).

Usage: python benchmarks/track.py [--capture DIR] [--work DIR] [--json F]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def rotation_angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def camera_rotations(capture: Path, segment: str, frames: list[str]) -> dict[str, np.ndarray]:
    """Camera-from-head rotations of a capture's frames (camera ``000000``)."""
    from pica_mi.capture.multiface import read_head_pose, read_krt

    cams = read_krt(capture / "KRT")
    R_wc = cams["000000"].R
    out = {}
    for f in frames:
        p = capture / "tracked_mesh" / segment / f"{f}_transform.txt"
        if p.is_file():
            out[f] = R_wc @ read_head_pose(p)[:, :3]
    return out


def compare_synthetic(capture: Path, tracked: Path, clip: str) -> dict:
    truth = json.loads((capture / "manifest.json").read_text())
    ours = json.loads((tracked / "manifest.json").read_text())
    first = truth["clips"][clip]["first_frame"]
    n = truth["clips"][clip]["num_frames"]
    seg = next(iter(ours["frames"]))
    ids = [f"{i:06d}" for i in range(n)]
    R_ours = camera_rotations(tracked, seg, ids)
    true_ids = [f"{first + i:06d}" for i in range(n)]
    R_true = camera_rotations(capture, clip, true_ids)
    err, jaw_t, jaw_o = [], [], []
    for i, f in enumerate(ids):
        if f not in R_ours:
            continue
        err.append(rotation_angle_deg(R_ours[f].T @ R_true[true_ids[i]]))
        jaw_t.append(truth["frames"][clip][true_ids[i]]["expression"].get("jawOpen", 0.0))
        jaw_o.append(ours["frames"][seg][f]["expression"].get("jawOpen", 0.0))
    err = np.array(err)
    r = float(np.corrcoef(jaw_t, jaw_o)[0, 1]) if np.std(jaw_o) > 0 else 0.0
    return {"frames": n, "face_rate": len(err) / n, "rotation_error_median_deg":
            float(np.median(err)), "rotation_error_p90_deg": float(np.percentile(err, 90)),
            "jaw_open_r": r, "fps": ours["tracker"]["frames_per_second"],
            "focal_px": ours["camera"]["focal_px"]}


def make_warped_video(path: Path, n: int = 25, size: int = 384, seed: int = 0) -> list[dict]:
    """The astronaut photo warped by ``n`` similarity transforms into an MP4; the
    transforms (angle_deg counter-clockwise in the image, scale, shift px)."""
    import imageio_ffmpeg
    import skimage.data
    from skimage.transform import SimilarityTransform, warp

    img = skimage.data.astronaut()[:, 56:456]          # the face nearer the centre
    from PIL import Image

    img = np.asarray(Image.fromarray(img).resize((size, size), Image.LANCZOS))
    rng = np.random.default_rng(seed)
    c = np.array([size / 2 - 0.5, size / 2 - 0.5])
    out = []
    gen = imageio_ffmpeg.write_frames(str(path), (size, size), fps=25, codec="libx264",
                                      quality=9, macro_block_size=1,
                                      ffmpeg_log_level="error")
    gen.send(None)
    for k in range(n):
        a = 0.0 if k == 0 else float(rng.uniform(-12, 12))
        s = 1.0 if k == 0 else float(rng.uniform(0.85, 1.15))
        d = np.zeros(2) if k == 0 else rng.uniform(-10, 10, 2)
        th = np.radians(-a)  # image y points down: a counter-clockwise turn on screen
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        M = np.eye(3)
        M[:2, :2] = s * R
        M[:2, 2] = c + d - s * R @ c
        warped = warp(img, SimilarityTransform(matrix=M).inverse, order=3, mode="edge",
                      preserve_range=True)
        gen.send(np.ascontiguousarray(np.clip(warped, 0, 255).astype(np.uint8)))
        out.append({"angle_deg": a, "scale": s, "shift": d.tolist()})
    gen.close()
    return out


def compare_warps(tracked: Path, transforms: list[dict]) -> dict:
    from pica_mi.capture.multiface import read_head_pose, read_krt

    cam = next(iter(read_krt(tracked / "KRT").values()))
    seg = next(iter(json.loads((tracked / "manifest.json").read_text())["frames"]))
    poses = {}
    for k in range(len(transforms)):
        p = tracked / "tracked_mesh" / seg / f"{k:06d}_transform.txt"
        if p.is_file():
            m = read_head_pose(p)
            poses[k] = (cam.R @ m[:, :3], cam.R @ m[:, 3] + cam.t)
    R0, t0 = poses[0]
    rot_err, scale_err = [], []
    for k, (R, t) in poses.items():
        if k == 0:
            continue
        D = R @ R0.T
        roll = np.degrees(np.arctan2(D[1, 0], D[0, 0]))   # about the optical axis (+z)
        # the warp turns the picture counter-clockwise on screen by angle_deg = a turn of
        # -angle_deg about +z of the OpenCV camera (y down)
        rot_err.append(abs(roll - (-transforms[k]["angle_deg"])))
        scale_err.append(abs(t0[2] / t[2] / transforms[k]["scale"] - 1))
    return {"frames": len(transforms), "tracked": len(poses),
            "rotation_error_max_deg": float(max(rot_err)),
            "rotation_error_median_deg": float(np.median(rot_err)),
            "scale_error_max": float(max(scale_err)),
            "scale_error_median": float(np.median(scale_err))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--capture", default=None, help="a talking-head synthetic capture")
    ap.add_argument("--work", default=None)
    ap.add_argument("--smooth", type=float, default=1.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from pica_mi.track.tracker import track_video

    work = Path(args.work or tempfile.mkdtemp(prefix="track-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    result: dict = {"name": "track"}
    if args.capture:
        cap = Path(args.capture)
        for clip in json.loads((cap / "manifest.json").read_text())["clips"]:
            out = work / f"synthetic_{clip}"
            track_video(cap / "preview" / f"{clip}.mp4", out, overwrite=True,
                        smooth=args.smooth, progress=False)
            result[f"synthetic_{clip}"] = compare_synthetic(cap, out, clip)
            print(clip, json.dumps(result[f"synthetic_{clip}"]))
    video = work / "astronaut_warped.mp4"
    transforms = make_warped_video(video)
    out = work / "astronaut"
    t0 = time.time()
    track_video(video, out, overwrite=True, smooth=0.0, follow=False, progress=False)
    result["photo_warps"] = compare_warps(out, transforms)
    result["photo_warps"]["seconds"] = time.time() - t0
    print("astronaut", json.dumps(result["photo_warps"]))
    if args.json:
        from _result import write_result

        fps = [v["fps"] for k, v in result.items() if k.startswith("synthetic_")]
        write_result(args.json, "track", "pica-mi track, frames/s (slowest synthetic clip)",
                     min(fps) if fps else float("nan"), unit="frames/s",
                     target=">= 5 frames/s; median rotation error <= 2 deg; jawOpen r >= 0.8; "
                            "photo warps: rotation <= 1 deg, scale <= 2 %",
                     **{k: v for k, v in result.items() if k != "name"})


if __name__ == "__main__":
    main()
