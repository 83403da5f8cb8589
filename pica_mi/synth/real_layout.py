"""Turn a synthetic capture into the exact layout of a Multiface download, to try what a real
capture lacks: no masks, no background plates, no ``manifest.json`` and no ``parts.json``;
``.bin`` vertices beside the ``.obj`` meshes (or instead of them, but for the first), a
``frame_list.txt``, the statistics files (``tex_mean.png``, ``tex_var.txt``,
``vert_mean.bin``, ``vert_var.txt``), a camera split JSON in Multiface's form and, with
``distortion``, images warped through OpenCV lens distortion with the coefficients written to
``KRT``. The tests and ``docs/`` use it; ``pica-mi prepare`` then estimates the masks and
plates (:mod:`pica_mi.capture.prepare`).

``python -m pica_mi.synth.real_layout SRC DST [--obj all|first] [--heldout-cameras N]
[--distortion K1 K2 P1 P2 K3]``
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pica_mi.capture import Capture
from pica_mi.capture.camera import Camera
from pica_mi.capture.errors import CaptureError
from pica_mi.capture.images import linear_to_srgb, read_image, write_image
from pica_mi.capture.multiface import MultifaceWriter, format_krt
from pica_mi.io import atomic_write_text

SPLIT_NAME = "camera-split-config.json"


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def distort_image(image: np.ndarray, camera: Camera, dist) -> np.ndarray:
    """``image`` (H, W, C) seen by the pinhole ``camera`` as a lens with OpenCV distortion
    ``dist`` (k1 k2 p1 p2 k3) would record it: each output pixel looks up where its
    undistorted ray falls in ``image`` (bilinear)."""
    import cv2

    lens = Camera(camera.id, camera.K, camera.R, camera.t, camera.width, camera.height,
                  np.asarray(dist, np.float64))
    h, w = image.shape[:2]
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    xy = lens.normalized_coords(np.stack([u.ravel(), v.ravel()], 1))
    su = (camera.fx * xy[:, 0] + camera.skew * xy[:, 1] + camera.cx).reshape(h, w)
    sv = (camera.fy * xy[:, 1] + camera.cy).reshape(h, w)
    out = cv2.remap(np.ascontiguousarray(image, np.float32), su.astype(np.float32),
                    sv.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return out.reshape(image.shape).astype(np.float32)


def _spread_cameras(capture, n: int) -> list[str]:
    """``n`` cameras by farthest-point sampling of their centres, from the first camera."""
    ids = capture.camera_ids
    centres = np.stack([capture.cameras[c].center for c in ids])
    chosen = [0]
    d = np.linalg.norm(centres - centres[0], axis=1)
    while len(chosen) < min(n, len(ids)):
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(centres - centres[k], axis=1))
    return [ids[k] for k in sorted(chosen)]


def to_real_layout(src, dst, *, obj: str = "all", heldout_cameras: int = 4,
                   distortion=None, progress: bool = False) -> Path:
    """Write the Multiface-layout copy of the capture ``src`` to ``dst`` (which must not
    exist or be empty); images are hard-linked where possible (copied with ``distortion``).
    ``obj``: ``all`` keeps every frame's OBJ beside its ``.bin`` (a download's layout),
    ``first`` only the first frame's (the others have ``.bin`` vertices only).
    ``heldout_cameras``: how many cameras the split JSON leaves out of ``train``. A corpus
    (a folder with ``corpus.json``) is converted person by person, its ``corpus.json``
    copied."""
    if obj not in ("all", "first"):
        raise ValueError(f"obj must be 'all' or 'first', got {obj!r}")
    src, dst = Path(src), Path(dst)
    if dst.exists() and any(dst.iterdir()):
        raise ValueError(f"{dst}: exists and is not empty")
    if (src / "corpus.json").is_file():
        from pica_mi.pva.datamanager import read_corpus

        _, names = read_corpus(src)
        tmp = dst.with_name(dst.name + ".partial")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        for n in tqdm(names, disable=not progress, unit="person", desc="real layout"):
            to_real_layout(src / n, tmp / n, obj=obj, heldout_cameras=heldout_cameras,
                           distortion=distortion)
        shutil.copy2(src / "corpus.json", tmp / "corpus.json")
        if dst.exists():
            dst.rmdir()
        tmp.rename(dst)
        return dst
    capture = Capture.open(src)
    dist = None if distortion is None else np.asarray(distortion, np.float64)
    if dist is not None and dist.shape != (5,):
        raise ValueError("distortion needs 5 coefficients: k1 k2 p1 p2 k3")
    topo = capture.mesh_topology()
    if topo is None:
        raise CaptureError(capture.root, "the source capture has no tracked meshes")
    faces, uvs, face_uvs = topo
    tmp = dst.with_name(dst.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    writer = MultifaceWriter(tmp)
    cams = [capture.cameras[c] for c in capture.camera_ids]
    if dist is not None:
        cams = [Camera(c.id, c.K, c.R, c.t, c.width, c.height, dist) for c in cams]
    atomic_write_text(tmp / "KRT", format_krt(cams))  # no manifest: sizes from the images
    frames = list(capture.frames())
    bar = tqdm(total=len(frames), disable=not progress, unit="frame", desc="real layout")
    verts_all, textures = [], []
    for k, (seg, f) in enumerate(frames):
        for cam in capture.camera_ids:
            if not capture.has_image(seg, f, cam):
                continue
            path = capture.image_path(seg, f, cam)
            out = tmp / "images" / seg / cam / path.name
            if dist is None:
                _link_or_copy(path, out)
            else:
                write_image(out, distort_image(capture.image(seg, f, cam),
                                               capture.cameras[cam], dist))
        verts = capture.tracked_mesh(seg, f)
        writer.write_tracked_vertices(seg, f, verts)
        if obj == "all" or k == 0:
            writer.write_tracked_mesh(seg, f, verts, faces, uvs, face_uvs)
        pose = capture.head_pose(seg, f)
        if pose is not None:
            writer.write_head_pose(seg, f, pose)
        if capture.has_texture(seg, f):
            tex_path = capture.texture_path(seg, f)
            _link_or_copy(tex_path, tmp / tex_path.relative_to(capture.root))
            textures.append(linear_to_srgb(capture.texture(seg, f)) * 255.0)
        verts_all.append(verts)
        bar.update(1)
    bar.close()
    writer.write_frame_list(capture.segments)
    vstack = np.stack(verts_all).astype(np.float64)
    vert_mean = vstack.mean(0)
    if textures:
        tstack = np.stack(textures)
        tex_mean = tstack.mean(0)
        writer.write_statistics(tex_mean, float(((tstack - tex_mean) ** 2).mean()), vert_mean,
                                float(((vstack - vert_mean) ** 2).mean()))
    held = _spread_cameras(capture, heldout_cameras)
    writer.write_camera_split(SPLIT_NAME, [c for c in capture.camera_ids if c not in held],
                              capture.camera_ids)
    audio = capture.root / "audio"
    if audio.is_dir():
        for wav in sorted(audio.glob("*.wav")):
            _link_or_copy(wav, tmp / "audio" / wav.name)
    if dst.exists():
        dst.rmdir()
    tmp.rename(dst)
    return dst


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pica_mi.synth.real_layout",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("src", help="a synthetic capture (pica-mi synth)")
    p.add_argument("dst", help="the Multiface-layout copy to write (must not exist)")
    p.add_argument("--obj", choices=["all", "first"], default="all")
    p.add_argument("--heldout-cameras", type=int, default=4)
    p.add_argument("--distortion", type=float, nargs=5, metavar=("K1", "K2", "P1", "P2", "K3"))
    args = p.parse_args(argv)
    try:
        out = to_real_layout(args.src, args.dst, obj=args.obj,
                             heldout_cameras=args.heldout_cameras, distortion=args.distortion,
                             progress=True)
    except (CaptureError, ValueError) as exc:
        print(f"real_layout: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
