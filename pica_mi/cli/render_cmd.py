"""``pica-mi render``: render a fitted avatar (a run folder) or a capture's tracked mesh with
its unwrapped texture, from capture cameras or an orbit, to PNG, EXR and an animated GIF/MP4.

For a PiCA run: any frame (decoded from its encoder inputs), ``--interpolate A B`` for a
latent interpolation between two frames, and ``--mesh-out DIR`` to export decoded meshes as
OBJ and PLY with UVs."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="render previews of a capture", description=__doc__)
    p.add_argument("path", help="PiCA run folder, or capture folder")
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

    if is_pica_run(args.path):
        return run_pica(args)
    return run_capture(args)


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
