"""``pica-mi fit METHOD``: fit a registered method (``pica``: an avatar of one capture; ``pva``:
a volumetric avatar model of a multi-identity corpus, or its cNeRF baseline) with progress,
checkpoints, TensorBoard and a loss plot; ``--resume`` continues a run from its newest good
checkpoint. ``pica-mi fit --help`` lists the registered methods.

Data-parallel: ``torchrun --nproc-per-node N -m pica_mi.cli.main fit ...`` (``--batch`` is the
global batch and must be a multiple of N; see :mod:`pica_mi.train.distributed`)."""
from __future__ import annotations


def add_parser(sub) -> None:
    from pica_mi import methods

    p = sub.add_parser("fit", help="fit an avatar", description=__doc__)
    msub = p.add_subparsers(dest="method", required=True, metavar="METHOD")
    for spec in methods.methods().values():
        mp = msub.add_parser(spec.name, help=spec.help, description=spec.help)
        methods.add_fit_arguments(mp, spec)
        mp.set_defaults(run=run)


def _set_up(spec, args, out):
    """The method of a new or resumed run. Everything the command line says is validated
    before the run folder is touched; under torchrun rank 0 writes the folder first and the
    other processes then open it."""
    from pica_mi import methods
    from pica_mi.io import check_output_folder
    from pica_mi.train import distributed as dist

    if not dist.is_main():
        problem = dist.broadcast_object(None)
        if problem is not None:
            raise RuntimeError(f"rank 0 could not set up the run: {problem}")
        return spec.open_run(out, args.data, load_weights=False, progress=False, args=args)
    try:
        if args.resume:
            if not spec.is_run(out):
                raise FileNotFoundError(f"{out}: no {spec.display_name} run to resume (no "
                                        f"{spec.run_file})")
            method = spec.open_run(out, args.data, load_weights=False,
                                   progress=not args.quiet, args=args)
            methods.trainer_config(spec, method.cfg, args)
        else:
            if not args.data:
                raise ValueError(f"--{spec.data_option} is required for a new fit")
            check_output_folder(out)
            if out.exists() and any(out.iterdir()):
                raise ValueError(f"{out}: run folder is not empty (use --resume or another "
                                 "--out)")
            cfg = spec.new_config(args)
            methods.trainer_config(spec, cfg, args)
            if cfg.batch_size % dist.world_size():
                raise ValueError(f"--batch {cfg.batch_size} does not split evenly over "
                                 f"{dist.world_size()} processes")
            method = spec.create_run(args, out, cfg)
    except Exception as exc:
        dist.broadcast_object(f"{type(exc).__name__}: {exc}")
        raise
    dist.broadcast_object(None)
    return method


def run(args) -> int:
    from pathlib import Path

    import pica_mi
    from pica_mi import methods
    from pica_mi.train import Trainer
    from pica_mi.train import distributed as dist

    spec = methods.get(args.method)
    methods.check_positive("threads", args.threads)
    out = Path(args.out)
    pica_mi.set_variant(args.variant)
    dist.init_from_env()
    try:
        pica_mi.set_threads(args.threads)
        method = _set_up(spec, args, out)
        final = Trainer(out, method, methods.trainer_config(spec, method.cfg, args)).fit(
            resume=args.resume)
        if dist.is_main():
            line = spec.summary(method.cfg, final) if spec.summary else \
                f"step {final.get('step')}, loss {final.get('loss', float('nan')):.5f}"
            print(f"run {out}: {line}"
                  + (f", {dist.world_size()} processes" if dist.is_distributed() else ""))
        return 0
    finally:
        dist.shutdown()
