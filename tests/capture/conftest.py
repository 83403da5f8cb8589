"""Small synthetic captures for the capture tests (a few tiny images, written to tmp_path)."""
from __future__ import annotations

import numpy as np
import pytest

from pica_mi.capture import Camera, MultifaceWriter


def make_camera(cam_id: str, rng, width: int = 32, height: int = 24, dist=None,
                radius: float = 800.0) -> Camera:
    """A camera on a sphere of ``radius`` mm looking at the origin, with a jittered K."""
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    cam = Camera.look_at(cam_id, d * radius, rng.normal(scale=5.0, size=3), [0.0, 1.0, 0.0],
                         30.0, width, height)
    K = cam.K.copy()
    K[0, 0] *= 1.0 + rng.uniform(-0.02, 0.02)
    K[1, 1] = K[0, 0]
    K[0, 2] += rng.uniform(-2.0, 2.0)
    K[1, 2] += rng.uniform(-2.0, 2.0)
    return Camera(cam_id, K, cam.R, cam.t, width, height,
                  np.zeros(5) if dist is None else np.asarray(dist, dtype=float))


def tetra_mesh(rng, offset: float = 0.0):
    """A tetrahedron: vertices (4, 3) float32, faces (4, 3), uvs (5, 2), face_uvs (4, 3)."""
    v = (np.array([[0, 0, 0], [60, 0, 0], [0, 60, 0], [0, 0, 60]], float)
         + offset + rng.normal(scale=0.1, size=(4, 3))).astype(np.float32)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
    uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0.5]], np.float32)
    fuv = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 4, 3]], np.int32)
    return v, f, uv, fuv


def rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.fixture
def multiface_capture(tmp_path, rng):
    """A Multiface-layout capture: 3 cameras, segments A (3 frames) and B (2 frames), with
    images, masks, backgrounds, meshes, head poses, textures and a manifest. Returns
    (root, cameras, written) where written maps (kind, seg, frame, cam) -> array."""
    root = tmp_path / "mf"
    cams = [make_camera(f"40000{i}", rng, dist=[0.01 * i, 0, 0, 0, 0]) for i in range(3)]
    w = MultifaceWriter(root)
    w.write_cameras(cams)
    written = {}
    for cam in cams:
        bg = rng.uniform(size=(cam.height, cam.width, 3))
        w.write_background(cam.id, bg)
        written[("bg", cam.id)] = bg
    _, faces, uvs, fuv = tetra_mesh(rng)
    for seg, frames in (("A", [0, 1, 2]), ("B", [5, 10])):
        for fr in frames:
            for cam in cams:
                img = rng.uniform(size=(cam.height, cam.width, 3))
                mask = rng.uniform(size=(cam.height, cam.width))
                w.write_image(seg, fr, cam.id, img)
                w.write_mask(seg, fr, cam.id, mask)
                written[("image", seg, f"{fr:06d}", cam.id)] = img
                written[("mask", seg, f"{fr:06d}", cam.id)] = mask
            v, _, _, _ = tetra_mesh(rng, offset=fr)
            pose = np.hstack([rotation(rng), rng.normal(scale=10, size=(3, 1))])
            w.write_tracked_mesh(seg, fr, v, faces, uvs, fuv)
            w.write_head_pose(seg, fr, pose)
            tex = rng.uniform(size=(16, 16, 3))
            w.write_texture(seg, fr, tex)
            written[("mesh", seg, f"{fr:06d}")] = v
            written[("pose", seg, f"{fr:06d}")] = pose
            written[("texture", seg, f"{fr:06d}")] = tex
    written["topology"] = (faces, uvs, fuv)
    w.write_manifest({"format": "test capture", "units": "mm"})
    return root, cams, written
