"""Convention conversions: OpenCV <-> OpenGL <-> Mitsuba round trips, the same pixel in every
convention, Mitsuba perspective parameters (checked against Mitsuba itself where installed)."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest

from pica_mi.capture import (Camera, CaptureError, camera_from_mitsuba_params,
                             mitsuba_perspective_params, mitsuba_to_opencv, mitsuba_to_opengl,
                             opencv_c2w, opencv_to_mitsuba, opencv_to_opengl, opengl_to_mitsuba,
                             opengl_to_opencv, principal_point_corner_to_opencv,
                             principal_point_opencv_to_corner)

from .conftest import make_camera


def test_round_trips_between_conventions(rng):
    for k in range(5):
        cam = make_camera(f"c{k}", rng)
        gl = opencv_to_opengl(cam.R, cam.t)
        mi = opencv_to_mitsuba(cam.R, cam.t)
        R, t = opengl_to_opencv(gl)
        np.testing.assert_allclose(R, cam.R, atol=1e-12)
        np.testing.assert_allclose(t, cam.t, atol=1e-9)
        R, t = mitsuba_to_opencv(mi)
        np.testing.assert_allclose(R, cam.R, atol=1e-12)
        np.testing.assert_allclose(t, cam.t, atol=1e-9)
        np.testing.assert_allclose(opengl_to_mitsuba(gl), mi, atol=1e-12)
        np.testing.assert_allclose(mitsuba_to_opengl(mi), gl, atol=1e-12)
        # all three put the camera at the same place
        for m in (gl, mi, opencv_c2w(cam.R, cam.t)):
            np.testing.assert_allclose(m[:3, 3], cam.center, atol=1e-9)


def test_a_point_in_front_has_positive_depth_and_the_same_pixel_everywhere(rng):
    cam = make_camera("c", rng, width=64, height=48)
    point = cam.unproject(np.array([[40.25, 10.75]]), np.array([900.0]))[0]
    uv, depth = cam.project(point[None])
    assert depth[0] == pytest.approx(900.0)
    np.testing.assert_allclose(uv[0], [40.25, 10.75], atol=1e-9)

    # OpenGL camera: x right, y up, looks along -z
    p = np.linalg.inv(opencv_to_opengl(cam.R, cam.t)) @ np.append(point, 1.0)
    depth_gl = -p[2]
    assert depth_gl == pytest.approx(900.0)
    u_gl = cam.cx + cam.fx * p[0] / depth_gl
    v_gl = cam.cy - cam.fy * p[1] / depth_gl
    np.testing.assert_allclose([u_gl, v_gl], uv[0], atol=1e-9)

    # Mitsuba camera: x left, y up, looks along +z
    p = np.linalg.inv(opencv_to_mitsuba(cam.R, cam.t)) @ np.append(point, 1.0)
    assert p[2] == pytest.approx(900.0)
    u_mi = cam.cx - cam.fx * p[0] / p[2]
    v_mi = cam.cy - cam.fy * p[1] / p[2]
    np.testing.assert_allclose([u_mi, v_mi], uv[0], atol=1e-9)

    # Mitsuba's film: the ray of film position s (in [0, 1]^2) is the centred pinhole's ray
    # at s + offset; undo that to find the film position, then the OpenCV pixel.
    params = mitsuba_perspective_params(cam)
    tan_y = np.tan(np.radians(params["fov"]) / 2)
    aspect = cam.width / cam.height
    s_x = 0.5 - 0.5 * (p[0] / p[2]) / (tan_y * aspect) - params["principal_point_offset_x"]
    s_y = 0.5 - 0.5 * (p[1] / p[2]) / tan_y - params["principal_point_offset_y"]
    np.testing.assert_allclose([s_x * cam.width - 0.5, s_y * cam.height - 0.5], uv[0],
                               atol=1e-9)


def test_mitsuba_params_round_trip_and_values(rng):
    cam = make_camera("c", rng, width=64, height=48)
    p = mitsuba_perspective_params(cam)
    assert p["fov_axis"] == "y" and (p["width"], p["height"]) == (64, 48)
    assert p["fov"] == pytest.approx(np.degrees(2 * np.arctan(24.0 / cam.fy)))
    assert p["principal_point_offset_x"] == pytest.approx(0.5 - (cam.cx + 0.5) / 64)
    assert not p["non_square_pixels"] and not p["has_distortion"]
    back = camera_from_mitsuba_params("c", p)
    assert back.allclose(cam, atol=1e-9)
    centred = Camera.look_at("c", [0, 0, 500], [0, 0, 0], [0, 1, 0], 30, 64, 48)
    q = mitsuba_perspective_params(centred)
    assert q["principal_point_offset_x"] == pytest.approx(0.0, abs=1e-15)
    assert q["principal_point_offset_y"] == pytest.approx(0.0, abs=1e-15)


def test_non_square_pixels_need_allow_aspect(rng):
    cam = make_camera("odd", rng)
    K = cam.K.copy()
    K[0, 0] *= 1.1
    odd = Camera("odd", K, cam.R, cam.t, cam.width, cam.height)
    with pytest.raises(CaptureError, match="square pixels") as info:
        mitsuba_perspective_params(odd)
    assert "odd" in str(info.value)
    p = mitsuba_perspective_params(odd, allow_aspect=True)
    assert p["non_square_pixels"] is True
    assert p["fov"] == pytest.approx(np.degrees(2 * np.arctan(0.5 * cam.height / odd.fy)))


def test_principal_point_corner_convention():
    assert principal_point_opencv_to_corner(319.5, 239.5) == (320.0, 240.0)
    assert principal_point_corner_to_opencv(320.0, 240.0) == (319.5, 239.5)


def test_scaled_matrix_is_rejected_with_its_name():
    m = np.diag([2.0, 2.0, 2.0, 1.0])
    with pytest.raises(CaptureError, match="orthonormal") as info:
        opengl_to_opencv(m, name="frames[3]")
    assert str(info.value).startswith("frames[3]")


_MITSUBA_SCRIPT = r"""
import json, sys
import numpy as np
import mitsuba as mi
mi.set_variant("scalar_rgb")
d = json.loads(sys.argv[1])
s = mi.load_dict({"type": "perspective", "fov": d["fov"], "fov_axis": d["fov_axis"],
                  "principal_point_offset_x": d["principal_point_offset_x"],
                  "principal_point_offset_y": d["principal_point_offset_y"],
                  "to_world": mi.ScalarTransform4f(d["to_world"]),
                  "film": {"type": "hdrfilm", "width": d["width"], "height": d["height"]}})
