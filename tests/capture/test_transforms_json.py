"""transforms.json: export from a Multiface capture and read back, instant-ngp style input,
principal-point convention, bad input."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pica_mi.capture import (Capture, CaptureError, camera_to_opengl, linear_to_srgb,
                             write_image, write_transforms_json)


def test_round_trip_from_multiface(multiface_capture, tmp_path):
    root, cams, written = multiface_capture
    src = Capture.open(root)
    path = write_transforms_json(src, tmp_path / "ns", "A", 1)
    cap = Capture.open(tmp_path / "ns")
    assert cap.format == "transforms_json"
    assert cap.segments == {"default": ["000000"]}
    assert cap.camera_ids == [c.id for c in cams]
    for c in cams:
        assert cap.cameras[c.id].allclose(c, atol=1e-9)
        img = cap.image("default", "000000", c.id)
        diff = linear_to_srgb(img) - linear_to_srgb(written[("image", "A", "000001", c.id)])
        assert np.max(np.abs(diff)) <= 0.5 / 255 + 1e-6
        mask = cap.mask("default", 0, c.id)
        assert np.max(np.abs(mask - written[("mask", "A", "000001", c.id)])) <= 0.5 / 255 + 1e-7
    assert cap.tracked_mesh("default", 0) is None and cap.mesh_topology() is None
    assert cap.validate(check_images=True) == []
    # the json itself: OpenGL c2w and pixel-corner principal point
    data = json.loads(path.read_text())
    frame = data["frames"][0]
    cam0 = cams[0]
    np.testing.assert_allclose(frame["transform_matrix"], camera_to_opengl(cam0), atol=1e-12)
    assert frame["cx"] == pytest.approx(cam0.cx + 0.5)
    assert frame["cy"] == pytest.approx(cam0.cy + 0.5)
    assert data["w"] == 32 and data["h"] == 24  # shared intrinsics go to the top level
    assert data["camera_model"] == "OPENCV"


def test_head_local_export(multiface_capture, tmp_path):
    root, cams, written = multiface_capture
    src = Capture.open(root)
    write_transforms_json(src, tmp_path / "hl", "B", "000010", head_local=True,
                          image_ext=".exr")
    cap = Capture.open(tmp_path / "hl" / "transforms.json")
    pose = written[("pose", "B", "000010")]
    for c in cams:
        assert cap.cameras[c.id].allclose(c.with_pose(pose), atol=1e-9)
        np.testing.assert_allclose(cap.image("default", 0, c.id),
                                   src.image("B", "000010", c.id), rtol=2e-3, atol=1e-4)


def test_instant_ngp_style_input(tmp_path, rng):
    write_image(tmp_path / "train" / "r_0.png", rng.uniform(size=(20, 40, 3)))
    write_image(tmp_path / "train" / "r_1.png", rng.uniform(size=(20, 40, 3)))
    c2w = np.eye(4)
    c2w[:3, 3] = [0.0, 0.0, 4.0]  # OpenGL camera at +z looking down -z at the origin
    data = {"camera_angle_x": 0.8,
            "frames": [{"file_path": "./train/r_0", "transform_matrix": c2w.tolist()},
                       {"file_path": "./train/r_1", "transform_matrix": c2w.tolist(),
                        "fl_x": 50.0, "cx": 21.0}]}
    (tmp_path / "transforms.json").write_text(json.dumps(data))
    cap = Capture.open(tmp_path)
    c0, c1 = cap.cameras["r_0"], cap.cameras["r_1"]
    assert c0.size == (40, 20)  # from the image header
    assert c0.fx == pytest.approx(20.0 / math.tan(0.4)) and c0.fy == c0.fx
    assert (c0.cx, c0.cy) == (19.5, 9.5)  # w/2, h/2 in corner convention
    assert (c1.fx, c1.cx) == (50.0, 20.5)  # per-frame keys win
    uv, depth = c0.project(np.zeros((1, 3)))
    assert depth[0] == pytest.approx(4.0)
    np.testing.assert_allclose(uv[0], [19.5, 9.5], atol=1e-12)
    assert cap.image("default", "000000", "r_1").shape == (20, 40, 3)


def _write_json(tmp_path, frames, **top):
    path = tmp_path / "transforms.json"
    path.write_text(json.dumps({"fl_x": 30.0, "w": 8, "h": 6, **top, "frames": frames}))
    return path


def test_bad_transforms_json_raises_naming_file(tmp_path):
    scaled = (2.0 * np.eye(4)).tolist()
    scaled[3][3] = 1.0
    path = _write_json(tmp_path, [{"file_path": "a.png", "transform_matrix": scaled}])
    with pytest.raises(CaptureError, match="orthonormal") as info:
        Capture.open(path)
    assert "transforms.json" in str(info.value) and "a.png" in str(info.value)
    eye = np.eye(4).tolist()
    path = _write_json(tmp_path, [{"file_path": "x/a.png", "transform_matrix": eye},
                                  {"file_path": "y/a.png", "transform_matrix": eye}])
    with pytest.raises(CaptureError, match="used twice"):
        Capture.open(path)
    path = _write_json(tmp_path, [{"file_path": "a.png", "transform_matrix": eye}],
                       camera_model="OPENCV_FISHEYE")
    with pytest.raises(CaptureError, match="OPENCV_FISHEYE"):
        Capture.open(path)
    path = _write_json(tmp_path, [])
    with pytest.raises(CaptureError, match="no frames") as info:
        Capture.open(path)
    assert "transforms.json" in str(info.value)
    path.write_text("{not json")
    with pytest.raises(CaptureError, match="transforms.json"):
        Capture.open(tmp_path)
