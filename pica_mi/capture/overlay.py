"""A capture whose masks come from another one: :class:`MasksFrom`.

``pica-mi eval RUN --masks-from DIR`` scores a run fitted on a capture whose masks were
estimated (``pica-mi prepare``) against the true masks of the same views, while everything
else the run sees (images, plates, cameras, meshes) stays its own.
"""
from __future__ import annotations

from pica_mi.capture.errors import CaptureError


class MasksFrom:
    """``capture`` with :meth:`mask` read from ``masks`` (another capture of the same cameras,
    image sizes and frames; CaptureError otherwise). Everything else is ``capture``'s."""

    def __init__(self, capture, masks):
        if sorted(capture.cameras) != sorted(masks.cameras):
            raise CaptureError(masks.root, f"--masks-from: its cameras differ from those of "
                                           f"{capture.root}")
        for cid, cam in capture.cameras.items():
            if masks.cameras[cid].size != cam.size:
                raise CaptureError(masks.root, f"--masks-from: camera {cid} is "
                                               f"{masks.cameras[cid].width}x"
                                               f"{masks.cameras[cid].height}, "
                                               f"{capture.root}'s is {cam.width}x{cam.height}")
        missing = [(s, f) for s, f in capture.frames() if f not in masks.segments.get(s, ())]
        if missing:
            raise CaptureError(masks.root, f"--masks-from: has no segment {missing[0][0]!r} "
                                           f"frame {missing[0][1]!r}")
        self._capture, self._masks = capture, masks

    def mask(self, segment, frame, cam):
        return self._masks.mask(segment, frame, cam)

    def __getattr__(self, name):
        if name in ("_capture", "_masks"):
            raise AttributeError(name)
        return getattr(self._capture, name)

    def __repr__(self) -> str:
        return f"MasksFrom({self._capture!r}, masks={self._masks.root})"
