"""The one place where camera conventions are converted.

Conventions handled here (all 4x4 matrices are homogeneous, row-major numpy arrays):

* **OpenCV** (the package's own, see :mod:`pica_mi.capture.camera`): world-to-camera
  ``x_cam = R @ x_world + t``; camera axes x right, y down, looks along +z.
* **OpenGL / nerfstudio / instant-ngp** ``transform_matrix``: camera-to-world 4x4 whose camera
  axes are x right, y up, looking along -z. ``c2w_gl = c2w_cv @ diag(1, -1, -1, 1)``.
* **Mitsuba 3** sensor ``to_world``: camera-to-world 4x4 whose camera axes are x LEFT, y up,
  looking along +z (what ``mi.ScalarTransform4f.look_at`` builds).
  ``to_world = c2w_cv @ diag(-1, -1, 1, 1)``.

Principal points:

* OpenCV ``cx, cy`` use the pixel-centre convention (centre of the first pixel is 0).
* nerfstudio / COLMAP / instant-ngp ``cx, cy`` use the pixel-corner convention (the image's
  top-left corner is 0, the centre of the first pixel is 0.5: nerfstudio casts the ray of
  pixel ``i`` through ``(i + 0.5 - cx) / fx``). So ``cx_corner = cx_opencv + 0.5``.
* Mitsuba's ``principal_point_offset_x/y`` are offsets in units of the film width / height,
  ADDED to the film sample position before the centred perspective mapping (see
  :func:`mitsuba_perspective_params`).

Distances are whatever the capture uses (millimetres in this package); nothing here rescales.
"""
from __future__ import annotations

import math

import numpy as np

from pica_mi.capture.camera import Camera, check_rotation
from pica_mi.capture.errors import CaptureError

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiply an OpenCV camera-to-world by this to get the OpenGL one (it is an involution)."""
OPENCV_TO_MITSUBA = np.diag([-1.0, -1.0, 1.0, 1.0])
"""Right-multiply an OpenCV camera-to-world by this to get Mitsuba's ``to_world`` (involution)."""


def _rt(R, t) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    return R, t


def opencv_w2c(R, t) -> np.ndarray:
    """(4, 4) world-to-camera ``[[R, t], [0, 1]]`` from OpenCV ``R`` (3, 3), ``t`` (3,)."""
    R, t = _rt(R, t)
    m = np.eye(4)
    m[:3, :3] = R
    m[:3, 3] = t
    return m


def opencv_c2w(R, t) -> np.ndarray:
    """(4, 4) OpenCV camera-to-world ``[[R^T, -R^T t], [0, 1]]``."""
    R, t = _rt(R, t)
    m = np.eye(4)
    m[:3, :3] = R.T
    m[:3, 3] = -R.T @ t
    return m


