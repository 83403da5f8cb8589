"""``pica-mi eval RUN``: metrics of a fitted avatar on a split, as JSON, plus an image grid
(ground truth | prediction | error map), for a run of any registered method.

PiCA runs: ``train``, ``heldout-cameras``, ``heldout-expressions``. PVA runs (and cNeRF
baselines): ``unseen-identities`` (people never trained on, at held-out cameras),
``heldout-cameras``, ``heldout-expressions``, ``train``, each conditioned on ``--views N``
fixed frontal views of the same frame. What each split holds is written in the run's
``splits.json`` (``split_meanings``)."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a fitted avatar", description=__doc__)
    p.add_argument("run_dir", metavar="RUN", help="run folder")
    p.add_argument("--split", required=True,
                   help="train, heldout-cameras or heldout-expressions; PVA runs also "
                        "unseen-identities")
    p.add_argument("--views", type=int, default=None,
                   help="(PVA runs) conditioning views (default 2)")
    p.add_argument("--out", required=True, help="metrics JSON (other splits in it are kept)")
    p.add_argument("--capture", default=None, help="(PiCA runs) capture folder, if it moved")
    p.add_argument("--corpus", default=None, help="(PVA runs) corpus folder, if it moved")
    p.add_argument("--max-images", type=int, default=None, help="evaluate at most N views")
    p.add_argument("--samples", type=int, default=None,
                   help="(PVA runs) samples per ray for the renders (default: the n_s the run "
                        "was trained with)")
    p.add_argument("--lpips", default="alex", choices=["alex", "vgg", "none"],
                   help="LPIPS network (default alex; left out with a warning when its weights "
                        "are not installed: pica-mi assets lpips)")
    p.add_argument("--masks-from", default=None, metavar="DIR",
                   help="score against the masks of this capture (PiCA) or corpus (PVA) "
                        "instead of the run's own: the true masks of a capture whose masks "
                        "`pica-mi prepare` estimated")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=run)


#: options of ``eval`` that only some methods read (MethodSpec.eval_options)
METHOD_OPTIONS = {"views": "--views", "samples": "--samples", "corpus": "--corpus",
                  "capture": "--capture"}


def run(args) -> int:
    from pathlib import Path

    import pica_mi
    from pica_mi import methods
    from pica_mi.io import check_output_file
    from pica_mi.metrics import per_image_path, write_metrics_json
    from pica_mi.metrics.results import check_existing_metrics

    methods.check_positive("max-images", args.max_images)
    spec = methods.find_run_spec(args.run_dir)
    known = spec.splits if spec is not None else tuple(dict.fromkeys(
        s for other in methods.methods().values() for s in other.splits))
    if args.split not in known:       # named before a missing run: the likelier typo
        raise ValueError(f"unknown split '{args.split}'; choose one of {', '.join(known)}")
    if spec is None:
        spec = methods.spec_of_run(args.run_dir)      # raises: not a fitted run
    for option, flag in METHOD_OPTIONS.items():
        if getattr(args, option) is not None and option not in spec.eval_options and \
                option != spec.data_option:
            raise ValueError(f"{flag} is not an option of {spec.display_name} runs")
    if args.masks_from is not None and spec.use_masks_from is None:
        raise ValueError(f"--masks-from is not an option of {spec.display_name} runs")
    if spec.check_eval is not None:
        spec.check_eval(args, args.run_dir)
    out = check_output_file(args.out)
    for path in (out, per_image_path(out)):  # refused before any work: no new grid is left
        check_existing_metrics(path)
    pica_mi.set_variant(args.variant)
    method = spec.open_run(args.run_dir, getattr(args, spec.data_option, None),
                           load_weights=True, progress=not args.quiet, args=args)
    if args.masks_from is not None:
        spec.use_masks_from(method, args.masks_from)
    grid = out.with_name(f"{out.stem}_{args.split}_grid.png")
    summary, per_image = methods.evaluate(spec, method, args.split, args, args.max_images,
                                          grid_path=grid, progress=not args.quiet,
                                          lpips=None if args.lpips == "none" else args.lpips)
    if spec.finish_summary is not None:
        summary = spec.finish_summary(summary, method, args)
    write_metrics_json(out, {args.split: summary}, {args.split: per_image})
    lp = f", LPIPS ({args.lpips}) {summary['lpips']:.4f}" if "lpips" in summary else ""
    views = f" ({summary['views']} views)" if "views" in summary else ""
    print(f"{args.split}{views}: MSE {summary['mse']:.2f}, PSNR {summary['psnr']:.2f} dB, "
          f"SSIM {summary['ssim']:.4f}{lp} over {summary['n_images']} images -> {out}, {grid}")
    return 0
