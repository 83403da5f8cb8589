"""``pica-mi prepare CAPTURE``: estimate what a real capture lacks: foreground masks
rasterized from its tracked meshes (``masks/``) and background plates from its frames
(``backgrounds/``), atomically and resumably, with a progress bar; a corpus folder
(``corpus.json``) is prepared person by person (:mod:`pica_mi.capture.prepare`)."""
from __future__ import annotations

import math


def add_parser(sub) -> None:
    p = sub.add_parser("prepare", help="estimate masks and background plates a capture lacks",
                       description=__doc__)
    p.add_argument("path", help="a Multiface capture folder, or a corpus folder")
    p.add_argument("--no-masks", dest="masks", action="store_false",
                   help="leave masks/ alone")
    p.add_argument("--no-backgrounds", dest="backgrounds", action="store_false",
                   help="leave backgrounds/ alone")
    p.add_argument("--dilate", type=float, default=None, metavar="PX",
                   help="grow the mesh silhouette by PX pixels (default 0)")
    p.add_argument("--band", type=float, default=None, metavar="PX",
                   help="soft band outside it, PX pixels wide (default 1%% of the image's "
                        "longer side, at least 1)")
    p.add_argument("--refine", choices=["none", "selfie", "auto"], default="none",
                   help="decide the dilated ring and the band by MediaPipe's selfie "
                        "segmentation (selfie: required; auto: where MediaPipe is installed; "
                        "default none)")
    p.add_argument("--plate-frames", type=int, default=32, metavar="N",
                   help="frames a camera's plate is the median of (default 32, spread evenly)")
    p.add_argument("--plate-margin", type=float, default=None, metavar="PX",
                   help="pixels around the head left out of the plate's median (default 3%% "
                        "of the image's longer side)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace masks and plates that exist (default: keep them, resume)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(run=run)


def _settings(args):
    from pica_mi.capture.prepare import PrepareSettings

    for name in ("dilate", "band", "plate_margin"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise ValueError(f"--{name.replace('_', '-')} must be >= 0 pixels, got {v}")
    if args.band is not None and args.band == 0:
        raise ValueError("--band must be > 0 pixels")
    if args.plate_frames < 1:
        raise ValueError(f"--plate-frames must be >= 1, got {args.plate_frames}")
    if not (args.masks or args.backgrounds):
        raise ValueError("--no-masks and --no-backgrounds leave nothing to prepare")
    return PrepareSettings(masks=args.masks, backgrounds=args.backgrounds,
                           dilate_px=args.dilate, band_px=args.band, refine=args.refine,
                           plate_frames=args.plate_frames, plate_margin_px=args.plate_margin,
                           overwrite=args.overwrite)


def run(args) -> int:
    from pathlib import Path

    from pica_mi.capture import Capture
    from pica_mi.capture.prepare import check_preparable, prepare_capture
    from pica_mi.cli.info_cmd import _corpus_identities

    settings = _settings(args)
    root = Path(args.path)
    if (root / "corpus.json").is_file():
        folders = [root / n for n in _corpus_identities(root / "corpus.json")]
    else:
        folders = [root]
    captures = [Capture.open(f) for f in folders]
    for cap in captures:  # every person checked before anything is written
        check_preparable(cap)
    for cap in captures:
        r = prepare_capture(cap, settings, progress=not args.quiet)
        holes = r["background_hole_fraction"]
        hole = f", head always over {100 * max(holes.values()):.0f}% of a plate at most " \
               f"(inpainted)" if holes else ""
        print(f"{cap.root}: {r['masks_written']} masks written ({r['masks_skipped']} kept), "
              f"{r['backgrounds_written']} plates written ({r['backgrounds_skipped']} kept)"
              f"{hole}, refine {r['settings']['refine_used']}, {r['seconds']:.1f} s")
    return 0
