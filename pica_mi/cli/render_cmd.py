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
    p.add_argument("path", help="a run folder of any registered method, a capture folder, or a "
                                "method name followed by its run folder (render pva RUN)")
    p.add_argument("run_dir", nargs="?", default=None, metavar="RUN",
                   help="(after a method name) the run folder")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--segment", default=None, help="segment (default: the first)")
    p.add_argument("--frame", default=None, help="frame id (default: the segment's first)")
    p.add_argument("--camera", action="append", default=None,
                   help="capture camera id (repeatable; default: all unless --orbit)")
    p.add_argument("--orbit", type=int, default=None, metavar="N",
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
                   help="(PVA, without --inputs) corpus identity to take the inputs from; "
                        "(prior) the trained person to render")
    p.add_argument("--views", type=int, default=2,
                   help="(PVA, without --inputs) number of conditioning views (default 2)")
    p.add_argument("--corpus", default=None, help="(PVA, prior) corpus folder, if it moved")
    p.add_argument("--random", type=int, default=None, metavar="N",
                   help="(prior) N heads of random latents, each on the orbit (turntables)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=run)


def check_arguments(args) -> None:
    """Every ``render`` option checked before anything is loaded or written."""
    import math

    from pica_mi.io import check_output_folder
    from pica_mi.render.outputs import parse_formats

    parse_formats(args.formats)
    for name in ("orbit", "size", "views", "random"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name} must be >= 1, got {value}")
    if args.size is not None and args.size > 8192:
        raise ValueError(f"--size must be at most 8192, got {args.size}")
    if args.steps < 2:
        raise ValueError(f"--steps must be >= 2, got {args.steps}")
    if not (math.isfinite(args.fps) and args.fps > 0):
        raise ValueError(f"--fps must be > 0, got {args.fps}")
    check_output_folder(args.out)


def run(args) -> int:
    from pica_mi import methods

    check_arguments(args)
    spec = None
    if args.run_dir is not None:       # the explicit form: render METHOD RUN
        spec = methods.get(args.path)
        if spec.render is None:
            raise ValueError(f"method {spec.name!r} has no render")
        if not spec.is_run(args.run_dir):
            raise FileNotFoundError(f"{args.run_dir}: not a {spec.display_name} run (no "
                                    f"{spec.run_file})")
        return spec.render(args, args.run_dir)
    if args.path in methods.methods():
        raise ValueError(f"give the {args.path} run folder: pica-mi render {args.path} RUN ...")
    spec = methods.find_run_spec(args.path)
    if spec is not None:
        if spec.render is None:
            raise ValueError(f"method {spec.name!r} has no render")
        return spec.render(args, args.path)
    return run_capture(args)


def run_capture(args) -> int:
    from pica_mi.render.outputs import parse_formats, write_outputs
    from pathlib import Path

    import numpy as np

    import pica_mi
    from pica_mi.capture import Capture
    from pica_mi.capture.errors import CaptureError
    from pica_mi.render.preview import orbit_cameras, textured_mesh_renders

    formats = parse_formats(args.formats)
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
    written = write_outputs(out, [c.id for c in cameras], images, formats,
                     "orbit" if args.orbit else "cameras", args.fps)
    print(f"wrote {len(written)} files to {out}")
    return 0
