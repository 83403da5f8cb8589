"""Rendering a fitted PiCA avatar: ``pica-mi render RUN``."""
from __future__ import annotations

from pica_mi.render.outputs import parse_formats, write_outputs


def frame_arg(text: str, capture):
    from pica_mi.capture.errors import CaptureError

    if "/" not in text:
        raise ValueError(f"'{text}': give frames as SEGMENT/FRAME")
    seg, frame = text.split("/", 1)
    if seg not in capture.segments or frame not in capture.segments[seg]:
        raise CaptureError(capture.root, f"no frame {text}")
    return seg, frame


def render_run(args, run_dir) -> int:
    """``pica-mi render RUN``: a PiCA avatar from capture cameras or an orbit, a latent
    interpolation (``--interpolate``), decoded meshes (``--mesh-out``)."""
    from pathlib import Path

    import numpy as np
    import torch

    import pica_mi
    from pica_mi.capture.errors import CaptureError
    from pica_mi.pica.run import open_run
    from pica_mi.render.preview import orbit_cameras

    formats = parse_formats(args.formats)
    pica_mi.set_variant(args.variant)
    method = open_run(run_dir, capture_dir=args.capture)
    cap = method.data.capture
    segment = args.segment or next(iter(cap.segments))
    if segment not in cap.segments:
        raise CaptureError(cap.root, f"no segment {segment!r}; it has {list(cap.segments)}")
    frame = args.frame if args.frame is not None else cap.segments[segment][0]
    frame_arg(f"{segment}/{frame}", cap)
    if args.orbit:
        like = cap.camera(method.data.splits.train_cameras[0])
        fr = method.data.frame(segment, frame)
        center = fr.pose[:, 3]
        radius = float(np.mean([np.linalg.norm(c.center - center) for c in cap.cameras.values()]))
        cameras = orbit_cameras(args.orbit, like, radius, center=center)
    else:
        ids = args.camera or [method.data.splits.heldout_cameras[0]]
        unknown = [c for c in ids if c not in cap.cameras]
        if unknown:
            raise CaptureError(cap.root / "KRT", f"unknown camera id(s) {unknown}")
        cameras = [cap.camera(c) for c in ids]
    keys = [(segment, frame)]
    if args.interpolate:
        keys = [frame_arg(a, cap) for a in args.interpolate]
    views = [method.data.view(s, f, method.data.splits.train_cameras[0]).to(method.device)
             for s, f in keys]
    with torch.no_grad():
        mean, _ = method.model.encode(torch.stack([v.frame.texture for v in views]),
                                      torch.stack([v.frame.position_map for v in views]))
    if args.interpolate:
        ts = np.linspace(0, 1, max(args.steps, 2))
        latents = [(1 - t) * mean[0] + t * mean[1] for t in ts]
        cams = [cameras[k % len(cameras)] for k in range(len(latents))]
        poses = [views[0].frame.pose] * len(latents)
        names = [f"interp{k:03d}" for k in range(len(latents))]
    else:
        latents = [mean[0]] * len(cameras)
        cams = cameras
        poses = [views[0].frame.pose] * len(cameras)
        names = [c.id for c in cameras]
    images, meshes = [], []
    from tqdm.auto import tqdm
    with torch.no_grad():
        for z, cam, pose in tqdm(list(zip(latents, cams, poses)), disable=args.quiet,
                                 desc="render", unit="view"):
            # the expression decoder is conditioned on this camera's direction
            R, t = pose[:, :3], pose[:, 3]
            d = R.T @ (cam.center - t)
            vdir = torch.tensor(d / np.linalg.norm(d), dtype=torch.float32,
                                device=method.device)[None]
            G, E = method.model.decode(z[None], vdir)
            verts = method.data.mapper.sample(G)[0]
            img = method.render_view(verts, E[0], pose, cam).cpu()
            a = img[..., 3:4].numpy()
            images.append(img[..., :3].numpy() + (1 - a) * 0.18)
            meshes.append(verts.cpu().numpy())
    out = Path(args.out)
    anim = "orbit" if args.orbit else ("interpolation" if args.interpolate else "views")
    written = write_outputs(out, names, images, formats, anim, args.fps)
    if args.mesh_out:
        from pica_mi.pica.export import export_meshes

        written += export_meshes(Path(args.mesh_out), names, meshes, method.data)
    print(f"wrote {len(written)} files to {out}" + (f" and {args.mesh_out}" if args.mesh_out else ""))
    return 0
