"""Camera: validation, projection round trips with and without distortion, derived cameras."""
from __future__ import annotations

import numpy as np
import pytest

from pica_mi.capture import Camera, CaptureError

from .conftest import make_camera, rotation


def points_in_view(cam: Camera, rng, n: int = 200, margin: float = 0.0) -> np.ndarray:
    """(n, 3) world points whose undistorted projections fall inside the image."""
    u = rng.uniform(margin, cam.width - 1 - margin, n)
    v = rng.uniform(margin, cam.height - 1 - margin, n)
    depth = rng.uniform(300.0, 1500.0, n)
    x = (u - cam.cx) / cam.fx * depth
    y = (v - cam.cy) / cam.fy * depth
    pc = np.stack([x, y, depth], axis=1)
    return (pc - cam.t) @ cam.R


@pytest.mark.parametrize("dist", [None, [-0.2, 0.05, 0.001, -0.002, 0.01],
                                  [0.15, -0.1, 0, 0, 0.02]])
def test_project_then_unproject_returns_the_point(rng, dist):
    cam = make_camera("c", rng, width=640, height=480, dist=dist)
    pts = points_in_view(cam, rng)
    uv, depth = cam.project(pts)
    assert np.all(depth > 0)
    origins, dirs = cam.pixel_rays(uv)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(origins, np.broadcast_to(cam.center, origins.shape), atol=1e-9)
    # walk along the ray until z_cam equals the depth
    z_along = dirs @ cam.R[2]
    back = origins + dirs * (depth / z_along)[:, None]
    np.testing.assert_allclose(back, pts, atol=1e-6)
    np.testing.assert_allclose(cam.unproject(uv, depth), pts, atol=1e-6)


def test_distortion_changes_projection_and_undistort_inverts_it(rng):
    cam0 = make_camera("c", rng, width=640, height=480)
    cam = Camera("c", cam0.K, cam0.R, cam0.t, 640, 480, [-0.3, 0.1, 0.002, 0.001, -0.02])
    pts = points_in_view(cam0, rng)
    uv0, _ = cam0.project(pts)
    uv, _ = cam.project(pts)
    assert np.max(np.abs(uv - uv0)) > 1.0  # distortion actually did something
    xy = np.stack([(uv0[:, 0] - cam.cx) / cam.fx, (uv0[:, 1] - cam.cy) / cam.fy], axis=1)
    np.testing.assert_allclose(cam.undistort(cam.distort(xy)), xy, atol=1e-12)


def test_points_behind_the_camera_have_negative_depth_and_nan_uv(rng):
    cam = make_camera("c", rng)
    behind = cam.center - 100.0 * cam.R[2]
    uv, depth = cam.project(behind[None])
    assert depth[0] < 0
    assert np.all(np.isnan(uv))


def test_center_and_pose_matrices(rng):
    cam = make_camera("c", rng)
    np.testing.assert_allclose(cam.R @ cam.center + cam.t, 0.0, atol=1e-9)
    np.testing.assert_allclose(cam.world_to_camera() @ cam.camera_to_world(), np.eye(4),
                               atol=1e-12)
    _, depth = cam.project(np.zeros((1, 3)))
    assert depth[0] > 0  # make_camera looks at (about) the origin


def test_scaled_camera_keeps_pixel_centres(rng):
    cam = make_camera("c", rng, width=64, height=48)
    half = cam.scaled(0.5)
    assert half.size == (32, 24)
    pts = points_in_view(cam, rng)
    uv, _ = cam.project(pts)
    uv_half, _ = half.project(pts)
    # a pixel's area maps to the scaled area: (u + 0.5) * f - 0.5
    np.testing.assert_allclose(uv_half, (uv + 0.5) * 0.5 - 0.5, atol=1e-9)
    assert half.cx == pytest.approx((cam.cx + 0.5) * 0.5 - 0.5)


def test_with_pose_sees_head_local_points_like_the_world_camera(rng):
    cam = make_camera("c", rng, dist=[0.05, 0, 0, 0, 0])
    Rh, th = rotation(rng), rng.normal(scale=20.0, size=3)
    head_pts = rng.normal(scale=40.0, size=(50, 3))
    world_pts = head_pts @ Rh.T + th
    uv_w, d_w = cam.project(world_pts)
    local = cam.with_pose(Rh, th)
    uv_h, d_h = local.project(head_pts)
    np.testing.assert_allclose(uv_h, uv_w, atol=1e-8)
    np.testing.assert_allclose(d_h, d_w, atol=1e-8)
    same = cam.with_pose(np.hstack([Rh, th[:, None]]))
    assert same.allclose(local)
    np.testing.assert_allclose(local.center, Rh.T @ (cam.center - th), atol=1e-9)


def test_look_at_centres_the_target_and_keeps_up_up():
    cam = Camera.look_at("c", [0, 0, 1000], [0, 0, 0], [0, 1, 0], 40.0, 64, 48)
    uv, depth = cam.project(np.array([[0.0, 0.0, 0.0], [0.0, 50.0, 0.0], [50.0, 0.0, 0.0]]))
    np.testing.assert_allclose(uv[0], [31.5, 23.5], atol=1e-9)
    assert depth[0] == pytest.approx(1000.0)
    assert uv[1, 1] < uv[0, 1]  # world up is image up (smaller v)
    assert uv[2, 0] > uv[0, 0]  # seen from +z with y up, +x is to the right
    # the top edge of the image is fov_y / 2 above the axis
    top = np.tan(np.radians(20.0)) * 1000.0
    uv_top, _ = cam.project(np.array([[0.0, top, 0.0]]))
    assert uv_top[0, 1] == pytest.approx(-0.5, abs=1e-9)


@pytest.mark.parametrize("change, text", [
    (dict(R=np.diag([1.0, 1.0, 1.01])), "orthonormal"),
    (dict(R=np.diag([1.0, 1.0, -1.0])), "det -1"),
    (dict(K=np.array([[-10.0, 0, 5], [0, 10, 5], [0, 0, 1]])), "fx and fy"),
    (dict(K=np.array([[10.0, 0, 5], [0, 10, 5], [0, 1, 1]])), "K must be"),
    (dict(t=np.array([0.0, np.nan, 0.0])), "non-finite"),
    (dict(t=np.zeros(4)), "shape"),
    (dict(width=0), "width"),
    (dict(height=2.5), "height"),
    (dict(dist=np.zeros(4)), "dist"),
])
def test_invalid_cameras_raise_naming_the_camera(change, text):
    args = dict(id="cam7", K=np.array([[10.0, 0, 5], [0, 10, 5], [0, 0, 1]]), R=np.eye(3),
                t=np.zeros(3), width=10, height=10)
    args.update(change)
    with pytest.raises(CaptureError, match=text) as info:
        Camera(**args)
    assert "cam7" in str(info.value)
    assert "\n" not in str(info.value)


def test_slightly_off_rotation_is_snapped(rng):
    R = rotation(rng) + 1e-6 * rng.normal(size=(3, 3))
    cam = Camera("c", np.eye(3), R, np.zeros(3), 4, 4)
    np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(cam.R, R, atol=1e-5)


def test_dict_round_trip(rng):
    cam = make_camera("c", rng, dist=[0.1, 0.01, 0.001, 0.002, 0.0])
    again = Camera.from_dict(cam.to_dict())
    assert again.allclose(cam, atol=0.0)
    assert not again.allclose(cam.scaled(2.0))
