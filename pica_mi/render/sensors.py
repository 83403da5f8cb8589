"""Mitsuba sensors for capture cameras.

A :class:`pica_mi.capture.Camera` (OpenCV convention) becomes Mitsuba's ``perspective`` sensor
when it has square pixels, no skew and no distortion (so that Mitsuba's C++ integrators, such
as the path tracer of the synthetic capture stage, can use it), and pica-mi's ``pica_opencv``
sensor otherwise. Both map the OpenCV pixel (u, v) (centres at integers) to the film position
(u + 0.5, v + 0.5); the conversions live in :mod:`pica_mi.capture.conventions`.
"""
from __future__ import annotations

from pica_mi.capture.conventions import mitsuba_perspective_params, opencv_c2w


def film_dict(width: int, height: int, pixel_format: str = "rgba", rfilter: str = "box",
              sample_border: bool = False) -> dict:
    return {
        "type": "hdrfilm",
        "width": int(width),
        "height": int(height),
        "pixel_format": pixel_format,
        "component_format": "float32",
        "rfilter": {"type": rfilter},
        "sample_border": bool(sample_border),
    }


def sensor_dict(camera, spp: int = 1, pixel_format: str = "rgba", rfilter: str = "box",
                sampler: str = "independent", near_clip: float = 1.0, far_clip: float = 1e5,
                force_opencv: bool = False, sample_border: bool = False) -> dict:
    """A ``mi.load_dict`` description of a sensor that sees exactly what ``camera`` sees.

    ``near_clip``/``far_clip`` (perspective sensor only) are in scene units.
    """
    import mitsuba as mi

    common = {
        "film": film_dict(camera.width, camera.height, pixel_format, rfilter, sample_border),
        "sampler": {"type": sampler, "sample_count": int(spp)},
    }
    exact = not (camera.has_distortion or camera.skew != 0.0
                 or abs(camera.fx - camera.fy) > 1e-9 * abs(camera.fy))
    if exact and not force_opencv:
        p = mitsuba_perspective_params(camera)
        return {
            "type": "perspective",
            "fov": p["fov"],
            "fov_axis": p["fov_axis"],
            "principal_point_offset_x": p["principal_point_offset_x"],
            "principal_point_offset_y": p["principal_point_offset_y"],
            "to_world": mi.ScalarTransform4f(p["to_world"].tolist()),
            "near_clip": float(near_clip),
            "far_clip": float(far_clip),
            **common,
        }
    k1, k2, p1, p2, k3 = (float(v) for v in camera.dist)
    return {
        "type": "pica_opencv",
        "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
        "skew": camera.skew,
        "k1": k1, "k2": k2, "p1": p1, "p2": p2, "k3": k3,
        "to_world": mi.ScalarTransform4f(opencv_c2w(camera.R, camera.t).tolist()),
        **common,
    }


def move_perspective_sensor(params, camera, size: tuple[int, int], key: str = "sensor") -> None:
    """Point the traversed ``perspective`` sensor ``key`` of a scene (``params``, from
    ``mi.traverse``) at ``camera`` without rebuilding the scene (no recompilation). The camera
    must have the film's ``size`` (W, H), square pixels and no lens distortion."""
    import mitsuba as mi
    import numpy as np

    if (camera.width, camera.height) != tuple(size):
        raise ValueError(f"camera {camera.id} is {camera.width}x{camera.height}; this renderer "
                         f"renders {size[0]}x{size[1]}")
    if camera.has_distortion:
        raise ValueError(f"camera {camera.id} has lens distortion: undistort the capture "
                         "images first")
    p = mitsuba_perspective_params(camera)
    params[f"{key}.to_world"] = mi.Transform4f(p["to_world"].tolist())
    params[f"{key}.x_fov"] = float(np.degrees(2 * np.arctan(0.5 * size[0] / camera.fx)))
    params[f"{key}.principal_point_offset_x"] = p["principal_point_offset_x"]
    params[f"{key}.principal_point_offset_y"] = p["principal_point_offset_y"]