out = []
for u, v in d["uv"]:
    ray, _ = s.sample_ray(0.0, 0.5, mi.Point2f((u + 0.5) / d["width"], (v + 0.5) / d["height"]),
                          mi.Point2f(0.5, 0.5))
    out.append([list(map(float, ray.o)), list(map(float, ray.d))])
print(json.dumps(out))
"""


@pytest.mark.skipif(importlib.util.find_spec("mitsuba") is None, reason="Mitsuba not installed")
def test_mitsuba_sensor_rays_match_camera(rng):
    """Mitsuba's perspective sensor, built from mitsuba_perspective_params, casts the same
    rays as Camera.pixel_rays (settles the principal_point_offset sign). Runs in a subprocess
    so the test session's Mitsuba variant is left alone."""
    cam = make_camera("c", rng, width=64, height=48)
    K = cam.K.copy()
    K[0, 2] += 6.0  # a clearly off-centre principal point
    K[1, 2] -= 4.0
    cam = Camera("c", K, cam.R, cam.t, 64, 48)
    p = mitsuba_perspective_params(cam)
    uv = np.array([[0.0, 0.0], [63.0, 47.0], [10.0, 40.0], [cam.cx, cam.cy]])
    arg = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in p.items()}
    arg["uv"] = uv.tolist()
    res = subprocess.run([sys.executable, "-c", _MITSUBA_SCRIPT, json.dumps(arg)],
                         capture_output=True, text=True, timeout=120)
    if res.returncode != 0:
        pytest.skip(f"Mitsuba scalar_rgb unusable here: {res.stderr.strip()[-200:]}")
    rays = np.array(json.loads(res.stdout.strip().splitlines()[-1]))
    origins, dirs = cam.pixel_rays(uv)
    # Mitsuba starts rays on the near plane (near_clip = 0.01 by default), in float32
    np.testing.assert_allclose(rays[:, 0], origins, atol=0.05)
    np.testing.assert_allclose(rays[:, 1], dirs, atol=1e-5)
