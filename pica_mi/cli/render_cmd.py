"""``pica-mi render``: render a capture's tracked mesh with its unwrapped texture from capture
cameras or an orbit, to PNG, EXR and an animated GIF/MP4."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="render previews of a capture", description=__doc__)
    p.add_argument("path", help="capture folder")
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
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=run)


def run(args) -> int:
    from pathlib import Path

    import numpy as np

    import pica_mi
    from pica_mi.capture import Capture
    from pica_mi.capture.errors import CaptureError
    from pica_mi.render.outputs import write_animation, write_views
    from pica_mi.render.preview import orbit_cameras, textured_mesh_renders

    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    bad = [f for f in formats if f not in ("png", "exr", "gif", "mp4")]
    if bad:
        raise ValueError(f"unknown output format(s) {bad}; choose from png, exr, gif, mp4")
    cap = Capture.open(args.path)
    segment = args.segment or next(iter(cap.segments))
    if segment not in cap.segments:
        raise CaptureError(cap.root, f"no segment {segment!r}; it has {list(cap.segments)}")
    frames = cap.segments[segment]
    frame = args.frame if args.frame is not None else frames[0]
    if frame not in frames:
        raise CaptureError(cap.root, f"segment {segment} has no frame {frame!r}")
    topology = cap.mesh_topology()
    verts = cap.tracked_mesh(segment, frame)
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
    names = [c.id for c in cameras]
    written = write_views(out, names, images, [f for f in formats if f in ("png", "exr")])
    for fmt in ("gif", "mp4"):
        if fmt in formats:
            written.append(write_animation(out / f"{'orbit' if args.orbit else 'cameras'}.{fmt}",
                                           images, fps=args.fps))
    print(f"wrote {len(written)} files to {out}")
    return 0
