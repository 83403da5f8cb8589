"""``pica-mi report METHOD``: comparison tables of fitted runs of one method, for every
registered method that has a report (``pva``: the paper's Table 1 comparison and the views
ablation, from PVA, mean-pooling and cNeRF runs evaluated on the unseen identities with the
same conditioning cameras; ``report.md``, ``report.json``, ``views.png`` and one image grid per
run in ``--out``)."""
from __future__ import annotations


def add_parser(sub) -> None:
    from pica_mi import methods

    p = sub.add_parser("report", help="comparison tables of fitted runs", description=__doc__)
    msub = p.add_subparsers(dest="method", required=True, metavar="METHOD")
    for spec in methods.methods().values():
        if spec.report is None:
            continue
        mp = msub.add_parser(spec.name, help=f"compare {spec.name} runs")
        spec.add_report_arguments(mp)
        mp.set_defaults(run=run)


def run(args) -> int:
    from pica_mi import methods

    return methods.get(args.method).report(args)
