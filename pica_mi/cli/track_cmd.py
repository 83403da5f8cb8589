"""``pica-mi track``: track a video of one face (MediaPipe landmarks, the ICT head fitted per
frame) into a capture in the talking-head layout (:mod:`pica_mi.track.tracker`)."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("track", help="track a real video into a capture (talking-head layout)",
                       description=__doc__)
    p.add_argument("video", help="a video file with one face (any format ffmpeg reads)")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--focal", type=float, default=None,
                   help="focal length in pixels (default: estimated from key frames)")
    p.add_argument("--smooth", type=float, default=1.0,
                   help="temporal smoothing of pose and expression, Gaussian sigma in frames "
                        "(0: none; default 1)")
    p.add_argument("--mask", choices=["selfie", "hull"], default="selfie",
                   help="masks from MediaPipe's selfie segmentation or the landmarks' convex "
                        "hull (default selfie)")
    p.add_argument("--no-follow", action="store_true",
                   help="detect the face afresh in every frame instead of following it from "
                        "frame to frame (for cuts and sudden jumps; steadier landmarks come "
                        "from following, the default)")
    p.add_argument("--segment", default=None,
                   help="segment (clip) name (default: the video's file name)")
    p.add_argument("--head", default="ict",
                   help="the ICT-FaceKit head: 'ict' (shared/assets or $PICA_MI_ICT) or its "
                        "npz/folder")
    p.add_argument("--coarse", type=int, default=2000, dest="coarse_vertices",
                   help="vertices of the tracked mesh (default 2000, as the synthetic preset)")
    p.add_argument("--max-frames", type=int, default=None,
                   help="track only the first N frames")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args) -> int:
    import math

    from pica_mi.io import check_output_folder

    out = check_output_folder(args.out)
    if args.focal is not None and not (math.isfinite(args.focal) and args.focal > 0):
        raise ValueError(f"--focal must be a positive number of pixels, got {args.focal}")
    if not (math.isfinite(args.smooth) and args.smooth >= 0):
        raise ValueError(f"--smooth must be >= 0, got {args.smooth}")
    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError(f"--max-frames must be >= 1, got {args.max_frames}")
    if args.coarse_vertices < 4:
        raise ValueError(f"--coarse must be >= 4, got {args.coarse_vertices}")
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.overwrite:
        raise ValueError(f"{out}: output folder is not empty (use --overwrite to replace it)")
    from pica_mi.track.tracker import track_video

    s = track_video(args.video, out, focal=args.focal, smooth=args.smooth,
                    segment=args.segment, mask=args.mask, head=args.head,
                    coarse_vertices=args.coarse_vertices, max_frames=args.max_frames,
                    follow=not args.no_follow, overwrite=args.overwrite, progress=not args.quiet)
    print(f"wrote {out} ({s['tracked']} of {s['frames']} frames tracked, {s['skipped']} "
          f"without a face skipped; focal {s['focal']:.1f} px; "
          f"{'with' if s['audio'] else 'no'} audio) in {s['seconds']:.1f} s")
    return 0
