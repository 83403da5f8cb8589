"""Two ``report prior`` runs of the same held-out people set against each other image by
image (e.g. the default prior against the quarter-data prior: does more data help?): per
stage (inversion, PTI) and camera set, the MSE ratio B / A and the PSNR difference A - B
with 95 % bootstrap intervals clustered by person (:mod:`pica_mi.metrics.stats`).

The camera sets: the report's ``heldout_cameras`` (no person was trained on them: the
headline) and ``other_cameras`` (all but the inputs), and ``validation_cameras``, the other
cameras less the held-out ones (cameras the prior trained on, other people's): where a
setting of inversion or PTI is chosen, so that the held-out cameras stay a test.

Usage: python benchmarks/prior_reports.py A=REPORT.json B=REPORT.json [--json F]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from _result import _commit

from pica_mi.metrics.stats import clustered_bootstrap, clustered_mean


def camera_sets(record: dict) -> list[str]:
    sets = list(record["camera_sets"])
    if "other_cameras" in sets and "heldout_cameras" not in sets:
        sets.append("validation_cameras")
    return sets


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("a", metavar="A=REPORT")
    ap.add_argument("b", metavar="B=REPORT")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    (la, pa), (lb, pb) = (x.split("=", 1) for x in (args.a, args.b))
    ra, rb = (json.loads(Path(p).read_text()) for p in (pa, pb))
    if ra["people"] != rb["people"] or ra["input_cameras"] != rb["input_cameras"]:
        raise SystemExit("the reports score other people or other input cameras")
    by_name = {r["name"]: r for r in rb["per_image"]}
    out = {"a": {"label": la, "report": pa, "prior": ra["prior"]},
           "b": {"label": lb, "report": pb, "prior": rb["prior"]}, "comparisons": {}}
    for stage in ("inversion", "pti"):
        for cams in ("heldout_cameras", "other_cameras", "validation_cameras"):
            rows = [(r, by_name[r["name"]]) for r in ra["per_image"]
                    if r["stage"] == stage and cams in camera_sets(r) and r["name"] in by_name]
            if len(rows) < 2:
                continue
            people = [r["identity"] for r, _ in rows]
            mse_a = np.array([r["mse"] for r, _ in rows])
            mse_b = np.array([s["mse"] for _, s in rows])
            gain = [r["psnr"] - s["psnr"] for r, s in rows]
            boot = clustered_bootstrap(mse_b, mse_a, people)
            out["comparisons"][f"{stage}/{cams}"] = {
                "images": len(rows), "people": len(set(people)),
                f"psnr_{la}": float(np.mean([r["psnr"] for r, _ in rows])),
                f"psnr_{lb}": float(np.mean([s["psnr"] for _, s in rows])),
                f"mse_ratio_{lb}_over_{la}": boot["ratio"],
                "ratio_ci95": boot["ratio_ci95"],
                f"psnr_gain_of_{la}": clustered_mean(gain, people),
                f"share_{la}_better": float(np.mean(mse_a < mse_b))}
    out["commit"] = _commit()
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
