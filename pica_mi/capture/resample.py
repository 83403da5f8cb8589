"""A capture read at another image size, through ideal cameras: :class:`ResampledCapture`.

A real capture's photos are large (Multiface: 2048 x 1334) and come through real lenses:
OpenCV distortion, focal lengths that differ by a fraction of a percent between the axes.
``ResampledCapture(capture, size)`` serves the same capture with every camera replaced by a
pinhole camera whose longer image side is ``size`` pixels: the same pose, square pixels
(``f = s * sqrt(fx * fy)``), no skew, no distortion, the principal point scaled with the
pixel-centre convention (``c' = (c + 0.5) * s - 0.5``, ``s = size / longer side``). Images,
masks and background plates are resampled to it: first box-filtered down to about the new
size (``cv2.INTER_AREA``, so that nothing aliases), then warped exactly (bilinear) from each
new pixel's ray through the lens model to the source pixel it falls on. Pixels whose ray
leaves the photo repeat its border (masks: 0).

The warped files are written once into a cache (``<capture>/.pica-mi-cache/<size>-<hash>/``,
the hash of the calibration; 16-bit PNG, atomically) and read from there afterwards; where
the capture folder cannot be written to, ``cache_dir`` names another place, or None keeps them
in memory only. Everything else (tracked meshes, head poses, textures, parts) is the
capture's own.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from pica_mi.capture.camera import Camera
from pica_mi.capture.capture import Capture, frame_id
from pica_mi.capture.errors import CaptureError
from pica_mi.capture.images import read_image, read_mask, write_image, write_mask

CACHE_FOLDER = ".pica-mi-cache"


def ideal_camera(camera: Camera, size: int) -> Camera:
    """The pinhole camera (longer side ``size`` px, square pixels, no skew or distortion)
    that :class:`ResampledCapture` puts in place of ``camera``."""
    longer = max(camera.width, camera.height)
    s = float(size) / longer
    w = max(1, int(round(camera.width * s)))
    h = max(1, int(round(camera.height * s)))
    f = s * float(np.sqrt(camera.fx * camera.fy))
    K = np.array([[f, 0.0, (camera.cx + 0.5) * s - 0.5],
                  [0.0, f, (camera.cy + 0.5) * s - 0.5],
                  [0.0, 0.0, 1.0]])
    return Camera(camera.id, K, camera.R.copy(), camera.t.copy(), w, h, np.zeros(5))


def warp_maps(source: Camera, target: Camera) -> tuple[np.ndarray, np.ndarray]:
    """``(map_x, map_y)`` (H', W') float32: where in ``source``'s image (pixel centres at
    integers, lens distortion included) each pixel of the pinhole ``target`` looks."""
    w, h = target.size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x = (u - target.cx) / target.fx
    y = (v - target.cy) / target.fy
    xy = source.distort(np.stack([x.ravel(), y.ravel()], 1))
    su = source.fx * xy[:, 0] + source.skew * xy[:, 1] + source.cx
    sv = source.fy * xy[:, 1] + source.cy
    return su.reshape(h, w).astype(np.float32), sv.reshape(h, w).astype(np.float32)


def resample(image: np.ndarray, source: Camera, target: Camera, border: str = "replicate"
             ) -> np.ndarray:
    """``image`` (H, W) or (H, W, C) of ``source`` as the pinhole ``target`` sees it (see the
    module docstring); ``border``: ``replicate`` or ``zero``."""
    import cv2

    arr = np.ascontiguousarray(image, np.float32)
    src = source
    if target.width < source.width or target.height < source.height:
        w = max(1, min(source.width, int(round(source.width * target.fx / source.fx))))
        h = max(1, min(source.height, int(round(source.height * target.fy / source.fy))))
        if (w, h) != source.size:
            arr = cv2.resize(arr, (w, h), interpolation=cv2.INTER_AREA)
            src = source.resized(w, h)
    mx, my = warp_maps(src, target)
    mode = cv2.BORDER_REPLICATE if border == "replicate" else cv2.BORDER_CONSTANT
    out = cv2.remap(arr, mx, my, cv2.INTER_LINEAR, borderMode=mode, borderValue=0)
    return out.reshape(target.height, target.width, *arr.shape[2:]).astype(np.float32)


def _calibration_hash(cameras: dict[str, Camera]) -> str:
    h = hashlib.sha1()
    for cid in sorted(cameras):
        c = cameras[cid]
        h.update(cid.encode())
        h.update(np.concatenate([c.K.ravel(), c.dist, [c.width, c.height]]).tobytes())
    return h.hexdigest()[:10]


class ResampledCapture(Capture):
    """``capture`` read through ideal cameras with the longer image side ``size`` (see the
    module docstring). ``cache_dir``: ``"auto"`` (inside the capture, else in memory only),
    a folder, or None (in memory only)."""

    def __init__(self, capture: Capture, size: int, cache_dir="auto", cache_size: int = 8):
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 8:
            raise CaptureError(f"size {size!r}", "the image size must be a whole number of "
                                                 "pixels >= 8")
        self.base = capture
        self.size = int(size)
        cameras = {c: ideal_camera(cam, self.size) for c, cam in capture.cameras.items()}
        super().__init__(capture.root, cameras, capture.segments, manifest=capture.manifest,
                         cache_size=cache_size)
        self.format = capture.format
        self._camera_frames = capture._camera_frames
        self.cache_dir = self._cache_folder(cache_dir)

    def _cache_folder(self, cache_dir) -> Path | None:
        if cache_dir is None:
            return None
        name = f"{self.size}-{_calibration_hash(self.base.cameras)}"
        if cache_dir != "auto":
            return Path(cache_dir) / name
        folder = self.root / CACHE_FOLDER / name
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            return None
        return folder if os.access(folder, os.W_OK) else None

    def __repr__(self) -> str:
        return f"ResampledCapture({self.base!r}, size={self.size})"

    def __getattr__(self, name):  # what only the base's layout has (statistics, audio, ...)
        if name == "base":
            raise AttributeError(name)
        return getattr(self.base, name)

    # the base's files
    def image_path(self, segment, frame, cam):
        return self.base.image_path(segment, frame, cam)

    def mask_path(self, segment, frame, cam):
        return self.base.mask_path(segment, frame, cam)

    def background_path(self, cam):
        return self.base.background_path(cam)

    def mesh_path(self, segment, frame):
        return self.base.mesh_path(segment, frame)

    def topology_path(self, segment, frame):
        return self.base.topology_path(segment, frame)

    def head_pose_path(self, segment, frame):
        return self.base.head_pose_path(segment, frame)

    def texture_path(self, segment, frame):
        return self.base.texture_path(segment, frame)

    def parts_path(self):
        return self.base.parts_path()

    def has_file(self, path):
        return self.base.has_file(path)

    def clear_cache(self):
        super().clear_cache()
        self.base.clear_cache()

    def mesh_topology(self):
        return self.base.mesh_topology()

    def tracked_mesh(self, segment, frame, check_topology=False):
        return self.base.tracked_mesh(segment, frame, check_topology)

    def head_pose(self, segment, frame):
        return self.base.head_pose(segment, frame)

    def has_texture(self, segment, frame):
        return self.base.has_texture(segment, frame)

    def texture(self, segment, frame):
        return self.base.texture(segment, frame)

    def parts(self):
        return self.base.parts()

    def validate(self, check_images: bool = False) -> list[str]:
        return self.base.validate(check_images)

    def summary(self) -> dict:
        info = self.base.summary()
        res: dict[str, int] = {}
        for cam in self.cameras.values():
            key = f"{cam.width}x{cam.height}"
            res[key] = res.get(key, 0) + 1
        info["resolutions"] = res
        info["resampled_to"] = self.size
        return info

    # resampled views
    def _resampled(self, kind: str, rel: str, load, border: str, is_mask: bool, cam: str):
        def compute():
            cached = None if self.cache_dir is None else self.cache_dir / kind / rel
            if cached is not None and cached.is_file():
                try:
                    return (read_mask(cached, self.cameras[cam].size) if is_mask else
                            read_image(cached, self.cameras[cam].size)[:, :, :3])
                except CaptureError:
                    pass  # a damaged cache file: make it again
            out = resample(load(), self.base.cameras[cam], self.cameras[cam], border)
            if cached is not None:
                try:
                    cached.parent.mkdir(parents=True, exist_ok=True)
                    (write_mask if is_mask else write_image)(cached, out, bit_depth=16)
                except OSError:
                    pass
            return out

        return self._cached((kind, rel), compute)

    def image(self, segment, frame, cam):
        f = self._check_frame(segment, frame)
        self.camera(cam)
        return self._resampled("images", f"{segment}/{cam}/{f}.png",
                               lambda: self.base.image(segment, f, cam), "replicate", False,
                               cam)

    def mask(self, segment, frame, cam):
        f = self._check_frame(segment, frame)
        self.camera(cam)
        if not self.has_file(self.mask_path(segment, f, cam)):
            return None
        return np.clip(self._resampled("masks", f"{segment}/{cam}/{frame_id(f)}.png",
                                       lambda: self.base.mask(segment, f, cam), "zero", True,
                                       cam), 0.0, 1.0)

    def background(self, cam):
        self.camera(cam)
        if not self.has_file(self.background_path(cam)):
            return None
        return self._resampled("backgrounds", f"{cam}.png", lambda: self.base.background(cam),
                               "replicate", False, cam)


def open_capture(path, size: int | None = None, cache_dir="auto") -> Capture:
    """:meth:`Capture.open`, read at ``size`` (the longer image side) through
    :class:`ResampledCapture` when ``size`` is given."""
    capture = Capture.open(path)
    return capture if size is None else ResampledCapture(capture, size, cache_dir)
