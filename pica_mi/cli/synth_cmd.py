"""``pica-mi synth``: render a synthetic multi-view (or monocular) face capture, or a talking
head speaking to one camera (``--preset talking-head``)."""
from __future__ import annotations

import time


def add_parser(sub) -> None:
    p = sub.add_parser("synth", help="render a synthetic capture (Multiface layout)",
                       description=__doc__)
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--preset", default="pica",
                   choices=["pica", "pva", "monocular", "talking-head", "prior"],
                   help="pica: one person, 8 expression segments; pva: several people; "
                        "monocular: one camera, a talking-head sequence; talking-head: the "
                        "ICT-FaceKit head speaking espeak-ng sentences at 25 fps, a training "
                        "clip and test clips with off-view ground truth; prior: the generative "
                        "prior's corpus, many ICT people x 12 expressions x cameras within 40 "
                        "degrees (default: pica)")
    p.add_argument("--head", default=None,
                   help="'procedural' (built in; the default but for talking-head), 'ict' "
                        "(the ICT-FaceKit head of shared/assets, or $PICA_MI_ICT; the "
                        "talking-head default) or a path to an ICT-FaceKit npz/folder")
    p.add_argument("--cameras", type=int, default=None, dest="n_cameras",
                   help="number of cameras (default 40)")
    p.add_argument("--cap-deg", type=float, default=None, dest="cap_deg",
                   help="half-angle of the camera dome around the face's front (default 70; "
                        "prior: 40)")
    p.add_argument("--size", type=int, default=None, help="image width and height (default 128)")
    p.add_argument("--spp", type=int, default=None, help="path-tracer samples per pixel (default 64, stratified)")
    p.add_argument("--identities", type=int, default=None, dest="n_identities",
                   help="number of people (pva preset: 8)")
    p.add_argument("--frames", type=int, default=None, dest="frames_per_segment",
                   help="frames per expression segment")
    p.add_argument("--styles", choices=["on", "off"], default=None,
                   help="per-person facial hair, fringes, make-up and skin marks "
                        "(default: on for pva, off otherwise)")
    p.add_argument("--hair-volume", choices=["on", "off"], default=None,
                   help="per-person hair shells over the scalp: bobs, side volume, buns "
                        "(default: off)")
    p.add_argument("--seed", type=int, default=None)
    th = p.add_argument_group("talking-head preset")
    th.add_argument("--sentences", default=None,
                    help="text file, one sentence a line (default: the built-in script); the "
                         "test clips take theirs from the end of the list")
    th.add_argument("--voice", default=None,
                    help="espeak-ng voice of the training and first test clips (default en-us)")
    th.add_argument("--rate", type=int, default=None, help="its words per minute (default 160)")
    th.add_argument("--test-voice", default=None,
                    help="voice of the last test clip (default en+f3)")
    th.add_argument("--test-rate", type=int, default=None,
                    help="its words per minute (default 130)")
    th.add_argument("--train-seconds", type=float, default=None,
                    help="length of the training clip, about (default 30)")
    th.add_argument("--test-clips", type=int, default=None, help="number of test clips (default 3)")
    th.add_argument("--test-seconds", type=float, default=None,
                    help="length of each test clip, about (default 3)")
    th.add_argument("--offview-every", type=int, default=None,
                    help="render every k-th test frame from the off-view cameras too (default 4)")
    p.add_argument("--jobs", type=int, default=1,
                   help="people rendered at once, each in a process of its own (a corpus "
                        "only; the same images as one job; default 1)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted synth into its folder: the people already "
                        "complete are kept, the rest rendered (also extends a corpus to more "
                        "--identities with the same settings)")
    p.add_argument("--overwrite", action="store_true", help="allow a non-empty output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def run(args) -> int:
    from pathlib import Path

    import pica_mi
    from pica_mi.synth.synthesize import synthesize
    from pica_mi.synth.presets import preset

    from pica_mi.io import check_output_folder

    out = check_output_folder(args.out)
    for flag, value, least in (("--jobs", args.jobs, 1), ("--cameras", args.n_cameras, 1),
                               ("--size", args.size, 8), ("--spp", args.spp, 1),
                               ("--identities", args.n_identities, 1),
                               ("--frames", args.frames_per_segment, 1),
                               ("--seed", args.seed, 0), ("--test-clips", args.test_clips, 0),
                               ("--offview-every", args.offview_every, 1)):
        if value is not None and value < least:
            raise ValueError(f"{flag} must be >= {least}, got {value}")
    for flag, value in (("--train-seconds", args.train_seconds),
                        ("--test-seconds", args.test_seconds)):
        if value is not None and not value > 0:
            raise ValueError(f"{flag} must be positive, got {value}")
    th_flags = {"sentences": args.sentences, "voice": args.voice, "rate": args.rate,
                "test_voice": args.test_voice, "test_rate": args.test_rate,
                "train_seconds": args.train_seconds, "test_clips": args.test_clips,
                "test_seconds": args.test_seconds, "offview_every": args.offview_every}
    given = [k for k, v in th_flags.items() if v is not None]
    if given and args.preset != "talking-head":
        raise ValueError(f"--{given[0].replace('_', '-')} is an option of --preset talking-head")
    if args.sentences is not None:
        th_flags["sentences"] = str(Path(args.sentences).expanduser().resolve())
    if args.size is not None and args.size > 8192:
        raise ValueError(f"--size must be at most 8192, got {args.size}")
    if args.cap_deg is not None and not 0 < args.cap_deg <= 90:
        raise ValueError(f"--cap-deg must be in (0, 90], got {args.cap_deg}")
    if out.exists() and any(out.iterdir()) and not (args.overwrite or args.resume):
        raise ValueError(f"{out}: output folder is not empty (use --resume to continue it, "
                         "--overwrite to render over it)")
    cfg = preset(args.preset, head=args.head, n_cameras=args.n_cameras, width=args.size,
                 height=args.size, spp=args.spp, n_identities=args.n_identities,
                 frames_per_segment=args.frames_per_segment, seed=args.seed,
                 cap_deg=args.cap_deg, styles=None if args.styles is None else args.styles == "on",
                 hair_volume=None if args.hair_volume is None else args.hair_volume == "on",
                 **th_flags)
    pica_mi.set_variant(args.variant)
    t0 = time.time()
    synthesize(cfg, out, progress=not args.quiet, jobs=args.jobs, resume=args.resume)
    if cfg.talking_head:
        import json

        clips = json.loads((out / "manifest.json").read_text())["clips"]
        print(f"wrote {out} (talking-head: {len(clips)} clips, "
              f"{sum(c['duration'] for c in clips.values()):.1f} s at {cfg.fps:g} fps, "
              f"{cfg.width}x{cfg.height}) in {time.time() - t0:.1f} s")
        return 0
    print(f"wrote {out} ({cfg.preset}: {cfg.n_identities} identit"
          f"{'y' if cfg.n_identities == 1 else 'ies'}, {cfg.n_cameras} cameras, "
          f"{cfg.width}x{cfg.height}) in {time.time() - t0:.1f} s")
    return 0
