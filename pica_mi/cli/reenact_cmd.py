"""``pica-mi reenact``: drive a fitted HFA-GP avatar (``fit monocular``) with another clip's
frames, expression coefficients or speech, and write it as MP4 with the sound (or GIF /
PNGs); optionally score it against a clip of the run's video and track its lip motion
(:mod:`pica_mi.hfagp.reenact`)."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("reenact", help="drive an HFA-GP avatar with a clip, coefficients or "
                                       "speech", description=__doc__)
    p.add_argument("run_dir", metavar="RUN", help="a fit monocular run folder")
    p.add_argument("--driver-input", required=True, metavar="INPUT",
                   help="a capture folder (talking-head layout), a video file, a WAV file or "
                        "a JSON file of per-frame expression coefficients")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--driver", default=None, choices=("rgb", "3dmm", "audio"),
                   help="the run's driver to use (default: the first the run trained that "
                        "the input feeds)")
    p.add_argument("--segment", default=None,
                   help="(capture input) the clip (default: its first held-out clip)")
    p.add_argument("--pose", default=None, choices=("input", "video", "fixed"),
                   help="head poses: the capture input's, the --truth clip's of the run's "
                        "video, or its first training frame's (default: input for a capture, "
                        "else video with --truth, else fixed)")
    p.add_argument("--truth", default=None, metavar="SEGMENT",
                   help="score frame k against frame k of this clip of the run's video "
                        "(default: the input's clip when the input is the run's video)")
    p.add_argument("--track", action="store_true",
                   help="track the written MP4 and correlate the avatar's jawOpen with the "
                        "true one (needs the track extra)")
    p.add_argument("--shuffle-audio", type=int, default=None, metavar="SEED",
                   help="(audio driver) permute the per-frame audio windows in time: the "
                        "lip-sync control")
    p.add_argument("--max-frames", type=int, default=None, help="drive only the first N frames")
    p.add_argument("--size", type=int, default=None, help="image width (default: the video's)")
    p.add_argument("--formats", default="mp4",
                   help="comma-separated subset of mp4, gif, png, exr (default mp4)")
    p.add_argument("--capture", default=None, help="the run's video, if it moved")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    p.add_argument("--threads", type=int, default=None, help="CPU threads (torch and Dr.Jit)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=run)


def run(args) -> int:
    from pathlib import Path

    import pica_mi
    from pica_mi.io import check_output_folder
    from pica_mi.render.outputs import parse_formats

    formats = parse_formats(args.formats)
    for name in ("max_frames", "size", "threads"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if args.track and "mp4" not in formats:
        raise ValueError("--track tracks the written MP4: keep mp4 in --formats")
    out = check_output_folder(args.out)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise ValueError(f"{out}: output folder is not empty (use --overwrite to replace it)")
    run_dir = Path(args.run_dir)
    if not (run_dir / "monocular.json").is_file():
        raise ValueError(f"{run_dir}: not a fit monocular run (no monocular.json)")
    if not Path(args.driver_input).exists():
        raise FileNotFoundError(2, "No such file or directory", args.driver_input)
    if args.track:
        from pica_mi.track.mediapipe_mesh import mediapipe_missing

        why = mediapipe_missing()
        if why:
            raise ValueError(f"--track: {why}")
    if args.threads:
        pica_mi.set_threads(args.threads)
    pica_mi.set_variant(args.variant)
    from pica_mi.hfagp.reenact import load_driver_input, reenact
    from pica_mi.hfagp.run import open_run

    method = open_run(run_dir, video_dir=args.capture)
    clip = load_driver_input(method, args.driver_input, driver=args.driver,
                             segment=args.segment, max_frames=args.max_frames,
                             shuffle_audio=args.shuffle_audio)
    if args.shuffle_audio is not None and clip.driver != "audio":
        raise ValueError("--shuffle-audio applies to the audio driver only")
    rec = reenact(method, clip, out, pose=args.pose, truth=args.truth, formats=formats,
                  size=args.size, track=args.track, progress=not args.quiet)
    line = f"reenacted {rec['frames']} frames ({rec['driver']} driver, pose {rec['pose']})"
    s = (rec.get("scores") or {}).get("summary", {})
    if "psnr" in s:
        line += f"; PSNR {s['psnr']['mean']:.2f} dB against {rec['truth']}"
    corr = (rec.get("lip_sync") or {}).get("correlation")
    if corr:
        line += (f"; jawOpen r {corr['r_at_0']:.2f} at lag 0, best "
                 f"{corr['r_best']:.2f} at lag {corr['best_lag']}")
    print(f"{line} -> {out}")
    return 0
