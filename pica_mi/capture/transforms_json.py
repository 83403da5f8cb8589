"""nerfstudio / instant-ngp ``transforms.json``: reader (:class:`TransformsJsonCapture`) and
writer (:func:`write_transforms_json`).

Format: intrinsics ``fl_x, fl_y, cx, cy, w, h, k1, k2, p1, p2, k3`` at the top level and / or
per frame (a frame's own keys win, as in nerfstudio); instant-ngp's ``camera_angle_x`` (and
``camera_angle_y``) stand in for missing focal lengths; ``frames`` is a list of
``{file_path, transform_matrix, mask_path?}``. ``transform_matrix`` is camera-to-world in the
OpenGL convention (x right, y up, looking along -z). Paths are relative to the json's folder;
a ``file_path`` without extension (NeRF-synthetic style) gets ``.png``. Paths that leave that
folder (absolute paths elsewhere, ``..``; checked lexically) are refused unless
``allow_outside_paths=True`` (``Capture.open(path, allow_outside_paths=True)``). Image sizes
must be integers in [1, 65536], focal lengths finite and in (0, 1e7], angles in (0, pi).

Conventions decided here (conversions in :mod:`pica_mi.capture.conventions`):

* ``cx, cy`` in the json are in the pixel-CORNER convention used by nerfstudio, COLMAP and
  instant-ngp (centre of the first pixel at 0.5), so ``cx_json = cx_opencv + 0.5``. Missing
  ``cx, cy`` default to ``w / 2, h / 2``.
* Units are the capture's (mm for this package); the writer records ``"units": "mm"`` under a
  ``"pica_mi"`` key, which nerfstudio ignores. No recentring or rescaling is applied.
* A transforms.json capture has one segment ``"default"`` with one frame ``"000000"``, and
  one camera per image, its id the image file's stem (stems must be unique).
* Only the pinhole / OpenCV (``k1 k2 p1 p2 k3``) models are supported; fisheye models, ``k4``
  and skew raise CaptureError.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from pica_mi.capture.camera import Camera
from pica_mi.capture.capture import Capture, frame_id, read_manifest, register_format
from pica_mi.capture.conventions import (camera_to_opengl, opengl_to_opencv,
                                         principal_point_corner_to_opencv,
                                         principal_point_opencv_to_corner)
from pica_mi.capture.errors import CaptureError
from pica_mi.capture.images import image_size, read_image, read_mask, write_image, write_mask
from pica_mi.io import atomic_write_bytes, atomic_write_text

SEGMENT = "default"
FRAME = "000000"
_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "k1", "k2", "p1", "p2", "k3")
_SUPPORTED_MODELS = (None, "OPENCV", "PINHOLE", "SIMPLE_PINHOLE")
#: Largest image width / height accepted from a transforms.json.
MAX_SIZE = 65536
#: Largest focal length (pixels) accepted from a transforms.json.
MAX_FOCAL = 1e7


def _inside(base: Path, p: Path) -> bool:
    """Whether ``p`` lies in the folder ``base``, lexically (``..`` collapsed, symbolic links
    not followed)."""
    b = os.path.normpath(os.path.abspath(base))
    q = os.path.normpath(os.path.abspath(p))
    return os.path.commonpath([b, q]) == b


def _resolve(base: Path, rel: str) -> Path:
    p = Path(rel)
    p = p if p.is_absolute() else base / p
    if p.suffix == "" and not p.exists():
        for ext in (".png", ".jpg", ".jpeg", ".exr"):
            if p.with_suffix(ext).exists():
                return p.with_suffix(ext)
        return p.with_suffix(".png")
    return p


def _number(value, key: str, where: str) -> float:
    try:
        if isinstance(value, bool):
            raise TypeError
        v = float(value)
    except (TypeError, ValueError):
        raise CaptureError(where, f"{key} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise CaptureError(where, f"{key} is not finite")
    return v


def camera_from_frame(cam_id: str, frame: dict, defaults: dict, image: Path | None,
                      where: str) -> Camera:
    """OpenCV :class:`Camera` from one ``frames[i]`` entry (``defaults``: the top level)."""
    def get(key):
        return frame[key] if key in frame else defaults.get(key)

    model = get("camera_model")
    if model not in _SUPPORTED_MODELS:
        raise CaptureError(where, f"camera_model {model!r} not supported (only "
                                  f"{', '.join(m for m in _SUPPORTED_MODELS if m)})")
    if get("k4") not in (None, 0, 0.0):
        raise CaptureError(where, "k4 distortion is not supported (OpenCV k1 k2 p1 p2 k3 only)")
    w, h = get("w"), get("h")
    if w is None or h is None:
        if image is None or not image.is_file():
            raise CaptureError(where, "no w / h and no image to read the size from")
        w, h = image_size(image)
    w, h = _number(w, "w", where), _number(h, "h", where)
    if w != int(w) or h != int(h) or not (0 < w <= MAX_SIZE and 0 < h <= MAX_SIZE):
        raise CaptureError(where, f"w, h must be positive integers <= {MAX_SIZE}, got {w:g}, "
                                  f"{h:g}")

    def angle(key):
        a = _number(get(key), key, where)
        if not 0 < a < math.pi:
            raise CaptureError(where, f"{key} must be in (0, pi) radians, got {a:g}")
        return a

    fl_x, fl_y = get("fl_x"), get("fl_y")
    if fl_x is None:
        if get("camera_angle_x") is None:
            raise CaptureError(where, "needs fl_x or camera_angle_x")
        fl_x = 0.5 * w / math.tan(0.5 * angle("camera_angle_x"))
    fl_x = _number(fl_x, "fl_x", where)
    if fl_y is None:
        fl_y = fl_x if get("camera_angle_y") is None else 0.5 * h / math.tan(
            0.5 * angle("camera_angle_y"))
    fl_y = _number(fl_y, "fl_y", where)
    if fl_x <= 0 or fl_y <= 0:
        raise CaptureError(where, f"fx and fy must be > 0, got fl_x {fl_x:g}, fl_y {fl_y:g}")
    if fl_x > MAX_FOCAL or fl_y > MAX_FOCAL:
        raise CaptureError(where, f"fl_x, fl_y must be <= {MAX_FOCAL:g} pixels, got "
                                  f"{fl_x:g}, {fl_y:g}")
    cx_c = _number(get("cx") if get("cx") is not None else w / 2, "cx", where)
    cy_c = _number(get("cy") if get("cy") is not None else h / 2, "cy", where)
    cx, cy = principal_point_corner_to_opencv(cx_c, cy_c)
    dist = [_number(get(k) or 0.0, k, where) for k in ("k1", "k2", "p1", "p2", "k3")]
    if "transform_matrix" not in frame:
        raise CaptureError(where, "frame has no transform_matrix")
    try:
        c2w = np.array(frame["transform_matrix"], dtype=np.float64)
    except (TypeError, ValueError):
        raise CaptureError(where, "transform_matrix is not a numeric matrix") from None
    R, t = opengl_to_opencv(c2w, name=f"{where}: transform_matrix")
    K = np.array([[fl_x, 0.0, cx], [0.0, fl_y, cy], [0.0, 0.0, 1.0]])
    try:
        return Camera(cam_id, K, R, t, int(w), int(h), np.array(dist))
    except CaptureError as exc:
        raise CaptureError(where, str(exc)) from None


def is_transforms_json(path: Path) -> bool:
    """Whether ``path`` is a ``transforms.json`` capture: a ``.json`` file, or a folder holding
    ``transforms.json``."""
    path = Path(path)
    if path.is_file():
        return path.suffix.lower() == ".json"
    return (path / "transforms.json").is_file()


@register_format("transforms_json", is_transforms_json, file_hint="a .json file",
                 folder_hint="a transforms.json capture (no transforms.json)")
class TransformsJsonCapture(Capture):
    """A capture read from a ``transforms.json`` (see the module docstring)."""

    format = "transforms_json"

    @classmethod
    def from_path(cls, path: Path, cache_size: int = 8, *, allow_outside_paths: bool = False
                  ) -> "TransformsJsonCapture":
        """Open the json file ``path``, or ``transforms.json`` in the folder ``path``."""
        path = Path(path)
        return cls(path if path.is_file() else path / "transforms.json", cache_size=cache_size,
                   allow_outside_paths=allow_outside_paths)

    def __init__(self, json_path: str | os.PathLike, cache_size: int = 8, *,
                 allow_outside_paths: bool = False):
        """``allow_outside_paths``: accept ``file_path`` / ``mask_path`` entries that leave
        the json's folder (absolute paths elsewhere, ``..``); by default they raise
        CaptureError naming the json and the frame."""
        json_path = Path(json_path)
        if json_path.is_dir():
            json_path = json_path / "transforms.json"
        try:
            data = json.loads(json_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise CaptureError(json_path, "file not found") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CaptureError(json_path, f"cannot read JSON ({exc})") from None
        if not isinstance(data, dict):
            raise CaptureError(json_path, "top level must be a JSON object")
        frames = data.get("frames")
        if not isinstance(frames, list) or not frames:
            raise CaptureError(json_path, "capture has no frames (empty or missing 'frames')")
        base = json_path.parent
        self.json_path = json_path
        self._images: dict[str, Path] = {}
        self._masks: dict[str, Path] = {}
        cameras: dict[str, Camera] = {}
        for i, fr in enumerate(frames):
            if not isinstance(fr, dict) or not isinstance(fr.get("file_path"), str):
                raise CaptureError(f"{json_path} frames[{i}]", "frame needs a 'file_path' string")
            where = f"{json_path} frames[{i}] ({fr['file_path']})"
            for key in ("file_path", "mask_path"):
                rel = fr.get(key)
                if (isinstance(rel, str) and not allow_outside_paths
                        and not _inside(base, base / rel)):
                    raise CaptureError(where, f"{key} {rel!r} is outside the capture folder "
                                              f"{base} (allow it with allow_outside_paths=True"
                                              f", on the command line --allow-outside-paths)")
            image = _resolve(base, fr["file_path"])
            cam_id = image.stem
            if cam_id in cameras:
                raise CaptureError(where, f"image stem {cam_id!r} is used twice (also by "
                                          f"{self._images[cam_id]}); camera ids must be unique")
            cameras[cam_id] = camera_from_frame(cam_id, fr, data, image, where)
            self._images[cam_id] = image
            if isinstance(fr.get("mask_path"), str):
                self._masks[cam_id] = _resolve(base, fr["mask_path"])
        self.transforms = {k: v for k, v in data.items() if k != "frames"}
        super().__init__(base, cameras, {SEGMENT: [FRAME]},
                         manifest=read_manifest(base / "manifest.json"), cache_size=cache_size)

    def image_path(self, segment, frame, cam):
        if segment == SEGMENT and frame_id(frame) == FRAME:
            return self._images.get(cam)
        return None

    def mask_path(self, segment, frame, cam):
        if segment == SEGMENT and frame_id(frame) == FRAME:
            return self._masks.get(cam)
        return None


def camera_to_frame(camera: Camera) -> dict:
    """The intrinsics and ``transform_matrix`` of a transforms.json frame for ``camera``."""
    if camera.skew != 0.0:
        raise CaptureError(f"camera {camera.id!r}", "transforms.json cannot store skew")
    cx, cy = principal_point_opencv_to_corner(camera.cx, camera.cy)
    k1, k2, p1, p2, k3 = (float(v) for v in camera.dist)
    return {"fl_x": camera.fx, "fl_y": camera.fy, "cx": cx, "cy": cy, "w": camera.width,
            "h": camera.height, "k1": k1, "k2": k2, "p1": p1, "p2": p2, "k3": k3,
            "transform_matrix": camera_to_opengl(camera).tolist()}


def write_transforms_json(capture: Capture, out_dir: str | os.PathLike,
                          segment: str | None = None, frame: str | int | None = None, *,
                          json_name: str = "transforms.json", image_ext: str = ".png",
                          bit_depth: int = 8, head_local: bool = False) -> Path:
    """Export one (segment, frame) of ``capture`` (default: its first) as a transforms.json.

    Images go to ``out_dir/images/<cam><image_ext>`` (copied byte for byte where the source
    already has that extension, else re-encoded), masks to ``out_dir/masks/<cam>.png``.
    Cameras without an image at that frame are left out. ``head_local=True`` expresses the
    cameras in head-local coordinates using the frame's head pose. Intrinsics shared by all
    cameras are written once at the top level. Returns the json path.
    """
    out_dir = Path(out_dir)
    if segment is None or frame is None:
        segment, frame = next(capture.frames())
    frame = frame_id(frame)
    pose = capture.head_pose(segment, frame) if head_local else None
    if head_local and pose is None:
        raise CaptureError(f"segment {segment!r} frame {frame!r}",
                           "head_local=True but the frame has no head pose")
    image_ext = image_ext if image_ext.startswith(".") else "." + image_ext
    entries = []
    for cam in capture.camera_ids:
        if not capture.has_image(segment, frame, cam):
            continue
        camera = capture.camera(cam)
        if pose is not None:
            camera = camera.with_pose(pose)
        entry = camera_to_frame(camera)
        src = capture.image_path(segment, frame, cam)
        dst = out_dir / "images" / f"{cam}{image_ext}"
        if src.suffix.lower() == image_ext.lower():
            read_image(src, expect_size=camera.size)
            atomic_write_bytes(dst, src.read_bytes())
        else:
            write_image(dst, capture.image(segment, frame, cam), bit_depth=bit_depth)
        entry = {"file_path": f"images/{dst.name}", **entry}
        mask_src = capture.mask_path(segment, frame, cam)
        if capture.has_file(mask_src):
            mdst = out_dir / "masks" / f"{cam}.png"
            if mask_src.suffix.lower() == ".png":
                read_mask(mask_src, expect_size=camera.size)
                atomic_write_bytes(mdst, mask_src.read_bytes())
            else:
                write_mask(mdst, capture.mask(segment, frame, cam))
            entry["mask_path"] = f"masks/{mdst.name}"
        entries.append(entry)
    if not entries:
        raise CaptureError(f"segment {segment!r} frame {frame!r}",
                           f"no images to export from {capture.root}")
    top: dict = {"camera_model": "OPENCV"}
    for key in _INTRINSIC_KEYS:
        values = {json.dumps(e[key]) for e in entries}
        if len(values) == 1:
            top[key] = entries[0][key]
            for e in entries:
                del e[key]
    top["pica_mi"] = {"units": "mm", "principal_point": "pixel-corner (cx_opencv + 0.5)",
                      "source": str(capture.root), "segment": segment, "frame": frame,
                      "head_local": bool(head_local)}
    top["frames"] = entries
    return atomic_write_text(out_dir / json_name, json.dumps(top, indent=2) + "\n")
