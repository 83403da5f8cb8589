"""Rendering a PVA avatar of the person in a few posed images: ``pica-mi render pva RUN``."""
from __future__ import annotations

from pica_mi.render.outputs import parse_formats, write_outputs


def read_head_pose(path):
    """A 3x4 ``[R|t]`` head pose from a text file (12 numbers); ValueError naming the file."""
    import numpy as np

    try:
        values = np.loadtxt(path, ndmin=1).ravel()
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a head pose ({str(exc).splitlines()[0]})") from None
    if values.size != 12 or not np.isfinite(values).all():
        raise ValueError(f"{path}: expected a 3x4 head pose (12 finite numbers), got "
                         f"{values.size} values")
    return values.reshape(3, 4)


def render_run(args, run_dir) -> int:
    """``pica-mi render pva RUN``: a PVA avatar of the person in the inputs, at rig cameras
    or an orbit; writes rgb, alpha and depth maps."""
    from pathlib import Path

    import numpy as np
    import torch
    from tqdm.auto import tqdm

    import pica_mi
    from pica_mi.capture.errors import CaptureError
    from pica_mi.capture.images import read_image
    from pica_mi.pva.datamanager import Sample
    from pica_mi.pva.run import open_run
    from pica_mi.render.preview import orbit_cameras

    formats = parse_formats(args.formats)
    pica_mi.set_variant(args.variant)
    method = open_run(run_dir, corpus_dir=args.corpus, progress=not args.quiet)
    d = method.data
    W, H = d.size
    if args.inputs:
        if not args.cameras or len(args.cameras) != len(args.inputs):
            raise ValueError(f"{len(args.inputs)} --inputs need as many --cameras ids, got "
                             f"{len(args.cameras or [])}")
        rig = d.cameras
        if args.krt:
            from pica_mi.capture.images import image_size
            from pica_mi.capture.multiface import read_krt

            rig = read_krt(args.krt, image_sizes={c: image_size(p) for c, p in
                                                  zip(args.cameras, args.inputs)})
        unknown = [c for c in args.cameras if c not in rig]
        if unknown:
            raise CaptureError(Path(args.krt) if args.krt else d.root, f"unknown camera id(s) "
                                                                        f"{unknown}")
        cond_cams = [rig[c] for c in args.cameras]
        imgs = []
        for path, cam in zip(args.inputs, cond_cams):
            img = read_image(path, expect_size=(cam.width, cam.height))
            imgs.append(torch.tensor(np.ascontiguousarray(img[..., :3]), dtype=torch.float32)
                        .permute(2, 0, 1))
        images = torch.stack(imgs)
        pose = np.hstack([np.eye(3), np.zeros((3, 1))])
        if args.head_pose:
            pose = read_head_pose(args.head_pose)
        sample, label = None, f"{len(imgs)} input images"
    else:
        ident = args.identity or (d.splits.heldout_identities or d.splits.train_identities)[0]
        if ident not in d.captures:
            raise CaptureError(d.root / "corpus.json", f"no identity {ident!r}")
        seg = args.segment or next(iter(d.captures[ident].segments))
        frames = d.captures[ident].segments.get(seg)
        if frames is None:
            raise CaptureError(d.captures[ident].root, f"no segment {seg!r}")
        frame = args.frame if args.frame is not None else frames[0]
        if frame not in frames:
            raise CaptureError(d.captures[ident].root, f"no frame {seg}/{frame}")
        sample = Sample(ident, seg, frame, d.eval_conditioning(args.views), "")
        images = d.conditioning_images(sample)
        cond_cams = [d.cameras[c] for c in sample.conditioning]
        pose = d.head_pose(ident, seg, frame)
        label = f"{ident} {seg}/{frame}, cameras {sample.conditioning}"
    if args.orbit:
        like = d.cameras[d.camera_ids[0]]
        if args.size:
            like = like.scaled(args.size / like.width)
        radius = float(np.mean([np.linalg.norm(c.center - pose[:, 3]) for c in d.cameras.values()]))
        targets = orbit_cameras(args.orbit, like, radius, center=pose[:, 3])
    else:
        ids = args.camera or d.splits.heldout_cameras[:1] or d.camera_ids[:1]
        unknown = [c for c in ids if c not in d.cameras]
        if unknown:
            raise CaptureError(d.root, f"unknown camera id(s) {unknown}")
        targets = [d.cameras[c] for c in ids]
    rgbs, alphas, depths = [], [], []
    with torch.no_grad():
        inputs = method.field_inputs(sample, images, cond_cams, pose)
        for cam in tqdm(targets, desc="render", unit="view", disable=args.quiet):
            idx = d.camera_index.get(cam.id) if cam.id in d.cameras else None
            img = method.render(cam, pose, inputs, camera_index=None, depth=True)
            if idx is not None:  # the rig camera's colour correction, over black
                gain, bias = method.model.colour(idx)
                img = torch.cat([img[..., :3] * gain + bias * img[..., 3:4], img[..., 3:]], -1)
            img = img.cpu()
            rgbs.append(img[..., :3].numpy())
            alphas.append(np.repeat(img[..., 3:4].numpy(), 3, -1))
            depths.append(img[..., 4].numpy())
    out = Path(args.out)
    names = [c.id for c in targets]
    written = write_outputs(out, names, rgbs, formats, "orbit" if args.orbit else "views", args.fps)
    written += write_outputs(out, [f"{n}_alpha" for n in names], alphas,
                      [f for f in formats if f in ("png", "exr")], "alpha", args.fps)
    depth_vis = _depth_colours(depths, alphas)
    written += write_outputs(out, [f"{n}_depth" for n in names], depth_vis,
                      [f for f in formats if f == "png"], "depth", args.fps)
    if "exr" in formats:
        from pica_mi.capture.images import write_image

        for n, dep in zip(names, depths):
            written.append(write_image(out / f"{n}_depth_mm.exr",
                                       np.repeat(dep[..., None], 3, -1), bit_depth=32))
    print(f"rendered {len(targets)} view(s) of the avatar from {label} -> {out} "
          f"({len(written)} files)")
    return 0


def _depth_colours(depths, alphas) -> list:
    """Depth maps (mm) as colour images: near bright, far dark, empty pixels black; one
    range for all views."""
    import numpy as np

    vals = np.concatenate([d[a[..., 0] > 0.5] for d, a in zip(depths, alphas)] or [np.zeros(1)])
    lo, hi = (np.percentile(vals, 2), np.percentile(vals, 98)) if vals.size > 1 else (0.0, 1.0)
    out = []
    for d, a in zip(depths, alphas):
        t = 1.0 - np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1)
        img = np.stack([t, t ** 2, 0.3 + 0.7 * t * (1 - t)], -1) * a[..., :1]
        out.append(img.astype(np.float32))
    return out
