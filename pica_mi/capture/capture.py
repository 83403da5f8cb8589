"""The capture data model: calibrated cameras, segments of frames, and lazily read files.

A :class:`Capture` holds cameras (:class:`~pica_mi.capture.camera.Camera`, OpenCV
convention, millimetres) and ``segments``: segment name -> frame ids (strings, Multiface uses
6-digit zero-padded numbers). Per (segment, frame, camera) there may be an image and a mask;
per camera a background plate; per (segment, frame) a tracked mesh (HEAD-LOCAL coordinates,
shared topology), a head pose ``[R | t]`` (3, 4) with ``x_world = R @ x_head + t``, and a
view-averaged unwrapped UV texture.

Nothing is decoded until asked for: opening a capture reads calibration and directory
listings only. Decoded images go through a small LRU cache (``cache_size`` entries, default
8); each call returns a fresh copy, and the cache is locked so several threads may read.
Directory listings are cached too, so files added after opening are missed until
:meth:`Capture.clear_cache` (or opening the capture again).

Images, backgrounds and textures come back as LINEAR RGB float32 ``(H, W, 3)`` (see
:mod:`pica_mi.capture.images`), masks as float32 ``(H, W)`` in [0, 1].

Use :meth:`Capture.open`, which detects the layout among the formats registered with
:func:`register_format`: importing :mod:`pica_mi.capture` registers Multiface (a ``KRT`` file,
see :mod:`pica_mi.capture.multiface`) and nerfstudio / instant-ngp ``transforms.json`` (see
:mod:`pica_mi.capture.transforms_json`). This module imports neither.
"""
from __future__ import annotations

import inspect
import json
import os
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from pica_mi.capture.camera import Camera
from pica_mi.capture.errors import CaptureError
from pica_mi.capture.images import read_image, read_mask


def frame_id(frame: str | int) -> str:
    """Normalise a frame id: ints become 6-digit zero-padded strings, strings are kept."""
    if isinstance(frame, (int, np.integer)) and not isinstance(frame, bool):
        if frame < 0:
            raise CaptureError(f"frame {frame}", "frame numbers must be >= 0")
        return f"{int(frame):06d}"
    if not isinstance(frame, str) or not frame:
        raise CaptureError(f"frame {frame!r}", "frame id must be a non-empty string or an int")
    return frame


def sort_frame_ids(ids) -> list[str]:
    """Frame ids in numeric order where numeric (then the others, alphabetically)."""
    return sorted(set(ids), key=lambda s: (0, int(s), s) if s.isdigit() else (1, 0, s))


@dataclass(frozen=True)
class CaptureFormat:
    """A capture layout :meth:`Capture.open` can detect.

    ``detect(path)`` says whether ``path`` (an existing file or folder) is of this format;
    ``cls.from_path(path, cache_size, *, allow_outside_paths=False)`` opens it (the keyword
    may be left out of a format's signature). ``file_hint`` names the file the format is
    opened from (e.g. ``"a KRT file"``) and ``folder_hint`` what a folder of the format holds
    (e.g. ``"a Multiface capture (no KRT file)"``), for the errors of :meth:`Capture.open`."""

    name: str
    detect: Callable[[Path], bool]
    cls: type
    file_hint: str
    folder_hint: str


_FORMATS: dict[str, CaptureFormat] = {}


def register_format(name: str, detect: Callable[[Path], bool], *, file_hint: str,
                    folder_hint: str):
    """Class decorator registering a :class:`Capture` subclass as the capture format ``name``
    (see :class:`CaptureFormat`). :meth:`Capture.open` tries the formats in registration order;
    registering a name again replaces that format in its place. Also usable as
    ``register_format(...)(cls)``."""

    def deco(cls: type) -> type:
        _FORMATS[name] = CaptureFormat(name, detect, cls, file_hint, folder_hint)
        return cls

    return deco


def unregister_format(name: str) -> None:
    """Remove the capture format ``name`` (no error if it is not registered)."""
    _FORMATS.pop(name, None)


