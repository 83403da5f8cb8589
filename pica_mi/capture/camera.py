"""Calibrated pinhole cameras in the OpenCV convention.

Conventions (fixed for all of :mod:`pica_mi.capture`):

* World units are millimetres (the Multiface convention); the world frame is any right-handed
  frame.
* ``x_cam = R @ x_world + t`` (``R``, ``t`` map world to camera). The camera looks along
  ``+z_cam``; ``+x_cam`` points right in the image and ``+y_cam`` down.
* ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``. Integer pixel coordinates ``(u, v)`` are pixel
  CENTRES (OpenCV): pixel ``(0, 0)`` covers ``[-0.5, 0.5]^2``; the image spans
  ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.
* Lens distortion ``dist = (k1, k2, p1, p2, k3)`` is OpenCV's model, applied to normalised
  coordinates ``(x, y) = (X / Z, Y / Z)`` before ``K``.
* A head pose is a 3x4 ``[R_h | t_h]`` mapping head-local to world:
  ``x_world = R_h @ x_head + t_h``; :meth:`Camera.with_pose` gives the camera that sees
  head-local points directly.

Conversions to other conventions (OpenGL / nerfstudio, Mitsuba) live in
:mod:`pica_mi.capture.conventions` and nowhere else.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from pica_mi.capture.errors import CaptureError

ROTATION_TOL = 1e-4
UNDISTORT_ITERATIONS = 20


def rotation_error(R: np.ndarray) -> float:
    """Max abs entry of ``R @ R.T - I`` for a (3, 3) matrix; ``inf`` where not finite."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return float("inf")
    return float(np.max(np.abs(R @ R.T - np.eye(3))))


