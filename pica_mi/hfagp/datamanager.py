"""One monocular video as HFA-GP reads it: a capture in the talking-head layout
(``synth --preset talking-head``, or ``pica-mi track VIDEO`` of a real one).

* **The camera**: the one camera that sees every frame (the manifest's ``camera_frames``
  lists the off-view cameras, which see only some); with several such, the first by id.
* **Clips**: the manifest's ``clips.<segment>.split`` says which are trained on (``train``)
  and which are held out (``test``); a capture without clips (a single tracked clip) holds
  out the last :data:`HOLDOUT_FRACTION` of every segment's frames.
* **Driver inputs** of a frame: its image at the camera, area-downsampled to the RGB
  encoder's size, in sRGB scaled to [-1, 1] (``rgb``, (3, S, S)); its expression
  coefficients (``3dmm``, (E,), the manifest's ``frames.<segment>.<frame>.expression``, in
  the order of :attr:`MonocularData.coefficient_names`, absent names 0); the log-mel windows
  of the W frames centred on it (``audio``, (W, T, M), :func:`pica_mi.capture.audio.
  frame_features` of the clip's audio, the clip's ends repeated).
* **Splits**: ``train`` (training frames at the camera), ``heldout-frames`` (held-out frames at
  the camera), ``off-view`` (held-out frames at the other cameras, where the capture has
  them).
"""
from __future__ import annotations

from dataclasses import dataclass
import numpy as np
import torch

from pica_mi.capture.errors import CaptureError

__all__ = ["MonocularData", "HOLDOUT_FRACTION", "Frame"]

HOLDOUT_FRACTION = 0.1


@dataclass(frozen=True)
class Frame:
    segment: str
    frame: str


def _srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


