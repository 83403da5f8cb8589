"""What the held-out cameras' colour from their plates does to a PVA or cNeRF run's score: the
unseen-identity MSE at ``--views`` views with each test camera's gain and bias read from its
plate (``--heldout-colour plates``, :mod:`pica_mi.pva.colour`) and with gain 1, bias 0 (what
runs before it used), and the response errors of both against the synthetic truth.

Usage: python benchmarks/pva_heldout_colour.py LABEL=RUN ... [--views 2] [--threads 1]
       --out colour.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _result import _commit  # noqa: E402


def main(argv=None) -> int:
    import drjit as dr

    import pica_mi
    from pica_mi.pva.run import evaluate, open_run

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", metavar="LABEL=RUN")
    p.add_argument("--views", type=int, default=2)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", required=True, type=Path)
    args = p.parse_args(argv)
    pica_mi.set_variant()
    if args.threads:
        dr.set_thread_count(args.threads)
    rows = {}
    for item in args.runs:
        label, _, run = item.partition("=")
        method = open_run(run, progress=False)
        estimated = method.heldout_colour
        plates, _ = evaluate(method, "unseen-identities", args.views, progress=False,
                             lpips=None)
        method.model.colour.estimates.clear()
        gain_1, _ = evaluate(method, "unseen-identities", args.views, progress=False,
                             lpips=None)
        rows[label] = {"model": method.cfg.model, "mse_plates": plates["mse"],
                       "mse_gain_1": gain_1["mse"], "mse_face_plates": plates.get("mse_face"),
                       "mse_face_gain_1": gain_1.get("mse_face"), "images": plates["n_images"],
                       "response_error": estimated.get("response_error"),
                       "response_error_of_gain_1": estimated.get("response_error_of_gain_1")}
        print(label, json.dumps(rows[label]), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"commit": _commit(), "views": args.views, "runs": rows},
                                   indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
