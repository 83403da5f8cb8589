"""``pica-mi report pva``: the paper's Table 1 comparison and the views ablation, from fitted
runs (PVA with camera-summarized features, PVA with mean pooling, cNeRF, ...), evaluated on the
unseen identities with the same conditioning cameras. Writes ``report.md``, ``report.json``,
``views.png`` and one image grid per run into ``--out``."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("report", help="comparison tables of fitted runs", description=__doc__)
    msub = p.add_subparsers(dest="method", required=True, metavar="METHOD")
    pva = msub.add_parser("pva", help="PVA Table 1 and the views ablation")
    pva.add_argument("runs", nargs="+", metavar="LABEL=RUN",
                     help="runs to compare, each as label=run-folder (or a folder: its name "
                          "is the label); label=run-folder@N renders that run with N samples "
                          "per ray")
    pva.add_argument("--out", required=True, help="output folder")
    pva.add_argument("--views", type=int, nargs="+", default=[1, 2, 3, 4],
                     help="conditioning view counts of the ablation (default 1 2 3 4)")
    pva.add_argument("--table-views", type=int, default=2,
                     help="views of the main table (default 2, as in the paper)")
    pva.add_argument("--max-images", type=int, default=None)
    pva.add_argument("--lpips", default="alex", choices=["alex", "vgg", "none"])
    pva.add_argument("--corpus", default=None, help="corpus folder, if it moved")
    pva.add_argument("--samples", type=int, default=None,
                     help="samples per ray for every run's renders (default: each run's "
                          "training n_s)")
    pva.add_argument("--reuse", action="store_true",
                     help="read back evaluations already made of the same checkpoints "
                          "(kept in RUN/evaluations/) instead of making them again")
    pva.add_argument("--quiet", action="store_true")
    pva.set_defaults(run=run_pva)


def run_pva(args) -> int:
    from pathlib import Path

    import pica_mi
    from pica_mi.pva.report import pva_report
    from pica_mi.pva.run import is_pva_run

    runs, samples = {}, {}
    if args.samples is not None and args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}")
    for item in args.runs:
        label, _, path = item.partition("=") if "=" in item else (Path(item).name, "", item)
        n = args.samples
        head, at, tail = path.rpartition("@")
        if at and not is_pva_run(path):
            if not tail.isdigit() or int(tail) < 1:
                raise ValueError(f"{item}: samples per ray after '@' must be a count >= 1")
            path, n = head, int(tail)
        if not is_pva_run(path):
            raise FileNotFoundError(f"{path}: not a PVA run (no pva.json)")
        if label in runs:
            raise ValueError(f"label {label!r} given twice")
        runs[label], samples[label] = path, n
    if min(args.views) < 1 or args.table_views < 1:
        raise ValueError("view counts must be >= 1")
    pica_mi.set_variant(args.variant)
    data = pva_report(runs, args.out, tuple(args.views), args.table_views, args.max_images,
                      None if args.lpips == "none" else args.lpips, args.corpus,
                      progress=not args.quiet, reuse=args.reuse, n_samples=samples)
    print((Path(args.out) / "report.md").read_text())
    return 0 if data["table"] else 1