def capture_formats() -> list[CaptureFormat]:
    """The registered capture formats, in the order :meth:`Capture.open` tries them."""
    return list(_FORMATS.values())


def _detect(path: Path) -> CaptureFormat | None:
    for fmt in _FORMATS.values():
        if fmt.detect(path):
            return fmt
    return None


def _open_format(fmt: CaptureFormat, path: Path, cache_size: int,
                 allow_outside_paths: bool) -> "Capture":
    """``fmt.cls.from_path``, with ``allow_outside_paths`` where it takes that keyword (a
    format registered with the older ``from_path(path, cache_size)`` gets it left out)."""
    kwargs: dict = {"cache_size": cache_size}
    try:
        params = inspect.signature(fmt.cls.from_path).parameters
    except (TypeError, ValueError):  # pragma: no cover - builtins without a signature
        params = {}
    if ("allow_outside_paths" in params
            or any(p.kind is p.VAR_KEYWORD for p in params.values())):
        kwargs["allow_outside_paths"] = bool(allow_outside_paths)
    return fmt.cls.from_path(path, **kwargs)


def _either(hints: list[str]) -> str:
    """``"a, b or c"``."""
    return hints[0] if len(hints) == 1 else ", ".join(hints[:-1]) + " or " + hints[-1]


def _neither(hints: list[str]) -> str:
    """``"neither a, b nor c"`` (``"not a"`` for one, ``"no capture format is registered"``
    for none)."""
    if not hints:
        return "no capture format is registered"
    if len(hints) == 1:
        return "not " + hints[0]
    return "neither " + ", ".join(hints[:-1]) + " nor " + hints[-1]


