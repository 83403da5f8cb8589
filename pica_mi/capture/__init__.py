"""Capture data: calibrated cameras, multi-view images, masks, tracked head meshes.

Conventions (details in :mod:`pica_mi.capture.camera` and :mod:`pica_mi.capture.conventions`):
millimetres; OpenCV cameras ``x_cam = R @ x_world + t`` (x right, y down, looking along +z),
integer pixel coordinates at pixel centres, OpenCV ``k1 k2 p1 p2 k3`` distortion; head pose
``x_world = R_h @ x_head + t_h`` with tracked meshes stored head-local; images in memory are
LINEAR RGB float32 ``(H, W, 3)``.

``Capture.open(path)`` reads a Multiface folder (``KRT``) or a nerfstudio / instant-ngp
``transforms.json`` (formats registered with :func:`register_format`, tried in registration
order); :class:`MultifaceWriter` and :func:`write_transforms_json` write them.
"""
from __future__ import annotations

from pica_mi.capture.camera import Camera
from pica_mi.capture.capture import (Capture, CaptureFormat, capture_formats, frame_id,
                                     register_format, unregister_format)
from pica_mi.capture.conventions import (OPENCV_TO_MITSUBA, OPENCV_TO_OPENGL,
                                         camera_from_mitsuba_params, camera_to_mitsuba,
                                         camera_to_opengl, mitsuba_perspective_params,
                                         mitsuba_to_opencv, mitsuba_to_opengl, opencv_c2w,
                                         opencv_to_mitsuba, opencv_to_opengl, opencv_w2c,
                                         opengl_to_mitsuba, opengl_to_opencv,
                                         principal_point_corner_to_opencv,
                                         principal_point_opencv_to_corner)
from pica_mi.capture.errors import CaptureError
from pica_mi.capture.images import (linear_to_srgb, read_image, read_mask, srgb_to_linear,
                                    write_image, write_mask)
# Importing the format modules registers them with Capture.open, Multiface first (it wins
# where a folder holds both a KRT file and a transforms.json).
from pica_mi.capture.multiface import (MultifaceCapture, MultifaceWriter, read_krt, read_obj,
                                       write_krt, write_obj)
from pica_mi.capture.transforms_json import TransformsJsonCapture, write_transforms_json

__all__ = [
    "Camera", "Capture", "CaptureError", "MultifaceCapture", "MultifaceWriter",
    "TransformsJsonCapture", "frame_id", "CaptureFormat", "register_format",
    "unregister_format", "capture_formats",
    "read_image", "write_image", "read_mask", "write_mask", "srgb_to_linear", "linear_to_srgb",
    "read_krt", "write_krt", "read_obj", "write_obj", "write_transforms_json",
    "OPENCV_TO_OPENGL", "OPENCV_TO_MITSUBA", "opencv_w2c", "opencv_c2w", "opencv_to_opengl",
    "opengl_to_opencv", "opencv_to_mitsuba", "mitsuba_to_opencv", "opengl_to_mitsuba",
    "mitsuba_to_opengl", "camera_to_opengl", "camera_to_mitsuba",
    "principal_point_opencv_to_corner", "principal_point_corner_to_opencv",
    "mitsuba_perspective_params", "camera_from_mitsuba_params",
]
