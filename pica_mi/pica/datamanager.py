"""What feeds PiCA: per-frame encoder inputs (unwrapped texture, position map of the tracked
mesh), per-view targets (image, mask, camera), and the split of cameras and segments."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional as F

from pica_mi.capture.errors import CaptureError
from pica_mi.pica.uvmaps import PositionMapper


@dataclass
class FrameInputs:
    """Encoder inputs and geometry of one frame (head-local, millimetres)."""

    segment: str
    frame: str
    texture: torch.Tensor       # (3, T, T) linear RGB, row 0 = v = 1
    position_map: torch.Tensor  # (3, w, w) mm
    vertices: torch.Tensor      # (V, 3) tracked mesh, mm
    pose: np.ndarray            # (3, 4) head -> world

    def to(self, device) -> FrameInputs:
        """The same frame with its tensors on ``device``."""
        return FrameInputs(self.segment, self.frame, self.texture.to(device),
                           self.position_map.to(device), self.vertices.to(device), self.pose)


@dataclass
class View:
    frame: FrameInputs
    camera_id: str
    image: torch.Tensor         # (H, W, 3) linear RGB
    mask: torch.Tensor          # (H, W) foreground

    def to(self, device) -> View:
        """The same view with its tensors on ``device`` (the data manager keeps them on the
        CPU; a step moves its batch once)."""
        return View(self.frame.to(device), self.camera_id, self.image.to(device),
                    self.mask.to(device))


def region_weights_from_parts(parts: dict, n_vertices: int, high: float, low: float) -> np.ndarray:
    """diag(W_L): ``high`` on hair and mouth vertices, ``low`` elsewhere (uniform ``low`` when
    the capture carries no part labels)."""
    w = np.full(n_vertices, low, np.float32)
    for name in ("hair", "mouth"):
        if name in parts:
            w[np.asarray(parts[name], dtype=np.int64)] = high
    return w


class PiCADataManager:
    """Serves training and evaluation views of one capture.

    ``capture`` a :class:`pica_mi.capture.Capture` with tracked meshes and unwrapped textures
    for every frame; ``splits`` a :class:`pica_mi.train.Splits`.
    """

    def __init__(self, capture, splits, position_map_size: int, texture_size: int):
        self.capture = capture
        self.splits = splits
        topo = capture.mesh_topology()
        if topo is None:
            raise CaptureError(capture.root, "PiCA needs tracked meshes (tracked_mesh/...)")
        self.faces, self.uvs, self.face_uvs = topo
        first = next(iter(capture.frames()))
        self.n_vertices = len(capture.tracked_mesh(*first))
        self.mapper = PositionMapper(self.faces, self.uvs, self.face_uvs, self.n_vertices,
                                     position_map_size)
        self.texture_size = texture_size
        self._frames: dict[tuple[str, str], FrameInputs] = {}
        self._views: dict[tuple[str, str, str], View] = {}
        self._backgrounds: dict[str, torch.Tensor] = {}
        self.parts = capture.parts()  # validated: CaptureError naming parts.json and the part
        self.neutral = self._neutral_mesh()

    # ------------------------------------------------------------------ frames
    def frame(self, segment: str, frame: str) -> FrameInputs:
        key = (segment, frame)
        if key not in self._frames:
            cap = self.capture
            verts = cap.tracked_mesh(segment, frame)
            tex = cap.texture(segment, frame)
            if verts is None or tex is None:
                raise CaptureError(cap.root, f"{segment}/{frame}: PiCA needs the tracked mesh "
                                             "and the unwrapped texture of every frame")
            pose = cap.head_pose(segment, frame)
            pose = np.hstack([np.eye(3), np.zeros((3, 1))]) if pose is None else pose
            t = torch.tensor(tex, dtype=torch.float32).permute(2, 0, 1)[None]
            if t.shape[-1] != self.texture_size:
                t = F.interpolate(t, size=(self.texture_size,) * 2, mode="bilinear",
                                  antialias=True, align_corners=False)
            pm = self.mapper.position_map(verts)
            self._frames[key] = FrameInputs(
                segment, frame, t[0].contiguous(),
                torch.tensor(pm, dtype=torch.float32).permute(2, 0, 1).contiguous(),
                torch.tensor(verts, dtype=torch.float32), np.asarray(pose, np.float64))
        return self._frames[key]

    def background(self, camera_id: str) -> torch.Tensor:
        """(H, W, 3) linear RGB background plate of a camera (CaptureError when missing)."""
        if camera_id not in self._backgrounds:
            plate = self.capture.background(camera_id)
            if plate is None:
                raise CaptureError(self.capture.root, f"camera {camera_id} has no background "
                                   "plate (backgrounds/<camera>.png); fit with background "
                                   "'black' instead")
            self._backgrounds[camera_id] = torch.tensor(plate[..., :3], dtype=torch.float32)
        return self._backgrounds[camera_id]

    def view(self, segment: str, frame: str, camera_id: str) -> View:
        key = (segment, frame, camera_id)
        if key not in self._views:
            cap = self.capture
            image = cap.image(segment, frame, camera_id)
            mask = cap.mask(segment, frame, camera_id)
            if mask is None:
                mask = np.ones(image.shape[:2], np.float32)
            self._views[key] = View(self.frame(segment, frame), camera_id,
                                    torch.tensor(image[..., :3], dtype=torch.float32),
                                    torch.tensor(mask, dtype=torch.float32))
        return self._views[key]

    def _neutral_mesh(self) -> np.ndarray:
        """(V, 3) mean tracked mesh of the neutral segment (of all training frames if none)."""
        segs = [s for s in self.splits.train_segments if "neutral" in s.lower()] or \
            list(self.splits.train_segments)
        verts = [self.capture.tracked_mesh(s, f) for s in segs for f in self.capture.segments[s]]
        return np.mean(np.stack(verts), 0)

    # ------------------------------------------------------------------ sampling
    def views_of(self, split: str) -> list[tuple[str, str, str]]:
        cams, segs = self.splits.for_split(split)
        return [(s, f, c) for s in segs for f in self.capture.segments[s] for c in cams
                if self.capture.has_image(s, f, c)]

    def sample(self, rng: np.random.Generator, n: int) -> list[View]:
        """``n`` random training views (frames and cameras drawn independently)."""
        cams, segs = self.splits.for_split("train")
        out = []
        for _ in range(n):
            s = segs[rng.integers(len(segs))]
            frames = self.capture.segments[s]
            f = frames[rng.integers(len(frames))]
            c = cams[rng.integers(len(cams))]
            out.append(self.view(s, f, c))
        return out

    def training_frames(self) -> list[FrameInputs]:
        _, segs = self.splits.for_split("train")
        return [self.frame(s, f) for s in segs for f in self.capture.segments[s]]
