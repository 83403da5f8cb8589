"""``pica-mi render``: render a fitted avatar (a run folder) or a capture's tracked mesh with
its unwrapped texture, from capture cameras or an orbit, to PNG, EXR and an animated GIF/MP4.

For a PiCA run: any frame (decoded from its encoder inputs), ``--interpolate A B`` for a
latent interpolation between two frames, and ``--mesh-out DIR`` to export decoded meshes as
OBJ and PLY with UVs.

For a PVA run (``pica-mi render pva RUN --inputs IMG1 IMG2 --cameras ID1 ID2``): a volumetric
avatar of the person in a few posed images (the ``--cameras`` of the run's rig took them, or
those of ``--krt``), rendered from rig cameras (``--camera``) or an orbit, with its alpha and
depth maps. Without ``--inputs`` the run's first unseen identity is used, seen by its fixed
conditioning cameras (``--views``)."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="render previews of a capture", description=__doc__)
    p.add_argument("path", help="PiCA run folder, capture folder, or 'pva' followed by a PVA run")
    p.add_argument("run_dir", nargs="?", default=None, metavar="RUN",
                   help="(after 'pva') the PVA run folder")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--segment", default=None, help="segment (default: the first)")
    p.add_argument("--frame", default=None, help="frame id (default: the segment's first)")
    p.add_argument("--camera", action="append", default=None,
                   help="capture camera id (repeatable; default: all unless --orbit)")
    p.add_argument("--orbit", type=int, default=0, metavar="N",
                   help="render N views swinging around the face")
    p.add_argument("--size", type=int, default=None, help="orbit image size (default: rig's)")
    p.add_argument("--formats", default="png,gif",
                   help="comma-separated subset of png, exr, gif, mp4 (default png,gif)")
    p.add_argument("--fps", type=float, default=12.0)
    p.add_argument("--interpolate", nargs=2, metavar=("SEG/FRAME", "SEG/FRAME"),
                   help="(runs) decode a latent interpolation between two frames")
    p.add_argument("--steps", type=int, default=12, help="interpolation steps")
    p.add_argument("--mesh-out", default=None, help="(runs) export decoded meshes here")
    p.add_argument("--capture", default=None, help="(runs) capture folder, if it moved")
    p.add_argument("--inputs", nargs="+", default=None, metavar="IMG",
                   help="(PVA) conditioning images of one person (PNG/EXR, the rig's size)")
    p.add_argument("--cameras", nargs="+", default=None, metavar="ID",
                   help="(PVA) the camera id of each input image")
    p.add_argument("--krt", default=None,
                   help="(PVA) calibration of the input cameras (default: the run's rig)")
    p.add_argument("--head-pose", default=None,
                   help="(PVA) 3x4 head pose of the inputs (text; default identity)")
    p.add_argument("--identity", default=None,
                   help="(PVA, without --inputs) corpus identity to take the inputs from")
    p.add_argument("--views", type=int, default=2,
                   help="(PVA, without --inputs) number of conditioning views (default 2)")
    p.add_argument("--corpus", default=None, help="(PVA) corpus folder, if it moved")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=run)


def _formats(text: str) -> list[str]:
    formats = [f.strip() for f in text.split(",") if f.strip()]
    bad = [f for f in formats if f not in ("png", "exr", "gif", "mp4")]
    if bad:
        raise ValueError(f"unknown output format(s) {bad}; choose from png, exr, gif, mp4")
    return formats


def _write(out, names, images, formats, animation_name, fps) -> list:
    from pica_mi.render.outputs import write_animation, write_views

    written = write_views(out, names, images, [f for f in formats if f in ("png", "exr")])
    for fmt in ("gif", "mp4"):
        if fmt in formats:
            written.append(write_animation(out / f"{animation_name}.{fmt}", images, fps=fps))
    return written


def run(args) -> int:
    from pica_mi.pica.run import is_pica_run
    from pica_mi.pva.run import is_pva_run

    if args.path == "pva":
        if args.run_dir is None:
            raise ValueError("give the PVA run folder: pica-mi render pva RUN ...")
        if not is_pva_run(args.run_dir):
            raise FileNotFoundError(f"{args.run_dir}: not a PVA run (no pva.json)")
        return run_pva(args, args.run_dir)
    if args.run_dir is not None:
        raise ValueError(f"unexpected argument {args.run_dir!r}")
    if is_pva_run(args.path):
        return run_pva(args, args.path)
    if is_pica_run(args.path):
        return run_pica(args)
    return run_capture(args)


def run_pva(args, run_dir) -> int:
    """Render a PVA avatar of the person in the inputs; writes rgb, alpha and depth maps."""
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

    formats = _formats(args.formats)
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
            from pica_mi.capture.multiface import read_krt

            rig = read_krt(args.krt)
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
            pose = np.loadtxt(args.head_pose).reshape(3, 4)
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
            rgbs.append(img[..., :3].numpy())
            alphas.append(np.repeat(img[..., 3:4].numpy(), 3, -1))
            depths.append(img[..., 4].numpy())
    out = Path(args.out)
    names = [c.id for c in targets]
    written = _write(out, names, rgbs, formats, "orbit" if args.orbit else "views", args.fps)
    written += _write(out, [f"{n}_alpha" for n in names], alphas,
                      [f for f in formats if f in ("png", "exr")], "alpha", args.fps)
    depth_vis = _depth_colours(depths, alphas)
    written += _write(out, [f"{n}_depth" for n in names], depth_vis,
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


def _frame_arg(text: str, capture):
    from pica_mi.capture.errors import CaptureError

    if "/" not in text:
        raise ValueError(f"'{text}': give frames as SEGMENT/FRAME")
    seg, frame = text.split("/", 1)
    if seg not in capture.segments or frame not in capture.segments[seg]:
        raise CaptureError(capture.root, f"no frame {text}")
    return seg, frame


def run_pica(args) -> int:
    from pathlib import Path

    import numpy as np
    import torch

    import pica_mi
    from pica_mi.capture.errors import CaptureError
    from pica_mi.pica.run import open_run
    from pica_mi.render.preview import orbit_cameras

    formats = _formats(args.formats)
    pica_mi.set_variant(args.variant)
    method = open_run(args.path, capture_dir=args.capture)
    cap = method.data.capture
    segment = args.segment or next(iter(cap.segments))
    if segment not in cap.segments:
        raise CaptureError(cap.root, f"no segment {segment!r}; it has {list(cap.segments)}")
    frame = args.frame if args.frame is not None else cap.segments[segment][0]
    _frame_arg(f"{segment}/{frame}", cap)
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
        keys = [_frame_arg(a, cap) for a in args.interpolate]
    views = [method.data.view(s, f, method.data.splits.train_cameras[0]) for s, f in keys]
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
            vdir = torch.tensor(d / np.linalg.norm(d), dtype=torch.float32)[None]
            G, E = method.model.decode(z[None], vdir)
            verts = method.data.mapper.sample(G)[0]
            img = method.render_view(verts, E[0], pose, cam)
            a = img[..., 3:4].numpy()
            images.append(img[..., :3].numpy() + (1 - a) * 0.18)
            meshes.append(verts.numpy())
    out = Path(args.out)
    anim = "orbit" if args.orbit else ("interpolation" if args.interpolate else "views")
    written = _write(out, names, images, formats, anim, args.fps)
    if args.mesh_out:
        from pica_mi.pica.export import export_meshes

        written += export_meshes(Path(args.mesh_out), names, meshes, method.data)
    print(f"wrote {len(written)} files to {out}" + (f" and {args.mesh_out}" if args.mesh_out else ""))
    return 0


def run_capture(args) -> int:
    from pathlib import Path

    import numpy as np

    import pica_mi
    from pica_mi.capture import Capture
    from pica_mi.capture.errors import CaptureError
    from pica_mi.render.preview import orbit_cameras, textured_mesh_renders

    formats = _formats(args.formats)
    cap = Capture.open(args.path)
    segment = args.segment or next(iter(cap.segments))
    if segment not in cap.segments:
        raise CaptureError(cap.root, f"no segment {segment!r}; it has {list(cap.segments)}")
    frames = cap.segments[segment]
    frame = args.frame if args.frame is not None else frames[0]
    if frame not in frames:
        raise CaptureError(cap.root, f"segment {segment} has no frame {frame!r}")
    topology = cap.mesh_topology()
    verts = cap.tracked_mesh(segment, frame, check_topology=True)
    texture = cap.texture(segment, frame)
    if topology is None or verts is None or texture is None:
        raise CaptureError(cap.root, f"{segment}/{frame} needs a tracked mesh and an unwrapped "
                                     "texture to render a preview")
    pose = cap.head_pose(segment, frame)
    world = verts if pose is None else verts @ pose[:, :3].T + pose[:, 3]
    faces, uvs, face_uvs = topology

    pica_mi.set_variant(args.variant)
    if args.orbit:
        like = next(iter(cap.cameras.values()))
        if args.size:
            like = like.scaled(args.size / like.width)
        radius = float(np.mean([np.linalg.norm(c.center - world.mean(0))
                                for c in cap.cameras.values()]))
        cameras = orbit_cameras(args.orbit, like, radius, center=world.mean(0))
        backgrounds = None
    else:
        ids = args.camera or cap.camera_ids
        unknown = [c for c in ids if c not in cap.cameras]
        if unknown:
            raise CaptureError(cap.root / "KRT", f"unknown camera id(s) {unknown}")
        cameras = [cap.camera(c) for c in ids]
        backgrounds = [cap.background(c) for c in ids]
    images = textured_mesh_renders(world, faces, uvs, face_uvs, texture, cameras, backgrounds,
                                   progress=not args.quiet)
    out = Path(args.out)
    written = _write(out, [c.id for c in cameras], images, formats,
                     "orbit" if args.orbit else "cameras", args.fps)
    print(f"wrote {len(written)} files to {out}")
    return 0
