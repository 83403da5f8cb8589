"""Which ``pica-mi prepare`` mask settings come closest to the true masks: the IoU (both masks
thresholded at 0.5) of the estimate against the truth for each ``--refine`` (none, selfie) and
``--dilate`` in pixels, on every ``--every``-th view of each capture pair, with the default
soft band.

Each ``--pair LABEL=REAL:TRUTH`` is a capture in the real Multiface layout (``python -m
pica_mi.synth.real_layout TRUTH REAL``, masks not needed) and the synthetic capture it came
from: the default capture (whose tracked mesh is the rendered head's own coarse mesh, so its
silhouette is nearly exact) and one synthesized with ``--hair-volume on`` (hair shells the
tracked mesh does not have, as a real tracker's mesh has no hair).

Usage: python benchmarks/mask_settings.py --pair default=out/real:out/capture
       --pair hair=out/real_hair:out/capture_hair [--dilate 0 1.3 2.6 5.1 10.2]
       [--every 5] --out masks.json
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _result import _commit  # noqa: E402


def main(argv=None) -> int:
    from pica_mi.capture import Capture
    from pica_mi.capture import prepare as P

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pair", action="append", required=True, metavar="LABEL=REAL:TRUTH")
    p.add_argument("--dilate", type=float, nargs="+", default=[0.0, 1.3, 2.6, 5.1, 10.2])
    p.add_argument("--every", type=int, default=5)
    p.add_argument("--out", required=True, type=Path)
    args = p.parse_args(argv)
    segmenter = P._Segmenter()
    refines = ["none"] + (["selfie"] if segmenter.model is not None else [])
    rows = []
    for item in args.pair:
        label, _, paths = item.partition("=")
        real_path, _, truth_path = paths.partition(":")
        real, truth = Capture.open(real_path), Capture.open(truth_path)
        defaults = P.PrepareSettings().resolved(real.cameras[real.camera_ids[0]].size)
        views = [(s, f, c) for s, f in real.frames() for c in real.camera_ids][::args.every]
        for refine in refines:
            for dilate in args.dilate:
                px = {**defaults, "dilate_px": float(dilate)}
                t0 = time.time()
                ious = []
                for s, f, c in views:
                    est = P.estimate_mask(real, s, f, c, px,
                                          segmenter if refine == "selfie" else None)
                    a, b = est >= 0.5, truth.mask(s, f, c) >= 0.5
                    ious.append((a & b).sum() / max(1, (a | b).sum()))
                ious = np.asarray(ious)
                row = {"capture": label, "refine": refine, "dilate_px": float(dilate),
                       "band_px": px["band_px"], "iou_mean": round(float(ious.mean()), 4),
                       "iou_min": round(float(ious.min()), 4),
                       "iou_p5": round(float(np.percentile(ious, 5)), 4),
                       "views": len(views),
                       "ms_per_view": round(1000 * (time.time() - t0) / len(views), 1)}
                rows.append(row)
                print(json.dumps(row), flush=True)
    segmenter.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"commit": _commit(), "pairs": args.pair, "rows": rows},
                                   indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