class MonocularData:
    """Args: ``root`` the capture; ``encoder_size`` S of the RGB driver's input; ``audio_window``
    W frames of the audio driver; ``coefficient_names`` the 3DMM driver's order (a fitted
    run's; default: every name in the manifest's frames, sorted); ``camera`` the video's
    camera (default: module docstring)."""

    def __init__(self, root, encoder_size: int = 128, audio_window: int = 8,
                 coefficient_names: list[str] | None = None, camera: str | None = None):
        from pica_mi.capture import Capture

        self.capture = Capture.open(root)
        self.root = self.capture.root
        self.encoder_size, self.audio_window = int(encoder_size), int(audio_window)
        cap, manifest = self.capture, self.capture.manifest
        only_some = set(manifest.get("camera_frames") or {})
        if camera is None:
            full = [c for c in sorted(cap.camera_ids) if c not in only_some]
            if not full:
                raise CaptureError(self.root, "no camera sees every frame: a monocular video "
                                              "needs one")
            camera = full[0]
        elif camera not in cap.cameras:
            raise CaptureError(self.root, f"no camera {camera!r} (cameras: "
                                          f"{', '.join(sorted(cap.camera_ids))})")
        self.camera_id = camera
        self.camera = cap.camera(camera)
        self.offview_cameras = sorted(c for c in only_some if c != camera)
        clips = manifest.get("clips") if isinstance(manifest.get("clips"), dict) else {}
        self.train_frames: list[Frame] = []
        self.heldout_frames: list[Frame] = []
        for seg, frames in cap.segments.items():
            split = (clips.get(seg) or {}).get("split") if clips else None
            frames = list(frames)
            if split == "train":
                self.train_frames += [Frame(seg, f) for f in frames]
            elif split == "test":
                self.heldout_frames += [Frame(seg, f) for f in frames]
            else:
                n_out = max(1, int(round(HOLDOUT_FRACTION * len(frames)))) if len(frames) > 1 \
                    else 0
                self.train_frames += [Frame(seg, f) for f in frames[:len(frames) - n_out]]
                self.heldout_frames += [Frame(seg, f) for f in frames[len(frames) - n_out:]]
        if not self.train_frames:
            raise CaptureError(self.root, "no training frames (every clip is held out)")
        self.reference_frame = self.train_frames[0]
        self.fps = float(manifest.get("fps", 25.0))
        table = manifest.get("frames") if isinstance(manifest.get("frames"), dict) else {}
        self._coefficients = {}
        names = set()
        for seg, per_frame in table.items():
            for f, rec in (per_frame or {}).items():
                expr = rec.get("expression") if isinstance(rec, dict) else None
                if isinstance(expr, dict):
                    self._coefficients[(seg, str(f))] = expr
                    names.update(expr)
        self.coefficient_names = list(coefficient_names) if coefficient_names is not None \
            else sorted(names)
        self._rgb: dict = {}
        self._audio: dict = {}
        self._index = {seg: {f: k for k, f in enumerate(frames)}
                       for seg, frames in cap.segments.items()}

    # ------------------------------------------------------------------ targets
    def image(self, fr: Frame, cam: str | None = None) -> torch.Tensor:
        """(H, W, 3) float32 linear RGB."""
        return torch.from_numpy(self.capture.image(fr.segment, fr.frame, cam or self.camera_id))

    def mask(self, fr: Frame, cam: str | None = None) -> np.ndarray | None:
        return self.capture.mask(fr.segment, fr.frame, cam or self.camera_id)

    def background(self, cam: str | None = None) -> torch.Tensor:
        """(H, W, 3) the camera's background plate (black without one)."""
        cam = cam or self.camera_id
        bg = self.capture.background(cam)
        c = self.capture.camera(cam)
        return torch.zeros(c.height, c.width, 3) if bg is None else torch.from_numpy(bg)

    def head_pose(self, fr: Frame) -> np.ndarray:
        pose = self.capture.head_pose(fr.segment, fr.frame)
        if pose is None:
            raise CaptureError(self.root, f"frame {fr.segment}/{fr.frame} has no head pose "
                                          "(tracked_mesh/<segment>/<frame>_transform.txt)")
        return pose

    def head_box(self, fr: Frame, margin: float = 0.1) -> tuple[int, int, int, int] | None:
        """``(x0, y0, x1, y1)`` pixel box around the frame's head mask at the camera (``margin``
        of its size added each side), or None without a mask."""
        m = self.mask(fr)
        if m is None or not (m > 0.5).any():
            return None
        ys, xs = np.nonzero(m > 0.5)
        H, W = m.shape
        pad_x, pad_y = margin * (xs.max() - xs.min() + 1), margin * (ys.max() - ys.min() + 1)
        return (max(0, int(xs.min() - pad_x)), max(0, int(ys.min() - pad_y)),
                min(W, int(xs.max() + pad_x) + 1), min(H, int(ys.max() + pad_y) + 1))

    # ------------------------------------------------------------------ driver inputs
    def rgb_input(self, fr: Frame, image: np.ndarray | None = None) -> torch.Tensor:
        """(3, S, S) the RGB driver's input: the frame at the camera (or ``image``, (H, W, 3)
        linear RGB), area-downsampled, sRGB in [-1, 1]."""
        key = (fr.segment, fr.frame)
        if image is None and key in self._rgb:
            return self._rgb[key]
        img = np.asarray(image if image is not None else self.capture.image(
            fr.segment, fr.frame, self.camera_id), np.float32)
        x = torch.from_numpy(_srgb(img).astype(np.float32)).permute(2, 0, 1)[None]
        S = self.encoder_size
        x = torch.nn.functional.interpolate(x, size=(S, S), mode="area")[0] * 2.0 - 1.0
        if image is None:
            self._rgb[key] = x
        return x

    @property
    def has_coefficients(self) -> bool:
        """Whether any frame carries expression coefficients."""
        return bool(self._coefficients)

    def weight(self, fr: Frame, name: str) -> float:
        """One expression coefficient of ``fr`` by name (0 where the frame has none)."""
        return float((self._coefficients.get((fr.segment, fr.frame)) or {}).get(name, 0.0))

    def coefficients(self, fr: Frame) -> torch.Tensor:
        """(E,) the frame's expression coefficients."""
        expr = self._coefficients.get((fr.segment, fr.frame))
        if expr is None:
            raise CaptureError(self.root / "manifest.json", f"frame {fr.segment}/{fr.frame} "
                               "has no expression coefficients (the 3DMM driver needs them)")
        return torch.tensor([float(expr.get(n, 0.0)) for n in self.coefficient_names])

    def clip_features(self, segment: str) -> np.ndarray:
        """(F, T, M) log-mel windows of every frame of ``segment``."""
        if segment not in self._audio:
            from pica_mi.capture.audio import clip_audio, frame_features

            samples, rate = clip_audio(self.root, segment)
            self._audio[segment] = frame_features(samples, rate, len(self.capture.segments[segment]),
                                                  self.fps)
        return self._audio[segment]

    def audio_input(self, fr: Frame, features: np.ndarray | None = None) -> torch.Tensor:
        """(W, T, M) the windows of the W frames centred on ``fr`` (``features``: another
        clip's :meth:`clip_features`, ``fr.frame`` then its frame index)."""
        feats = self.clip_features(fr.segment) if features is None else features
        i = self._index[fr.segment][fr.frame] if features is None else int(fr.frame)
        W = self.audio_window
        idx = np.clip(np.arange(i - W // 2, i - W // 2 + W), 0, len(feats) - 1)
        return torch.from_numpy(np.ascontiguousarray(feats[idx]))

    def driver_input(self, driver: str, fr: Frame) -> torch.Tensor:
        if driver == "rgb":
            return self.rgb_input(fr)
        if driver == "3dmm":
            return self.coefficients(fr)
        if driver == "audio":
            return self.audio_input(fr)
        raise ValueError(f"unknown driver {driver!r}")

    def check_driver(self, driver: str) -> None:
        """CaptureError, in one line, when the video cannot feed ``driver``."""
        fr = self.train_frames[0]
        if driver == "3dmm":
            if not self.coefficient_names:
                raise CaptureError(self.root / "manifest.json", "the frames carry no expression "
                                   "coefficients: the 3DMM driver needs them")
            self.coefficients(fr)
        elif driver == "audio":
            self.clip_features(fr.segment)

    # ------------------------------------------------------------------ how far a frame strays
    def extremity(self, frames: list[Frame]) -> np.ndarray:
        """(N,) how far each of ``frames`` strays from a neutral, frontal frame, as a share in
        [0, 1] among them: the mean of two percentile ranks, the expression coefficients' L2
        norm (left out when the video has none) and the head's rotation angle from the first
        training frame's (:attr:`reference_frame`). 0 the mildest, 1 the most extreme."""
        from scipy.stats import rankdata

        ref = self.head_pose(self.reference_frame)[:, :3]
        angles = []
        for fr in frames:
            R = self.head_pose(fr)[:, :3] @ ref.T
            angles.append(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
        ranks = [rankdata(angles) / len(frames)]
        if self._coefficients:
            norms = [np.linalg.norm(list((self._coefficients.get((f.segment, f.frame)) or {})
                                         .values()) or [0.0]) for f in frames]
            ranks.append(rankdata(norms) / len(frames))
        return np.mean(ranks, axis=0)

    def keep_mildest(self, n: int) -> None:
        """Train on the ``n`` mildest training frames only (:meth:`extremity`), in video
        order."""
        if n >= len(self.train_frames):
            return
        order = np.argsort(self.extremity(self.train_frames), kind="stable")[:n]
        self.train_frames = [self.train_frames[i] for i in sorted(order)]

    # ------------------------------------------------------------------ evaluation views
    def offview_items(self) -> list[tuple[Frame, str]]:
        """(held-out frame, camera) of every off-view image the capture has."""
        return [(fr, cam) for fr in self.heldout_frames for cam in self.offview_cameras
                if self.capture.expects_view(fr.segment, fr.frame, cam)
                and self.capture.has_image(fr.segment, fr.frame, cam)]

    def sample_pixels(self, rng: np.random.Generator, fr: Frame, grid: int) -> np.ndarray:
        """(grid^2,) flat pixel indices: one random pixel per cell of a grid over the frame's
        head box (the whole image without a mask)."""
        W, H = self.camera.width, self.camera.height
        box = self.head_box(fr) or (0, 0, W, H)
        x0, y0, x1, y1 = box
        xs = np.linspace(x0, x1, grid + 1)
        ys = np.linspace(y0, y1, grid + 1)
        jx, jy = rng.random((grid, grid)), rng.random((grid, grid))
        X = np.minimum((xs[:-1][None, :] + jx * np.diff(xs)[None, :]).astype(int), W - 1)
        Y = np.minimum((ys[:-1][:, None] + jy * np.diff(ys)[:, None]).astype(int), H - 1)
        return (Y * W + X).ravel().astype(np.uint32)

    def describe(self) -> dict:
        return {"camera": self.camera_id, "offview_cameras": self.offview_cameras,
                "train_frames": len(self.train_frames),
                "heldout_frames": len(self.heldout_frames),
                "train_segments": sorted({f.segment for f in self.train_frames}),
                "heldout_segments": sorted({f.segment for f in self.heldout_frames}),
                "coefficient_names": self.coefficient_names, "fps": self.fps}


def frames_of(data: MonocularData, segment: str) -> list[Frame]:
    if segment not in data.capture.segments:
        raise CaptureError(data.root, f"no segment {segment!r} (segments: "
                                      f"{', '.join(data.capture.segments)})")
    return [Frame(segment, f) for f in data.capture.segments[segment]]
