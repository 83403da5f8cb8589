"""``pica-mi render RUN`` of an HFA-GP run: one frame of the video (``--segment``, ``--frame``;
default the first held-out frame), driven by the run's first driver, on an orbit about the
head (``--orbit N``: a turntable, GIF / MP4 with ``--formats``) or at the capture's cameras
(``--camera``, default the video's camera and every off-view camera that sees the frame)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pica_mi.render.outputs import parse_formats, write_outputs


def render_run(args, run_dir) -> int:
    from tqdm.auto import tqdm

    import pica_mi
    from pica_mi.capture.errors import CaptureError
    from pica_mi.hfagp.datamanager import Frame, frames_of
    from pica_mi.hfagp.run import open_run
    from pica_mi.render.preview import orbit_cameras

    formats = parse_formats(args.formats)
    pica_mi.set_variant(args.variant)
    method = open_run(run_dir, video_dir=args.capture)
    d = method.data
    if args.segment is not None:
        frames = frames_of(d, args.segment)
    else:
        frames = d.heldout_frames or d.train_frames
    fr = frames[0]
    if args.frame is not None:
        match = [f for f in frames if f.frame == str(args.frame)]
        if not match:
            raise CaptureError(d.root, f"segment {fr.segment!r} has no frame {args.frame!r}")
        fr = match[0]
    pose = d.head_pose(fr)
    if args.orbit:
        like = d.camera.scaled(args.size / d.camera.width) if args.size else d.camera
        radius = float(np.linalg.norm(d.camera.center - pose[:, 3]))
        targets = orbit_cameras(args.orbit, like, radius, center=pose[:, 3])
    else:
        ids = args.camera or [d.camera_id] + [c for c in d.offview_cameras
                                              if d.capture.expects_view(fr.segment, fr.frame, c)]
        unknown = [c for c in ids if c not in d.capture.cameras]
        if unknown:
            raise CaptureError(d.root, f"unknown camera id(s) {unknown}")
        targets = [d.capture.camera(c) for c in ids]
    gen = method.model.generator
    rgbs = []
    with torch.no_grad():
        ws = method.driver_ws(method.cfg.drivers[0], Frame(fr.segment, fr.frame))
        for cam in tqdm(targets, desc=f"render {fr.segment}/{fr.frame}", unit="view",
                        disable=args.quiet):
            rgbs.append(gen.synthesize(ws, cam, pose)["rgb"].cpu().numpy())
    out = Path(args.out)
    written = write_outputs(out, [c.id for c in targets], rgbs, formats,
                            "orbit" if args.orbit else "views", args.fps)
    print(f"rendered {len(targets)} view(s) of {fr.segment}/{fr.frame} -> {out} "
          f"({len(written)} files)")
    return 0
