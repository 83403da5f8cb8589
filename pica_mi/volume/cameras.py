"""Cameras relative to the volume (PVA section 3.2: "all camera extrinsics are relative to
the computed head pose").

The volume frame is head-local, normalised: ``X = (x_head - center) / half_extent`` (see
:class:`pica_mi.pva.config.VolumeConfig`), with head poses ``x_world = R_h x_head + t_h``
and OpenCV cameras ``x_cam = R x_world + t`` (:mod:`pica_mi.capture.camera`). Everything the
renderer needs per camera is computed here in float64 numpy:

- :func:`world_to_volume`: (4, 4), the integrator's ``to_volume``;
- :func:`volume_projection`: (3, 4) ``K' [R | t]`` from volume points to the pixel
  coordinates of a feature map (OpenCV pixel centres, ``K`` rescaled to the map's size);
- :func:`camera_code`: N_cf's camera information, the quaternion ``(x, y, z, w)``, ``w >= 0``,
  of the camera's orientation in the head frame (camera-to-head rotation) and its centre in
  volume coordinates;
- :func:`camera_rays`: unit rays in the volume frame through pixel centres (the PyTorch
  reference's ray generator).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pica_mi.volume.config import VolumeConfig


def pose_matrix(head_pose) -> np.ndarray:
    """(4, 4) head-to-world from a (3, 4) / (4, 4) ``[R_h | t_h]`` or None (identity)."""
    if head_pose is None:
        return np.eye(4)
    m = np.asarray(head_pose, dtype=np.float64)
    if m.shape == (3, 4):
        m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    if m.shape != (4, 4):
        raise ValueError(f"head pose must be 3x4 or 4x4, got {m.shape}")
    return m


def volume_to_head(volume: VolumeConfig) -> np.ndarray:
    m = np.eye(4) * volume.half_extent_mm
    m[3, 3] = 1.0
    m[:3, 3] = volume.center_mm
    return m


def volume_to_world(head_pose, volume: VolumeConfig) -> np.ndarray:
    return pose_matrix(head_pose) @ volume_to_head(volume)


def world_to_volume(head_pose, volume: VolumeConfig) -> np.ndarray:
    return np.linalg.inv(volume_to_world(head_pose, volume))


def volume_projection(camera, head_pose, volume: VolumeConfig,
                      feature_size: tuple[int, int] | None = None) -> np.ndarray:
    """(3, 4) matrix taking homogeneous volume points to homogeneous pixel coordinates of a
    feature map of ``feature_size = (w, h)`` (default: the image size) computed from this
    camera's image. Needs an undistorted camera."""
    if camera.has_distortion:
        raise ValueError(f"camera {camera.id}: undistort the conditioning images first")
    w, h = feature_size or (camera.width, camera.height)
    K = camera.resized(w, h).K
    return K @ camera.world_to_camera()[:3] @ volume_to_world(head_pose, volume)


def camera_code(camera, head_pose, volume: VolumeConfig) -> np.ndarray:
    """(7,) quaternion (x, y, z, w) of the camera-to-head rotation, and the camera centre in
    volume coordinates."""
    pose = pose_matrix(head_pose)
    R_cam_to_head = (camera.R @ pose[:3, :3]).T
    q = Rotation.from_matrix(R_cam_to_head).as_quat()
    if q[3] < 0:
        q = -q
    centre = np.linalg.inv(volume_to_world(head_pose, volume)) @ np.append(camera.center, 1.0)
    return np.concatenate([q, centre[:3]])


def camera_rays(camera, head_pose, volume: VolumeConfig, pixels=None):
    """Rays through pixel centres, in the volume frame. ``pixels`` flat indices ``y W + x``
    (default: all, row-major). Returns origins (N, 3) and unit directions (N, 3), float64."""
    W, H = camera.width, camera.height
    idx = np.arange(W * H) if pixels is None else np.asarray(pixels, dtype=np.int64)
    uv = np.stack([idx % W, idx // W], 1).astype(np.float64)
    o, d = camera.pixel_rays(uv)
    M = world_to_volume(head_pose, volume)
    o_v = o @ M[:3, :3].T + M[:3, 3]
    d_v = d @ M[:3, :3].T
    d_v /= np.linalg.norm(d_v, axis=1, keepdims=True)
    return o_v, d_v