def check_rotation(R: np.ndarray, where: str, tol: float = ROTATION_TOL) -> np.ndarray:
    """Return ``R`` (3, 3), snapped to the nearest rotation (polar decomposition) where it is
    off by more than 1e-12; raise CaptureError naming ``where`` if it is not orthonormal within
    ``tol`` or has det -1."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise CaptureError(where, f"rotation must be 3x3, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise CaptureError(where, "rotation has non-finite entries")
    err = rotation_error(R)
    if err > tol:
        raise CaptureError(where, f"rotation is not orthonormal (max |R R^T - I| = {err:.3g})")
    if np.linalg.det(R) < 0:
        raise CaptureError(where, "rotation has det -1 (a reflection, not a rotation)")
    if err <= 1e-12:
        return R.copy()
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def _as_points(points: np.ndarray, name: str, dim: int) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != dim:
        raise ValueError(f"{name} must have shape (N, {dim}), got {p.shape}")
    return p


@dataclass(eq=False)
class Camera:
    """An OpenCV pinhole camera (see the module docstring for the conventions).

    Attributes:
        id: camera name, e.g. ``"400002"``.
        K: (3, 3) intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
        R: (3, 3) world-to-camera rotation (re-orthonormalised on construction).
        t: (3,) world-to-camera translation, mm.
        width, height: image size in pixels.
        dist: (5,) OpenCV distortion ``(k1, k2, p1, p2, k3)``; zeros by default.
    """

    id: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        where = f"camera {self.id!r}"
        if not isinstance(self.id, str) or not self.id:
            raise CaptureError(where, "id must be a non-empty string")
        self.K = self._array(self.K, (3, 3), "K", where)
        self.R = check_rotation(self._array(self.R, (3, 3), "R", where), where)
        self.t = self._array(self.t, (3,), "t", where)
        self.dist = self._array(np.zeros(5) if self.dist is None else self.dist, (5,), "dist",
                                where)
        if not np.allclose(self.K[2], [0.0, 0.0, 1.0], atol=1e-9) or abs(self.K[1, 0]) > 1e-9:
            raise CaptureError(where, f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got "
                                      f"{self.K.tolist()}")
        if self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise CaptureError(where, f"fx and fy must be > 0, got fx={self.K[0, 0]} "
                                      f"fy={self.K[1, 1]}")
        for name in ("width", "height"):
            value = getattr(self, name)
            try:
                ok = not isinstance(value, (bool, np.bool_)) and int(value) == value > 0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise CaptureError(where, f"{name} must be a positive integer, got {value!r}")
            setattr(self, name, int(value))

    @staticmethod
    def _array(value, shape: tuple[int, ...], name: str, where: str) -> np.ndarray:
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise CaptureError(where, f"{name} is not numeric ({exc})") from None
        if arr.shape != shape:
            raise CaptureError(where, f"{name} must have shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise CaptureError(where, f"{name} has non-finite values")
        return arr

    # ---------------------------------------------------------------- intrinsics / pose
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def skew(self) -> float:
        return float(self.K[0, 1])

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return (self.width, self.height)

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates, ``-R^T t``."""
        return -self.R.T @ self.t

    def world_to_camera(self) -> np.ndarray:
        """(4, 4) matrix ``[[R, t], [0, 1]]``."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    def camera_to_world(self) -> np.ndarray:
        """(4, 4) matrix ``[[R^T, -R^T t], [0, 1]]`` (OpenCV camera axes)."""
        m = np.eye(4)
        m[:3, :3] = self.R.T
        m[:3, 3] = self.center
        return m

    def projection_matrix(self) -> np.ndarray:
        """(3, 4) ``K [R | t]`` (ignores distortion)."""
        return self.K @ self.world_to_camera()[:3]

    # ---------------------------------------------------------------- distortion
    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Apply OpenCV distortion to normalised coordinates (N, 2) -> (N, 2)."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def undistort(self, xy_distorted: np.ndarray) -> np.ndarray:
        """Invert :meth:`distort` by Newton's method (at most 20 iterations), (N, 2) -> (N, 2)."""
        if not self.has_distortion:
            return xy_distorted.copy()
        k1, k2, p1, p2, k3 = self.dist
        xd, yd = xy_distorted[:, 0], xy_distorted[:, 1]
        x, y = xd.copy(), yd.copy()
        for _ in range(UNDISTORT_ITERATIONS):
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3)  # d radial / d r2
            fx_ = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fy_ = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            j11 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
            j22 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
            j12 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            det = j11 * j22 - j12 * j12
            ok = np.abs(det) > 1e-12
            safe = np.where(ok, det, 1.0)
            dx = np.where(ok, (j22 * fx_ - j12 * fy_) / safe, fx_)
            dy = np.where(ok, (j11 * fy_ - j12 * fx_) / safe, fy_)
            x = x - dx
            y = y - dy
            if max(np.max(np.abs(dx), initial=0.0), np.max(np.abs(dy), initial=0.0)) < 1e-15:
                break
        return np.stack([x, y], axis=1)

    # ---------------------------------------------------------------- projection
    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points.

        Args:
            points_world: (N, 3) points, mm.
        Returns:
            uv: (N, 2) pixel coordinates (distortion applied); NaN where ``depth <= 0``.
            depth: (N,) ``z_cam`` (positive in front of the camera), mm.
        """
        p = _as_points(points_world, "points_world", 3)
        pc = p @ self.R.T + self.t
        depth = pc[:, 2]
        front = depth > 0
        z = np.where(front, depth, 1.0)
        xy = pc[:, :2] / z[:, None]
        xy = self.distort(xy)
        u = self.fx * xy[:, 0] + self.skew * xy[:, 1] + self.cx
        v = self.fy * xy[:, 1] + self.cy
        uv = np.stack([u, v], axis=1)
        uv[~front] = np.nan
        return uv, depth

    def normalized_coords(self, uv: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates ``(X/Z, Y/Z)`` (N, 2) of pixels ``uv`` (N, 2)."""
        uv = _as_points(uv, "uv", 2)
        yd = (uv[:, 1] - self.cy) / self.fy
        xd = (uv[:, 0] - self.cx - self.skew * yd) / self.fx
        return self.undistort(np.stack([xd, yd], axis=1))

    def pixel_rays(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World-space rays through pixels (distortion inverted).

        Args:
            uv: (N, 2) pixel coordinates (pixel centres are integers).
        Returns:
            origins: (N, 3) camera centre, repeated.
            directions: (N, 3) unit directions, world.
        """
        xy = self.normalized_coords(uv)
        d_cam = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
        d = d_cam @ self.R  # rows: R^T @ d_cam
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        origins = np.broadcast_to(self.center, d.shape).copy()
        return origins, d

    def unproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """World points (N, 3) at z-depth ``depth`` (N,) (``z_cam``, mm) behind pixels ``uv``
        (N, 2); the inverse of :meth:`project`."""
        xy = self.normalized_coords(uv)
        depth = np.asarray(depth, dtype=np.float64).reshape(-1)
        pc = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1) * depth[:, None]
        return (pc - self.t) @ self.R

    # ---------------------------------------------------------------- derived cameras
    def scaled(self, factor: float) -> "Camera":
        """The camera for the image resized by ``factor`` (pixel-centre convention:
        ``cx' = (cx + 0.5) * factor - 0.5``); the size is rounded to whole pixels."""
        f = float(factor)
        if not np.isfinite(f) or f <= 0:
            raise CaptureError(f"camera {self.id!r}", f"scale factor must be > 0, got {factor}")
        K = self.K.copy()
        K[0, 0] *= f
        K[0, 1] *= f
        K[1, 1] *= f
        K[0, 2] = (self.cx + 0.5) * f - 0.5
        K[1, 2] = (self.cy + 0.5) * f - 0.5
        return Camera(self.id, K, self.R.copy(), self.t.copy(),
                      max(1, int(round(self.width * f))), max(1, int(round(self.height * f))),
                      self.dist.copy())

    def resized(self, width: int, height: int) -> "Camera":
        """The camera for the image resampled to ``width`` x ``height`` (each axis scaled on
        its own, pixel-centre convention: ``cx' = (cx + 0.5) * sx - 0.5``)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        K[0, 2] = (self.cx + 0.5) * sx - 0.5
        K[1, 2] = (self.cy + 0.5) * sy - 0.5
        return Camera(self.id, K, self.R.copy(), self.t.copy(), int(width), int(height),
                      self.dist.copy())

    def with_pose(self, R_head: np.ndarray, t_head: np.ndarray | None = None) -> "Camera":
        """This camera expressed in head-local coordinates, for the head pose
        ``x_world = R_head @ x_head + t_head``; then ``x_cam = (R R_h) x_head + (R t_h + t)``.

        ``R_head`` (3, 3) with ``t_head`` (3,), or a (3, 4) / (4, 4) ``[R_h | t_h]`` alone.
        """
        Rh = np.asarray(R_head, dtype=np.float64)
        if t_head is None:
            if Rh.shape not in ((3, 4), (4, 4)):
                raise CaptureError(f"camera {self.id!r}",
                                   f"head pose must be 3x4 or 4x4, got shape {Rh.shape}")
            Rh, th = Rh[:3, :3], Rh[:3, 3]
        else:
            th = np.asarray(t_head, dtype=np.float64).reshape(3)
        Rh = check_rotation(Rh, f"camera {self.id!r}: head pose")
        return Camera(self.id, self.K.copy(), self.R @ Rh, self.R @ th + self.t,
                      self.width, self.height, self.dist.copy())

    def with_id(self, new_id: str) -> "Camera":
        return Camera(new_id, self.K.copy(), self.R.copy(), self.t.copy(), self.width,
                      self.height, self.dist.copy())

    @classmethod
    def look_at(cls, id: str, eye: Iterable[float], target: Iterable[float],
                up: Iterable[float], fov_y_deg: float, width: int, height: int) -> "Camera":
        """A distortion-free camera at ``eye`` looking at ``target``, with world ``up`` pointing
        up in the image, vertical field of view ``fov_y_deg`` and the principal point at the
        image centre (``cx = W / 2 - 0.5``)."""
        eye = np.asarray(eye, dtype=np.float64).reshape(3)
        target = np.asarray(target, dtype=np.float64).reshape(3)
        up = np.asarray(up, dtype=np.float64).reshape(3)
        where = f"camera {id!r}"
        z = target - eye
        if np.linalg.norm(z) == 0:
            raise CaptureError(where, "look_at: eye and target coincide")
        z /= np.linalg.norm(z)
        x = np.cross(z, up)
        if np.linalg.norm(x) < 1e-9 * max(1.0, np.linalg.norm(up)):
            raise CaptureError(where, "look_at: up is parallel to the viewing direction")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        if not 0 < fov_y_deg < 180:
            raise CaptureError(where, f"look_at: fov_y_deg must be in (0, 180), got {fov_y_deg}")
        fy = 0.5 * height / np.tan(np.radians(fov_y_deg) / 2)
        K = np.array([[fy, 0.0, width / 2 - 0.5], [0.0, fy, height / 2 - 0.5], [0.0, 0.0, 1.0]])
        return cls(id, K, R, -R @ eye, width, height)

    # ---------------------------------------------------------------- comparison / io
    def allclose(self, other: "Camera", atol: float = 1e-9) -> bool:
        """Same id and size, and K, R, t, dist equal within ``atol``."""
        return (self.id == other.id and self.size == other.size
                and all(np.allclose(getattr(self, n), getattr(other, n), rtol=0, atol=atol)
                        for n in ("K", "R", "t", "dist")))

    def to_dict(self) -> dict:
        """JSON-friendly dict (lists of floats); inverse of :meth:`from_dict`."""
        return {"id": self.id, "K": self.K.tolist(), "R": self.R.tolist(), "t": self.t.tolist(),
                "width": self.width, "height": self.height, "dist": self.dist.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        return cls(d["id"], d["K"], d["R"], d["t"], d["width"], d["height"],
                   d.get("dist", np.zeros(5)))


def make_camera(cam_id: str, eye, target, width: int, height: int, fov_y_deg: float,
                roll: float = 0.0, principal_offset=(0.0, 0.0), focal_scale: float = 1.0
                ) -> Camera:
    """A camera at ``eye`` aimed at ``target`` (world +Y up in the image), rolled by ``roll``
    radians about its optical axis, with the principal point moved by ``principal_offset``
    pixels and the focal length scaled by ``focal_scale`` (:meth:`Camera.look_at` with
    per-device differences, as the synthetic rigs and the preview orbits build them)."""
    cam = Camera.look_at(cam_id, eye, target, (0.0, 1.0, 0.0), fov_y_deg, width, height)
    K = cam.K.copy()
    K[0, 0] *= focal_scale
    K[1, 1] *= focal_scale
    K[:2, 2] += np.asarray(principal_offset, float)
    c, s = np.cos(roll), np.sin(roll)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ cam.R
    return Camera(id=cam_id, K=K, R=R, t=-R @ np.asarray(eye, float), width=int(width),
                  height=int(height))
