"""``pica-mi eval RUN``: metrics of a fitted avatar on a split, as JSON, plus an image grid
(ground truth | prediction | error map).

PiCA runs: ``train``, ``heldout-cameras``, ``heldout-expressions``. PVA runs (and cNeRF
baselines): ``unseen-identities`` (people never trained on, at held-out cameras),
``heldout-cameras``, ``heldout-expressions``, ``train``, each conditioned on ``--views N``
fixed frontal views of the same frame."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a fitted avatar", description=__doc__)
    p.add_argument("run_dir", metavar="RUN", help="run folder")
    p.add_argument("--split", required=True,
                   help="train, heldout-cameras or heldout-expressions; PVA runs also "
                        "unseen-identities")
    p.add_argument("--views", type=int, default=2,
                   help="(PVA runs) conditioning views (default 2)")
    p.add_argument("--out", required=True, help="metrics JSON (other splits in it are kept)")
    p.add_argument("--capture", default=None, help="capture folder, if it moved")
    p.add_argument("--corpus", default=None, help="(PVA runs) corpus folder, if it moved")
    p.add_argument("--max-images", type=int, default=None, help="evaluate at most N views")
    p.add_argument("--samples", type=int, default=None,
                   help="(PVA runs) samples per ray for the renders (default: the n_s the run "
                        "was trained with)")
    p.add_argument("--lpips", default="alex", choices=["alex", "vgg", "none"],
                   help="LPIPS network (default alex; left out with a warning when its weights "
                        "are not installed: pica-mi assets lpips)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=run)


def run(args) -> int:
    from pathlib import Path

    import pica_mi
    from pica_mi.metrics import per_image_path, write_metrics_json
    from pica_mi.metrics.results import check_existing_metrics
    from pica_mi.pica.run import evaluate, is_pica_run, open_run
    from pica_mi.pva.run import is_pva_run
    from pica_mi.train import SPLIT_NAMES

    if args.max_images is not None and args.max_images < 1:
        raise ValueError(f"--max-images must be >= 1, got {args.max_images}")
    if is_pva_run(args.run_dir):
        return run_pva(args)
    if args.samples is not None:
        raise ValueError("--samples is for PVA runs (volume rendering)")
    if args.split not in SPLIT_NAMES:
        raise ValueError(f"unknown split '{args.split}'; choose one of {', '.join(SPLIT_NAMES)}")
    if not is_pica_run(args.run_dir):
        raise FileNotFoundError(f"{args.run_dir}: not a fitted run (no pica.json or pva.json)")
    out = Path(args.out)
    for path in (out, per_image_path(out)):  # refused before any work: no new grid is left
        check_existing_metrics(path)
    pica_mi.set_variant(args.variant)
    method = open_run(args.run_dir, capture_dir=args.capture)
    grid = out.with_name(f"{out.stem}_{args.split}_grid.png")
    summary, per_image = evaluate(method, args.split, args.max_images, grid_path=grid,
                                  progress=not args.quiet,
                                  lpips=None if args.lpips == "none" else args.lpips)
    write_metrics_json(out, {args.split: summary}, {args.split: per_image})
    lp = f", LPIPS ({args.lpips}) {summary['lpips']:.4f}" if "lpips" in summary else ""
    print(f"{args.split}: MSE {summary['mse']:.2f}, PSNR {summary['psnr']:.2f} dB, "
          f"SSIM {summary['ssim']:.4f}{lp} over {summary['n_images']} images -> {out}, {grid}")
    return 0


def run_pva(args) -> int:
    from pathlib import Path

    import pica_mi
    from pica_mi.metrics import per_image_path, write_metrics_json
    from pica_mi.metrics.results import check_existing_metrics
    from pica_mi.pva.datamanager import PVA_SPLITS, PVASplits
    from pica_mi.pva.run import evaluate, open_run

    if args.split not in PVA_SPLITS:
        raise ValueError(f"unknown split '{args.split}'; choose one of {', '.join(PVA_SPLITS)}")
    if args.views < 1:
        raise ValueError(f"--views must be >= 1, got {args.views}")
    if args.samples is not None and args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}")
    out = Path(args.out)
    for path in (out, per_image_path(out)):
        check_existing_metrics(path)
    pool = len(PVASplits.load(Path(args.run_dir) / "splits.json").conditioning_cameras)
    if args.views > pool:
        raise ValueError(f"--views {args.views}: the run's conditioning pool has {pool} cameras")
    pica_mi.set_variant(args.variant)
    method = open_run(args.run_dir, corpus_dir=args.corpus, progress=not args.quiet,
                      n_samples=args.samples)
    grid = out.with_name(f"{out.stem}_{args.split}_grid.png")
    summary, per_image = evaluate(method, args.split, args.views, args.max_images,
                                  grid_path=grid, progress=not args.quiet,
                                  lpips=None if args.lpips == "none" else args.lpips)
    summary["samples_per_ray"] = method.cfg.volume.n_samples
    write_metrics_json(out, {args.split: summary}, {args.split: per_image})
    lp = f", LPIPS ({args.lpips}) {summary['lpips']:.4f}" if "lpips" in summary else ""
    print(f"{args.split} ({args.views} views): MSE {summary['mse']:.2f}, PSNR "
          f"{summary['psnr']:.2f} dB, SSIM {summary['ssim']:.4f}{lp} over "
          f"{summary['n_images']} images -> {out}, {grid}")
    return 0