class Capture:
    """A multi-view capture; see the module docstring. Subclasses say where files live."""

    format = "generic"

    def __init__(self, root: str | os.PathLike, cameras: dict[str, Camera],
                 segments: dict[str, list[str]], manifest: dict | None = None,
                 cache_size: int = 8):
        self.root = Path(root)
        self.cameras: dict[str, Camera] = dict(cameras)
        self.segments: dict[str, list[str]] = {s: list(f) for s, f in segments.items()}
        self.manifest: dict = dict(manifest or {})
        self.cache_size = int(cache_size)
        if not self.cameras:
            raise CaptureError(self.root, "capture has no cameras")
        if not any(self.segments.values()):
            raise CaptureError(self.root, "capture has no frames")
        for cid, cam in self.cameras.items():
            if cam.id != cid:
                raise CaptureError(self.root, f"camera key {cid!r} != camera id {cam.id!r}")
        self._cache: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        self._listings: dict[Path, frozenset[str]] = {}
        self._topology: tuple | None = None
        self._topology_info: tuple[Path, int] | None = None
        self._topology_done = False
        self._frame_sets = {s: set(f) for s, f in self.segments.items()}
        self._camera_frames = self._read_camera_frames(self.manifest)

    def _read_camera_frames(self, manifest: dict) -> dict[str, dict[str, set[str]]]:
        """The manifest's ``camera_frames``: ``{camera: {segment: [frame, ...]}}`` for
        cameras that see only some frames (the off-view cameras of a talking-head capture);
        CaptureError when it is not of that form or names an unknown camera."""
        spec = manifest.get("camera_frames") if isinstance(manifest, dict) else None
        if spec is None:
            return {}
        where = self.root / "manifest.json"
        if not isinstance(spec, dict):
            raise CaptureError(where, "camera_frames must be {camera: {segment: [frame, ...]}}")
        out: dict[str, dict[str, set[str]]] = {}
        for cam, segs in spec.items():
            if cam not in self.cameras:
                raise CaptureError(where, f"camera_frames names camera {cam!r}, not in the "
                                          "capture's cameras")
            if not isinstance(segs, dict) or not all(isinstance(v, list) for v in segs.values()):
                raise CaptureError(where, f"camera_frames[{cam!r}] must be {{segment: [frame, "
                                          "...]}}")
            out[cam] = {seg: {frame_id(f) for f in frames} for seg, frames in segs.items()}
        return out

    def expects_view(self, segment: str, frame: str | int, cam: str) -> bool:
        """Whether camera ``cam`` is meant to have an image of the frame: every camera sees
        every frame, except those the manifest's ``camera_frames`` lists, which see only the
        frames listed there. Presence checks (:meth:`summary`, :meth:`validate`) count only
        expected views."""
        only = self._camera_frames.get(cam)
        return only is None or frame_id(frame) in only.get(segment, ())

    #: the default of :meth:`open`'s ``allow_outside_paths`` (the command line's
    #: ``--allow-outside-paths`` sets it for the command it runs)
    allow_outside_paths: bool = False

    @classmethod
    def open(cls, path: str | os.PathLike, cache_size: int = 8, *,
             allow_outside_paths: bool | None = None) -> "Capture":
        """Open a capture folder (or its ``KRT`` / ``*.json`` file), detecting the layout
        among the registered formats (:func:`register_format`), in registration order:
        Multiface where a ``KRT`` file exists, ``transforms.json`` otherwise. Raises
        CaptureError for none of them, or for an empty capture (no cameras or no frames).

        ``allow_outside_paths``: let a format whose files name other files (transforms.json's
        ``file_path``) refer to files outside the capture folder; refused by default. It is
        passed to formats whose ``from_path`` takes it (Multiface ignores it: its layout is
        fixed). None: :data:`Capture.allow_outside_paths`, which ``pica-mi
        --allow-outside-paths`` sets for one command."""
        if allow_outside_paths is None:
            allow_outside_paths = Capture.allow_outside_paths
        p = Path(path)
        if p.is_file():
            fmt = _detect(p)
            if fmt is not None:
                return _open_format(fmt, p, cache_size, allow_outside_paths)
            hints = ["a folder"] + [f.file_hint for f in _FORMATS.values()]
            raise CaptureError(p, f"not a capture: expected {_either(hints)}")
        if not p.exists():
            raise CaptureError(p, "capture path does not exist")
        fmt = _detect(p)
        if fmt is not None:
            return _open_format(fmt, p, cache_size, allow_outside_paths)
        hints = [f.folder_hint for f in _FORMATS.values()]
        raise CaptureError(p, _neither(hints))

    @classmethod
    def from_path(cls, path: Path, cache_size: int = 8, *, allow_outside_paths: bool = False
                  ) -> "Capture":
        """Open ``path``, which the format's ``detect`` function accepted (a folder, or a
        file of the format). Each registered subclass implements it; ``allow_outside_paths``
        is optional (see :meth:`open`)."""
        raise NotImplementedError(f"{cls.__name__} cannot be opened from a path")

    def __repr__(self) -> str:
        n = sum(len(f) for f in self.segments.values())
        return (f"{type(self).__name__}({str(self.root)!r}, {len(self.cameras)} cameras, "
                f"{len(self.segments)} segments, {n} frames)")

    # ---------------------------------------------------------------- layout hooks
    def image_path(self, segment: str, frame: str | int, cam: str) -> Path | None:
        return None

    def mask_path(self, segment: str, frame: str | int, cam: str) -> Path | None:
        return None

    def background_path(self, cam: str) -> Path | None:
        return None

    def mesh_path(self, segment: str, frame: str | int) -> Path | None:
        return None

    def topology_path(self, segment: str, frame: str | int) -> Path | None:
        """The file the mesh topology (faces, texture coordinates) of a frame is read from:
        the tracked mesh itself unless the layout keeps vertices apart (Multiface's
        ``.bin``)."""
        return self.mesh_path(segment, frame)

    def head_pose_path(self, segment: str, frame: str | int) -> Path | None:
        return None

    def texture_path(self, segment: str, frame: str | int) -> Path | None:
        return None

    def parts_path(self) -> Path | None:
        """The file of named vertex parts of the tracked meshes (see :meth:`parts`)."""
        return None

    def _parse_mesh_vertices(self, path: Path) -> np.ndarray:
        raise NotImplementedError

    def _parse_mesh_topology(self, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                        int]:
        raise NotImplementedError

    def _parse_head_pose(self, path: Path) -> np.ndarray:
        raise NotImplementedError

    # ---------------------------------------------------------------- basics
    @property
    def camera_ids(self) -> list[str]:
        return list(self.cameras)

    def camera(self, cam: str) -> Camera:
        try:
            return self.cameras[cam]
        except KeyError:
            raise CaptureError(f"camera {cam!r}", f"not in capture {self.root}") from None

    def frames(self) -> Iterator[tuple[str, str]]:
        """Iterate ``(segment, frame)`` over all segments in order."""
        for seg, frames in self.segments.items():
            for f in frames:
                yield seg, f

    @property
    def num_frames(self) -> int:
        return sum(len(f) for f in self.segments.values())

    def _check_frame(self, segment: str, frame: str | int) -> str:
        if segment not in self.segments:
            raise CaptureError(f"segment {segment!r}", f"not in capture {self.root}")
        f = frame_id(frame)
        if f not in self._frame_sets[segment]:
            raise CaptureError(f"segment {segment!r} frame {f!r}", f"not in capture {self.root}")
        return f

    def _listing(self, folder: Path) -> frozenset[str]:
        names = self._listings.get(folder)
        if names is None:
            try:
                names = frozenset(e.name for e in os.scandir(folder) if not e.is_dir())
            except (FileNotFoundError, NotADirectoryError):
                names = frozenset()
            self._listings[folder] = names
        return names

    def has_file(self, path: Path | None) -> bool:
        """Whether ``path`` (as a layout hook returns it, or None) is an existing file,
        according to the cached directory listing of its folder."""
        return path is not None and path.name in self._listing(path.parent)

    # ---------------------------------------------------------------- cache
    def _cached(self, key: tuple, load):
        if self.cache_size > 0:
            with self._lock:
                hit = self._cache.get(key)
                if hit is not None:
                    self._cache.move_to_end(key)
                    return hit.copy()
        value = load()
        if self.cache_size > 0:
            with self._lock:
                self._cache[key] = value
                self._cache.move_to_end(key)
                while len(self._cache) > self.cache_size:
                    self._cache.popitem(last=False)
            return value.copy()
        return value

    def clear_cache(self) -> None:
        """Drop decoded images and directory listings."""
        with self._lock:
            self._cache.clear()
        self._listings.clear()

    # ---------------------------------------------------------------- per-view data
    def has_image(self, segment: str, frame: str | int, cam: str) -> bool:
        f = self._check_frame(segment, frame)
        self.camera(cam)
        return self.has_file(self.image_path(segment, f, cam))

    def image(self, segment: str, frame: str | int, cam: str) -> np.ndarray:
        """(H, W, 3) float32 linear RGB of camera ``cam`` at (segment, frame); CaptureError
        if missing, unreadable or not the camera's size."""
        f = self._check_frame(segment, frame)
        camera = self.camera(cam)
        path = self.image_path(segment, f, cam)
        if path is None:
            raise CaptureError(f"{segment}/{f}/{cam}", f"no image in capture {self.root}")
        return self._cached(("image", segment, f, cam),
                            lambda: read_image(path, expect_size=camera.size)[:, :, :3].copy())

    def mask(self, segment: str, frame: str | int, cam: str) -> np.ndarray | None:
        """(H, W) float32 in [0, 1], or None where the capture has no mask for this view."""
        f = self._check_frame(segment, frame)
        camera = self.camera(cam)
        path = self.mask_path(segment, f, cam)
        if not self.has_file(path):
            return None
        return self._cached(("mask", segment, f, cam),
                            lambda: read_mask(path, expect_size=camera.size))

    def background(self, cam: str) -> np.ndarray | None:
        """(H, W, 3) float32 linear RGB background plate of ``cam``, or None."""
        camera = self.camera(cam)
        path = self.background_path(cam)
        if not self.has_file(path):
            return None
        return self._cached(("background", cam),
                            lambda: read_image(path, expect_size=camera.size)[:, :, :3].copy())

    # ---------------------------------------------------------------- per-frame data
    def mesh_topology(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(faces (F, 3) int32, uvs (T, 2) float32, face_uvs (F, 3) int32)`` shared by all
        tracked meshes, read once from the first tracked mesh; None if there is none.
        ``uvs`` is (0, 2) and ``face_uvs`` (0, 3) when that mesh has no texture coordinates."""
        if not self._topology_done:
            for seg, f in self.frames():
                path = self.topology_path(seg, f)
                if self.has_file(path):
                    faces, uvs, face_uvs, nverts = self._parse_mesh_topology(path)
                    self._topology = (faces, uvs, face_uvs)
                    self._topology_info = (path, nverts)
                    break
            self._topology_done = True
        if self._topology is None:
            return None
        return tuple(a.copy() for a in self._topology)

    def has_tracked_mesh(self, segment: str, frame: str | int) -> bool:
        return self.has_file(self.mesh_path(segment, self._check_frame(segment, frame)))

    def tracked_mesh(self, segment: str, frame: str | int, check_topology: bool = False
                     ) -> np.ndarray | None:
        """(V, 3) float32 vertices in HEAD-LOCAL coordinates (mm), or None where missing.
        Raises CaptureError if V differs from the topology's vertex count; with
        ``check_topology`` the file's faces and texture coordinates are read too (slower) and
        must be those of :meth:`mesh_topology`."""
        f = self._check_frame(segment, frame)
        path = self.mesh_path(segment, f)
        if not self.has_file(path):
            return None
        verts = self._parse_mesh_vertices(path)
        if self.mesh_topology() is None:
            raise CaptureError(path, "no tracked mesh holds the topology (faces and texture "
                                     "coordinates): the capture has vertices only")
        first, nverts = self._topology_info
        if verts.shape[0] != nverts:
            raise CaptureError(path, f"mesh has {verts.shape[0]} vertices, the topology "
                                     f"(from {first}) has {nverts}")
        topo_path = self.topology_path(segment, f)
        if check_topology and topo_path != first and self.has_file(topo_path):
            faces, uvs, face_uvs, _ = self._parse_mesh_topology(topo_path)
            for name, mine, shared in zip(("faces", "texture coordinates", "face uv indices"),
                                          (faces, uvs, face_uvs), self._topology):
                if mine.shape != shared.shape:
                    raise CaptureError(topo_path, f"{len(mine)} {name}, the topology (from "
                                                  f"{first}) has {len(shared)}")
                if not np.array_equal(mine, shared):
                    k = int(np.argwhere(mine != shared)[0][0])
                    raise CaptureError(topo_path, f"{name} differ from the topology (from "
                                                  f"{first}), first at index {k} (0-based): "
                                                  f"{mine[k].tolist()} vs {shared[k].tolist()}")
        return verts

    def parts(self) -> dict[str, np.ndarray]:
        """Named vertex parts of the tracked meshes: part name -> (N,) int64 vertex indices,
        from :meth:`parts_path` (Multiface: ``tracked_mesh/parts.json``, a JSON object of
        name -> list of vertex indices); ``{}`` where the capture has none. Raises
        CaptureError naming the file and the part for a name that is not a non-empty string,
        indices that are not integers or lie outside ``[0, V)`` (V: the tracked meshes'
        vertex count)."""
        path = self.parts_path()
        if path is None or not path.is_file():
            return {}
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CaptureError(path, f"cannot read JSON ({exc})") from None
        if not isinstance(data, dict):
            raise CaptureError(path, "must be a JSON object of part name -> list of vertex "
                                     f"indices, got {type(data).__name__}")
        nverts = None
        if self.mesh_topology() is not None:
            nverts = self._topology_info[1]
        parts: dict[str, np.ndarray] = {}
        for name, idx in data.items():
            if not isinstance(name, str) or not name.strip():
                raise CaptureError(path, f"part name {name!r} must be a non-empty string")
            if not isinstance(idx, list) or not all(
                    isinstance(i, int) and not isinstance(i, bool) for i in idx):
                bad = idx if not isinstance(idx, list) else next(
                    i for i in idx if not isinstance(i, int) or isinstance(i, bool))
                raise CaptureError(path, f"part {name!r}: vertex indices must be a list of "
                                         f"integers, got {str(bad)[:40]!r}")
            arr = np.array(idx, dtype=np.int64)
            out = (arr < 0) | (arr >= nverts) if nverts is not None else arr < 0
            if out.any():
                k = int(np.argmax(out))
                bound = f"[0, {nverts})" if nverts is not None else ">= 0"
                raise CaptureError(path, f"part {name!r}: vertex index {int(arr[k])} (entry {k}) "
                                         f"out of range {bound}"
                                         + (f", the tracked meshes have {nverts} vertices"
                                            if nverts is not None else ""))
            parts[name] = arr
        return parts

    def head_pose(self, segment: str, frame: str | int) -> np.ndarray | None:
        """(3, 4) float64 ``[R | t]`` with ``x_world = R @ x_head + t``, or None."""
        f = self._check_frame(segment, frame)
        path = self.head_pose_path(segment, f)
        if not self.has_file(path):
            return None
        return self._parse_head_pose(path)

    def has_texture(self, segment: str, frame: str | int) -> bool:
        """Whether :meth:`texture` has a texture for the frame."""
        return self.has_file(self.texture_path(segment, self._check_frame(segment, frame)))

    def texture(self, segment: str, frame: str | int) -> np.ndarray | None:
        """(S, S, 3) float32 linear RGB view-averaged unwrapped UV texture, or None. Rows are as
        stored in the file (row 0 = top of the PNG)."""
        f = self._check_frame(segment, frame)
        path = self.texture_path(segment, f)
        if not self.has_file(path):
            return None
        return self._cached(("texture", segment, f),
                            lambda: read_image(path)[:, :, :3].copy())

    def camera_in_head(self, segment: str, frame: str | int, cam: str) -> Camera:
        """Camera ``cam`` expressed in head-local coordinates at (segment, frame) (the camera
        itself where the frame has no head pose)."""
        pose = self.head_pose(segment, frame)
        camera = self.camera(cam)
        return camera if pose is None else camera.with_pose(pose)

    # ---------------------------------------------------------------- reports
    def _counts(self, path_of) -> tuple[int, int]:
        present = total = 0
        for seg, f in self.frames():
            for cam in self.cameras:
                if not self.expects_view(seg, f, cam):
                    continue
                total += 1
                present += self.has_file(path_of(seg, f, cam))
        return present, total - present

    def _frame_counts(self, path_of) -> tuple[int, int]:
        present = sum(self.has_file(path_of(seg, f)) for seg, f in self.frames())
        return present, self.num_frames - present

    def summary(self) -> dict:
        """Cameras, segments, frames, resolutions and present / missing counts (no decoding)."""
        resolutions: dict[str, int] = {}
        for cam in self.cameras.values():
            key = f"{cam.width}x{cam.height}"
            resolutions[key] = resolutions.get(key, 0) + 1
        img = self._counts(self.image_path)
        msk = self._counts(self.mask_path)
        bg = sum(self.has_file(self.background_path(c)) for c in self.cameras)
        mesh = self._frame_counts(self.mesh_path)
        pose = self._frame_counts(self.head_pose_path)
        tex_present = sum(self.has_texture(seg, f) for seg, f in self.frames())
        tex = (tex_present, self.num_frames - tex_present)
        return {
            "format": self.format,
            "root": str(self.root),
            "num_cameras": len(self.cameras),
            "camera_ids": self.camera_ids,
            "segments": {s: len(f) for s, f in self.segments.items()},
            "num_frames": self.num_frames,
            "resolutions": resolutions,
            "images": {"present": img[0], "missing": img[1]},
            "masks": {"present": msk[0], "missing": msk[1]},
            "backgrounds": {"present": bg, "missing": len(self.cameras) - bg},
            "tracked_meshes": {"present": mesh[0], "missing": mesh[1]},
            "head_poses": {"present": pose[0], "missing": pose[1]},
            "textures": {"present": tex[0], "missing": tex[1]},
            "manifest": bool(self.manifest),
        }

    def _extra_problems(self) -> list[str]:
        return []

    def validate(self, check_images: bool = False) -> list[str]:
        """Problems found, one line each (empty list: none). Without ``check_images`` only
        presence is checked; with it every image, mask, background, texture, tracked mesh
        (faces and uvs included, against :meth:`mesh_topology`), head pose and the parts
        file (:meth:`parts`) is read (slow on a full capture)."""
        problems = list(self._extra_problems())
        for seg, frames in self.segments.items():
            for cam in self.cameras:
                missing = [f for f in frames if self.expects_view(seg, f, cam)
                           and not self.has_file(self.image_path(seg, f, cam))]
                if missing:
                    expected = sum(self.expects_view(seg, f, cam) for f in frames)
                    problems.append(f"segment {seg!r} camera {cam!r}: {len(missing)} of "
                                    f"{expected} images missing (first: "
                                    f"{self.image_path(seg, missing[0], cam) or missing[0]})")
            no_view = [f for f in frames
                       if not any(self.has_file(self.image_path(seg, f, c)) for c in self.cameras)]
            if no_view:
                problems.append(f"segment {seg!r}: {len(no_view)} frames have no image in any "
                                f"camera (first: {no_view[0]})")
        s = self.summary()
        for key, label in (("masks", "masks"), ("tracked_meshes", "tracked meshes"),
                           ("head_poses", "head poses"), ("textures", "textures")):
            if s[key]["present"] and s[key]["missing"]:
                problems.append(f"{label}: {s[key]['missing']} missing, {s[key]['present']} "
                                f"present")
        for seg, f in self.frames():
            if (self.has_file(self.mesh_path(seg, f))
                    and self.head_pose_path(seg, f) is not None
                    and not self.has_file(self.head_pose_path(seg, f))):
                problems.append(f"segment {seg!r} frame {f!r}: tracked mesh without head pose")
        if check_images:
            problems.extend(self._deep_check())
        return problems

    def _deep_check(self) -> list[str]:
        problems = []

        def attempt(fn, *args):
            try:
                fn(*args)
            except CaptureError as exc:
                if str(exc) not in problems:  # e.g. a broken topology mesh, once
                    problems.append(str(exc))

        for seg, f in self.frames():
            for cam, camera in self.cameras.items():
                p = self.image_path(seg, f, cam)
                if self.has_file(p):
                    attempt(read_image, p, camera.size)
                p = self.mask_path(seg, f, cam)
                if self.has_file(p):
                    attempt(read_mask, p, camera.size)
            attempt(self.tracked_mesh, seg, f, True)
            attempt(self.head_pose, seg, f)
            p = self.texture_path(seg, f)
            if self.has_file(p):
                attempt(read_image, p)
        attempt(self.parts)
        for cam, camera in self.cameras.items():
            p = self.background_path(cam)
            if self.has_file(p):
                attempt(read_image, p, camera.size)
        return problems


def read_manifest(path: Path) -> dict:
    """Contents of a ``manifest.json`` (a JSON object), ``{}`` if the file does not exist."""
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaptureError(path, f"cannot read manifest ({exc})") from None
    if not isinstance(data, dict):
        raise CaptureError(path, "manifest must be a JSON object")
    return data