def _c2w_to_rt(c2w_cv: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(c2w_cv, dtype=np.float64)
    if m.shape == (3, 4):
        m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    if m.shape != (4, 4):
        raise CaptureError(name, f"camera-to-world matrix must be 4x4 or 3x4, got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise CaptureError(name, "camera-to-world matrix has non-finite entries")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise CaptureError(name, f"camera-to-world matrix last row must be [0, 0, 0, 1], "
                                 f"got {m[3].tolist()}")
    R_c2w = check_rotation(m[:3, :3], name)
    R = R_c2w.T
    return R, -R @ m[:3, 3]


def opencv_to_opengl(R, t) -> np.ndarray:
    """OpenCV world-to-camera ``R`` (3, 3), ``t`` (3,) -> OpenGL camera-to-world (4, 4)."""
    return opencv_c2w(R, t) @ OPENCV_TO_OPENGL


def opengl_to_opencv(c2w_gl, name: str = "OpenGL camera-to-world") -> tuple[np.ndarray,
                                                                           np.ndarray]:
    """OpenGL camera-to-world (4, 4) or (3, 4) -> OpenCV ``(R (3, 3), t (3,))``.

    Raises CaptureError (message starting with ``name``) if the rotation block is not a
    rotation within 1e-4 (e.g. a matrix that carries a scale).
    """
    m = np.asarray(c2w_gl, dtype=np.float64)
    if m.shape == (3, 4):
        m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    if m.shape != (4, 4):
        raise CaptureError(name, f"camera-to-world matrix must be 4x4 or 3x4, got {m.shape}")
    return _c2w_to_rt(m @ OPENCV_TO_OPENGL, name)


def opencv_to_mitsuba(R, t) -> np.ndarray:
    """OpenCV world-to-camera ``R`` (3, 3), ``t`` (3,) -> Mitsuba sensor ``to_world`` (4, 4)."""
    return opencv_c2w(R, t) @ OPENCV_TO_MITSUBA


def mitsuba_to_opencv(to_world, name: str = "Mitsuba to_world") -> tuple[np.ndarray,
                                                                        np.ndarray]:
    """Mitsuba sensor ``to_world`` (4, 4) -> OpenCV ``(R (3, 3), t (3,))``."""
    m = np.asarray(to_world, dtype=np.float64)
    if m.shape != (4, 4):
        raise CaptureError(name, f"to_world must be 4x4, got {m.shape}")
    return _c2w_to_rt(m @ OPENCV_TO_MITSUBA, name)


def opengl_to_mitsuba(c2w_gl) -> np.ndarray:
    """OpenGL camera-to-world (4, 4) -> Mitsuba ``to_world`` (4, 4) (flips camera x and z)."""
    return np.asarray(c2w_gl, dtype=np.float64) @ OPENCV_TO_OPENGL @ OPENCV_TO_MITSUBA


def mitsuba_to_opengl(to_world) -> np.ndarray:
    """Mitsuba ``to_world`` (4, 4) -> OpenGL camera-to-world (4, 4)."""
    return np.asarray(to_world, dtype=np.float64) @ OPENCV_TO_MITSUBA @ OPENCV_TO_OPENGL


def camera_to_opengl(camera: Camera) -> np.ndarray:
    """(4, 4) OpenGL / nerfstudio camera-to-world of ``camera``."""
    return opencv_to_opengl(camera.R, camera.t)


def camera_to_mitsuba(camera: Camera) -> np.ndarray:
    """(4, 4) Mitsuba sensor ``to_world`` of ``camera``."""
    return opencv_to_mitsuba(camera.R, camera.t)


# ------------------------------------------------------------------------ principal points
def principal_point_opencv_to_corner(cx: float, cy: float) -> tuple[float, float]:
    """OpenCV (pixel-centre) principal point -> nerfstudio / COLMAP (pixel-corner) one."""
    return float(cx) + 0.5, float(cy) + 0.5


def principal_point_corner_to_opencv(cx: float, cy: float) -> tuple[float, float]:
    """nerfstudio / COLMAP (pixel-corner) principal point -> OpenCV (pixel-centre) one."""
    return float(cx) - 0.5, float(cy) - 0.5


# ------------------------------------------------------------------------ Mitsuba sensor
def mitsuba_perspective_params(camera: Camera, allow_aspect: bool = False) -> dict:
    """Parameters of a Mitsuba ``perspective`` sensor (and its film) matching ``camera``.

    Returns a dict with ``fov`` (degrees, along y), ``fov_axis`` (``'y'``),
    ``principal_point_offset_x``, ``principal_point_offset_y``, ``width``, ``height``,
    ``to_world`` ((4, 4) numpy), and the informational flags ``non_square_pixels``
    (``fx != fy``), ``has_skew`` and ``has_distortion``. Mitsuba's perspective sensor has
    square pixels, no skew and no distortion: non-square pixels or skew raise CaptureError
    unless ``allow_aspect=True`` (then ``fov`` follows ``fy`` and x is off by ``fx / fy``);
    distortion is only flagged (undistort the images before comparing with renders).

    Principal point: Mitsuba adds ``principal_point_offset`` (in units of film width / height)
    to the film sample position ``p`` in [0, 1]^2 and then maps ``p + offset`` through the
    centred pinhole, so the optical axis lands on film position ``0.5 - offset``. The film
    position of OpenCV's principal point is ``(cx + 0.5) / W``, hence::

        offset_x = 0.5 - (cx + 0.5) / W   =  (W/2 - (cx + 0.5)) / W
        offset_y = 0.5 - (cy + 0.5) / H

    Note the sign: this is MINUS the naive ``(cx + 0.5 - W/2) / W``. It was checked against
    Mitsuba 3.9.1 ``perspective.sample_ray`` (see
    ``tests/capture/test_conventions.py::test_mitsuba_sensor_rays_match_camera``, which runs
    only where Mitsuba is installed); recheck it if the Mitsuba version changes.
    """
    W, H = camera.width, camera.height
    non_square = not math.isclose(camera.fx, camera.fy, rel_tol=1e-9, abs_tol=0.0)
    has_skew = camera.skew != 0.0
    if (non_square or has_skew) and not allow_aspect:
        raise CaptureError(f"camera {camera.id!r}",
                           f"Mitsuba's perspective sensor needs square pixels and no skew "
                           f"(fx={camera.fx}, fy={camera.fy}, skew={camera.skew}); pass "
                           f"allow_aspect=True to approximate with fy")
    fov = math.degrees(2.0 * math.atan(0.5 * H / camera.fy))
    return {
        "fov": fov,
        "fov_axis": "y",
        "principal_point_offset_x": 0.5 - (camera.cx + 0.5) / W,
        "principal_point_offset_y": 0.5 - (camera.cy + 0.5) / H,
        "width": W,
        "height": H,
        "to_world": camera_to_mitsuba(camera),
        "non_square_pixels": non_square,
        "has_skew": has_skew,
        "has_distortion": camera.has_distortion,
    }


def camera_from_mitsuba_params(id: str, params: dict) -> Camera:
    """Inverse of :func:`mitsuba_perspective_params` (a distortion-free, square-pixel camera).

    ``params`` needs ``fov``, ``width``, ``height``, ``to_world``; ``fov_axis`` must be ``'y'``
    (the default here) or ``'x'``; the offsets default to 0.
    """
    W, H = int(params["width"]), int(params["height"])
    axis = params.get("fov_axis", "y")
    half = math.tan(math.radians(float(params["fov"])) / 2)
    if axis == "y":
        f = 0.5 * H / half
    elif axis == "x":
        f = 0.5 * W / half
    else:
        raise CaptureError(f"camera {id!r}", f"fov_axis {axis!r} not supported (use 'x' or 'y')")
    cx = (0.5 - float(params.get("principal_point_offset_x", 0.0))) * W - 0.5
    cy = (0.5 - float(params.get("principal_point_offset_y", 0.0))) * H - 0.5
    R, t = mitsuba_to_opencv(params["to_world"], name=f"camera {id!r}: to_world")
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    return Camera(id, K, R, t, W, H)
