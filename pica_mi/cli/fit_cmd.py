"""``pica-mi fit METHOD``: fit an avatar to a capture (PiCA) or a volumetric avatar model to a
multi-identity corpus (PVA, or its cNeRF baseline) with progress, checkpoints, TensorBoard and
a loss plot; ``--resume`` continues a run from its newest good checkpoint.

Data-parallel: ``torchrun --nproc-per-node N -m pica_mi.cli.main fit ...`` (``--batch`` is the
global batch and must be a multiple of N; see :mod:`pica_mi.train.distributed`)."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("fit", help="fit an avatar", description=__doc__)
    msub = p.add_subparsers(dest="method", required=True, metavar="METHOD")
    pica = msub.add_parser("pica", help="Pixel Codec Avatars on a multi-view capture")
    pica.add_argument("--capture", help="capture folder (required unless --resume)")
    pica.add_argument("--out", required=True, help="run folder")
    pica.add_argument("--config", default="small", choices=["small", "paper"])
    pica.add_argument("--iters", type=int, default=None, help="total iterations")
    pica.add_argument("--batch", type=int, default=None, help="views per step")
    pica.add_argument("--lr", type=float, default=None)
    pica.add_argument("--seed", type=int, default=0)
    pica.add_argument("--heldout-cameras", type=int, default=None,
                      help="cameras held out for evaluation (default 4)")
    pica.add_argument("--heldout-segments", type=int, default=None,
                      help="expression segments held out for evaluation (default 1)")
    pica.add_argument("--heldout-policy", default="random", choices=["random", "spread"],
                      help="random (default) or spread: farthest-point cameras over the rig, "
                           "its extreme views")
    pica.add_argument("--render-subpixels", type=int, default=None,
                      help="k: trace k x k rays per pixel, box-filtered (small config: 2)")
    pica.add_argument("--background", default=None, choices=["auto", "capture", "black"],
                      help="what the avatar is composited over: the capture's background plates "
                           "(auto: when it has them, the default) or black")
    pica.add_argument("--threads", type=int, default=None,
                      help="CPU threads for PyTorch and Dr.Jit (default: all cores; 1 is much "
                           "faster when other jobs share the cores)")
    pica.add_argument("--max-minutes", type=float, default=None,
                      help="stop (with a checkpoint) after this long")
    pica.add_argument("--checkpoint-every", type=int, default=250)
    pica.add_argument("--keep-checkpoints", type=int, default=3,
                      help="how many of the newest checkpoints to keep")
    pica.add_argument("--log-every", type=int, default=25)
    pica.add_argument("--image-every", type=int, default=1000)
    pica.add_argument("--resume", action="store_true", help="continue the run in --out")
    pica.add_argument("--quiet", action="store_true")
    pica.set_defaults(run=run_pica)

    pva = msub.add_parser("pva", help="Pixel-aligned Volumetric Avatars on a multi-identity "
                                      "corpus (or the cNeRF baseline)")
    pva.add_argument("--corpus", help="corpus folder with corpus.json (required unless --resume)")
    pva.add_argument("--out", required=True, help="run folder")
    pva.add_argument("--config", default="small", choices=["small", "paper"])
    pva.add_argument("--model", default="pva", choices=["pva", "cnerf"],
                     help="pva (default) or the cnerf baseline (NeRF on a global identity code)")
    pva.add_argument("--aggregation", default=None,
                     choices=["camera_summarized", "mean", "concat"],
                     help="how the views' features are combined (default camera_summarized)")
    pva.add_argument("--feature-net", default=None, choices=["shallow", "unet", "hourglass"],
                     help="N_feat architecture (default shallow, the paper's finding)")
    pva.add_argument("--image-skip", default=None, choices=["on", "off"],
                     help="N_feat's output layer also reads the image at full resolution "
                          "(default: on for small, off for paper)")
    pva.add_argument("--hidden", type=int, nargs="+", default=None, metavar="WIDTH",
                     help="hidden layer widths of the radiance network N (and of cNeRF's); "
                          "default 16 16 for small")
    pva.add_argument("--frequencies", type=int, default=None, metavar="L",
                     help="l, the frequencies of the positional encoding phi(X) (2^0 .. 2^(l-1) "
                          "pi over the volume cube), for PVA's and cNeRF's networks alike "
                          "(default 4 for small, 10 for paper)")
    pva.add_argument("--cf-residual", default=None, choices=["on", "off"],
                     help="N_cf adds its camera-dependent correction to each view's feature "
                          "and starts at zero (default: on for small, off for paper)")
    pva.add_argument("--cf-depth", default=None, choices=["on", "off"],
                     help="an extension: N_cf also reads the point's depth along each "
                          "conditioning camera's axis, so it can tell which view sees the point "
                          "and which sees what hides it (default: off; camera_summarized only)")
    pva.add_argument("--views", type=int, nargs="+", default=None,
                     help="conditioning view counts drawn per training sample (default 1 2 3 4; "
                          "concat uses the field's fixed count)")
    pva.add_argument("--iters", type=int, default=None, help="total iterations")
    pva.add_argument("--batch", type=int, default=None, help="images per step (default 4)")
    pva.add_argument("--samples", type=int, default=None, help="samples per ray n_s")
    pva.add_argument("--lr", type=float, default=None)
    pva.add_argument("--seed", type=int, default=0,
                     help="seeds the training and, without --splits-from, the splits")
    pva.add_argument("--splits-from", default=None, metavar="RUN",
                     help="take the held-out identities, cameras, segments and conditioning "
                          "pool from another run (its splits.json, or that file itself), so "
                          "runs of other seeds or models share one test set")
    pva.add_argument("--train-on-rest", action="store_true",
                     help="with --splits-from: train on every identity of the corpus that "
                          "those splits do not hold out (more people, the same test set)")
    pva.add_argument("--heldout-identities", type=int, default=None,
                     help="identities never trained on (default 4)")
    pva.add_argument("--heldout-cameras", type=int, default=None, help="default 6")
    pva.add_argument("--conditioning-pool", type=int, default=None,
                     help="frontal cameras conditioning views are drawn from (default 12)")
    pva.add_argument("--ray-grid", type=int, default=None,
                     help="G: one random ray per cell of a G x G grid per image (default 16)")
    pva.add_argument("--threads", type=int, default=None,
                     help="CPU threads for PyTorch and Dr.Jit (default: all cores)")
    pva.add_argument("--max-minutes", type=float, default=None,
                     help="stop (with a checkpoint) after this long")
    pva.add_argument("--checkpoint-every", type=int, default=250)
    pva.add_argument("--keep-checkpoints", type=int, default=3)
    pva.add_argument("--log-every", type=int, default=25)
    pva.add_argument("--image-every", type=int, default=1000)
    pva.add_argument("--resume", action="store_true", help="continue the run in --out")
    pva.add_argument("--quiet", action="store_true")
    pva.set_defaults(run=run_pva)


def run_pica(args) -> int:
    from pathlib import Path

    import torch

    import pica_mi
    from pica_mi.train import Trainer, TrainerConfig
    from pica_mi.train import distributed as dist

    out = Path(args.out)
    pica_mi.set_variant(args.variant)
    dist.init_from_env()
    try:
        cfg, method = _pica_method(args, out)
        tcfg = TrainerConfig(iters=args.iters or cfg.iters, lr=args.lr or cfg.lr,
                             seed=args.seed, log_every=args.log_every,
                             checkpoint_every=args.checkpoint_every,
                             keep_checkpoints=args.keep_checkpoints,
                             image_every=args.image_every, max_minutes=args.max_minutes,
                             progress=not args.quiet, lr_final=cfg.lr_final,
                             param_groups={"pixel_decoder.uv": cfg.map_lr_multiplier})
        if args.threads:
            import drjit as dr

            torch.set_num_threads(args.threads)
            dr.set_thread_count(args.threads)
        final = Trainer(out, method, tcfg).fit(resume=args.resume)
        if dist.is_main():
            print(f"run {out}: step {final.get('step')}, "
                  f"loss {final.get('loss', float('nan')):.5f}, train PSNR (linear, "
                  f"foreground) {final.get('psnr_linear', float('nan')):.2f} dB"
                  + (f", {dist.world_size()} processes" if dist.is_distributed() else ""))
        return 0
    finally:
        dist.shutdown()


def _pica_method(args, out):
    """(PiCAConfig, PiCAMethod) of a new or resumed run. Under torchrun rank 0 validates and
    writes the run folder first; the other processes then open it."""
    from pica_mi.pica.config import get_config
    from pica_mi.pica.run import RUN_FILE, create_run, open_run, read_run_info
    from pica_mi.train import distributed as dist

    if not dist.is_main():
        problem = dist.broadcast_object(None)
        if problem is not None:
            raise RuntimeError(f"rank 0 could not set up the run: {problem}")
        _, cfg = read_run_info(out)
        return cfg, open_run(out, capture_dir=args.capture, load_weights=False)
    try:
        if args.resume:
            if not (out / RUN_FILE).exists():
                raise FileNotFoundError(f"{out}: no PiCA run to resume (no {RUN_FILE})")
            _, cfg = read_run_info(out)
            method = open_run(out, capture_dir=args.capture, load_weights=False)
        else:
            if not args.capture:
                raise ValueError("--capture is required for a new fit")
            if out.exists() and any(out.iterdir()):
                raise ValueError(f"{out}: run folder is not empty (use --resume or another "
                                 "--out)")
            cfg = get_config(args.config)
            if args.batch:
                cfg.batch_size = args.batch
            if args.lr:
                cfg.lr = args.lr
            if args.iters:
                cfg.iters = args.iters
            if args.render_subpixels is not None:
                cfg.render_subpixels = args.render_subpixels
            if args.background is not None:
                cfg.background = args.background
            cfg.__post_init__()
            if args.heldout_cameras is not None:
                cfg.n_heldout_cameras = args.heldout_cameras
            if args.heldout_segments is not None:
                cfg.n_heldout_segments = args.heldout_segments
            if cfg.batch_size % dist.world_size():
                raise ValueError(f"--batch {cfg.batch_size} does not split evenly over "
                                 f"{dist.world_size()} processes")
            method = create_run(args.capture, out, cfg, seed=args.seed,
                                heldout_policy=args.heldout_policy)
    except Exception as exc:
        dist.broadcast_object(f"{type(exc).__name__}: {exc}")
        raise
    dist.broadcast_object(None)
    return cfg, method


def _pva_method(args, out):
    from pica_mi.pva.config import run_config
    from pica_mi.pva.run import RUN_FILE, create_run, open_run, read_run_info
    from pica_mi.train import distributed as dist

    if not dist.is_main():
        problem = dist.broadcast_object(None)
        if problem is not None:
            raise RuntimeError(f"rank 0 could not set up the run: {problem}")
        _, cfg = read_run_info(out)
        return cfg, open_run(out, corpus_dir=args.corpus, load_weights=False, progress=False)
    try:
        if args.resume:
            if not (out / RUN_FILE).exists():
                raise FileNotFoundError(f"{out}: no PVA run to resume (no {RUN_FILE})")
            _, cfg = read_run_info(out)
            method = open_run(out, corpus_dir=args.corpus, load_weights=False,
                              progress=not args.quiet)
        else:
            if not args.corpus:
                raise ValueError("--corpus is required for a new fit")
            if out.exists() and any(out.iterdir()):
                raise ValueError(f"{out}: run folder is not empty (use --resume or another "
                                 "--out)")
            cfg = run_config(args.config, args.model, args.aggregation, args.feature_net,
                             None if args.image_skip is None else args.image_skip == "on")
            for name, value in (("batch_size", args.batch), ("lr", args.lr),
                                ("iters", args.iters),
                                ("n_heldout_identities", args.heldout_identities),
                                ("n_heldout_cameras", args.heldout_cameras),
                                ("conditioning_pool", args.conditioning_pool),
                                ("ray_grid", args.ray_grid)):
                if value is not None:
                    setattr(cfg, name, value)
            if args.views:
                cfg.train_views = tuple(args.views)
            if args.hidden:
                if min(args.hidden) < 1:
                    raise ValueError(f"--hidden widths must be >= 1, got {args.hidden}")
                cfg.field.hidden = cfg.cnerf.hidden = tuple(args.hidden)
                if max(cfg.field.skips + cfg.cnerf.skips, default=0) >= len(args.hidden):
                    cfg.field.skips = cfg.cnerf.skips = ()
            if args.frequencies is not None:
                if args.frequencies < 1:
                    raise ValueError(f"--frequencies must be >= 1, got {args.frequencies}")
                cfg.field.n_frequencies = cfg.cnerf.n_frequencies = args.frequencies
            if args.cf_residual is not None:
                cfg.field.cf_residual = args.cf_residual == "on"
            if args.cf_depth is not None:
                cfg.field.cf_depth = args.cf_depth == "on"
            cfg.field.__post_init__()
            if args.samples:
                cfg.volume.n_samples = args.samples
            cfg.__post_init__()
            if cfg.batch_size % dist.world_size():
                raise ValueError(f"--batch {cfg.batch_size} does not split evenly over "
                                 f"{dist.world_size()} processes")
            splits = None
            if args.train_on_rest and not args.splits_from:
                raise ValueError("--train-on-rest needs --splits-from (the splits whose "
                                 "held-out people stay held out)")
            if args.splits_from:
                from pathlib import Path

                from pica_mi.pva.datamanager import PVASplits, read_corpus

                src = Path(args.splits_from)
                splits = PVASplits.load(src / "splits.json" if src.is_dir() else src)
                if args.train_on_rest:
                    splits = splits.training_on_the_rest(read_corpus(args.corpus)[1])
            method = create_run(args.corpus, out, cfg, seed=args.seed, progress=not args.quiet,
                                splits=splits)
    except Exception as exc:
        dist.broadcast_object(f"{type(exc).__name__}: {exc}")
        raise
    dist.broadcast_object(None)
    return cfg, method


def run_pva(args) -> int:
    from pathlib import Path

    import torch

    import pica_mi
    from pica_mi.train import Trainer, TrainerConfig
    from pica_mi.train import distributed as dist

    out = Path(args.out)
    pica_mi.set_variant(args.variant)
    dist.init_from_env()
    try:
        if args.threads:
            import drjit as dr

            torch.set_num_threads(args.threads)
            dr.set_thread_count(args.threads)
        cfg, method = _pva_method(args, out)
        tcfg = TrainerConfig(iters=args.iters or cfg.iters, lr=args.lr or cfg.lr,
                             seed=args.seed, log_every=args.log_every,
                             checkpoint_every=args.checkpoint_every,
                             keep_checkpoints=args.keep_checkpoints,
                             image_every=args.image_every, max_minutes=args.max_minutes,
                             progress=not args.quiet, lr_final=cfg.lr_final)
        final = Trainer(out, method, tcfg).fit(resume=args.resume)
        if dist.is_main():
            print(f"run {out}: {cfg.model} ({cfg.field.aggregation if cfg.model == 'pva' else 'global code'}), "
                  f"step {final.get('step')}, loss {final.get('loss', float('nan')):.5f}, "
                  f"train PSNR (linear, sampled rays) {final.get('psnr_linear', float('nan')):.2f} dB")
        return 0
    finally:
        dist.shutdown()
