"""How close ``pica-mi prepare``'s estimates are to the truth, and what they cost a fit.

``--estimated`` is a capture (or corpus) in the real Multiface layout after ``pica-mi
prepare`` (``python -m pica_mi.synth.real_layout`` of ``--truth``, then prepared); ``--truth``
the synthetic capture (or corpus) it came from, with its exact masks and plates.

* **Masks**: IoU of the estimate against the true mask (both thresholded at 0.5), over every
  view (or every ``--every``-th), mean / min / 5th percentile, per person for a corpus.
* **Plates**: PSNR (8-bit sRGB, the whole image and the pixels some frame shows) of each
  camera's estimated plate against its true plate, and against the true plate as the camera
  records it (the synthetic stage's per-camera gain and bias, from the manifest): an estimate
  from the frames carries that colour, as a real plate photographed by the camera would.
* **PVA's own estimate** (``--pva-run RUN``, a corpus): PVA initialises its background model
  from the mean of the pixels outside the (here estimated) head masks over every training
  person's frames (``PVADataManager.initial_backgrounds``); its PSNR against the true plates
  as recorded, beside the per-person plates ``prepare`` wrote.
* **Fits** (``--run LABEL=METRICS.json``, each written by ``pica-mi eval ... --masks-from
  TRUTH``): each split's PSNR / MSE / SSIM / LPIPS, and the difference of every run from the
  first one named.

Usage: python benchmarks/prepared_capture.py --estimated DIR --truth DIR [--every K]
       [--run LABEL=METRICS.json ...] --out report.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _result import _commit  # noqa: E402


def _people(root: Path) -> list[tuple[str, Path]]:
    if (root / "corpus.json").is_file():
        names = json.loads((root / "corpus.json").read_text())["identities"]
        return [(n, root / n) for n in names]
    return [("", root)]


def _iou(a, b) -> float:
    a, b = a >= 0.5, b >= 0.5
    return float((a & b).sum() / max(1, (a | b).sum()))


def _psnr(a, b, where=None) -> float:
    from pica_mi.capture.images import linear_to_srgb

    e = (linear_to_srgb(np.clip(a, 0, 1)) - linear_to_srgb(np.clip(b, 0, 1))) ** 2
    e = e.mean() if where is None else e[where].mean()
    return float(10 * np.log10(1.0 / max(e, 1e-12)))


def _summary(values) -> dict:
    v = np.asarray(values, np.float64)
    return {"mean": round(float(v.mean()), 4), "min": round(float(v.min()), 4),
            "p5": round(float(np.percentile(v, 5)), 4), "n": int(v.size)}


def measure(estimated: Path, truth: Path, every: int = 1) -> dict:
    from pica_mi.capture import Capture

    record = json.loads((estimated / _people(estimated)[0][1].name / "prepare.json").read_text()
                        if (estimated / "corpus.json").is_file()
                        else (estimated / "prepare.json").read_text())
    ious, per_person, plates = [], {}, {"whole": [], "seen": [], "whole_as_recorded": [],
                                         "seen_as_recorded": [], "hole_fraction": []}
    for name, est_root in _people(estimated):
        est = Capture.open(est_root)
        tru = Capture.open(truth / name if name else truth)
        views = [(s, f, c) for s, f in est.frames() for c in est.camera_ids
                 if est.has_image(s, f, c)][::every]
        mine = [_iou(est.mask(*v), tru.mask(*v)) for v in views]
        ious += mine
        if name:
            per_person[name] = round(float(np.mean(mine)), 4)
        colours = tru.manifest.get("cameras", {})
        prep = json.loads((est_root / "prepare.json").read_text())
        for c in est.camera_ids:
            plate, true_plate = est.background(c), tru.background(c)
            if plate is None or true_plate is None:
                continue
            hole = prep["background_hole_fraction"].get(c)
            recorded = true_plate
            if c in colours:
                recorded = np.clip(true_plate * np.asarray(colours[c]["gain"])
                                   + np.asarray(colours[c]["bias"]), 0, 1)
            # the pixels some frame shows: where the plate is not inpainted
            seen = _seen_pixels(est, c, prep["settings"])
            plates["whole"].append(_psnr(plate, true_plate))
            plates["seen"].append(_psnr(plate, true_plate, seen))
            plates["whole_as_recorded"].append(_psnr(plate, recorded))
            plates["seen_as_recorded"].append(_psnr(plate, recorded, seen))
            if hole is not None:
                plates["hole_fraction"].append(hole)
    out = {"masks_iou": _summary(ious), "plates_psnr_db": {k: _summary(v) for k, v in
                                                            plates.items() if v},
           "prepare_settings": record["settings"]}
    if per_person:
        out["masks_iou_per_person"] = per_person
    return out


def pva_initial_background(estimated: Path, truth: Path, run: Path) -> dict:
    from pica_mi.capture import Capture
    from pica_mi.pva.datamanager import PVADataManager, PVASplits

    splits = PVASplits.load(run / "splits.json")
    data = PVADataManager(estimated, splits)
    initial, _ = data.initial_backgrounds(progress=False)
    tru = Capture.open(truth / splits.train_identities[0])
    colours = tru.manifest.get("cameras", {})
    psnrs = []
    for k, c in enumerate(data.camera_ids):
        plate = tru.background(c)
        if c in colours:
            plate = np.clip(plate * np.asarray(colours[c]["gain"])
                            + np.asarray(colours[c]["bias"]), 0, 1)
        psnrs.append(_psnr(initial[k].permute(1, 2, 0).numpy(), plate))
    return {"whole_as_recorded": _summary(psnrs),
            "people_pooled": len(splits.train_identities)}


def _seen_pixels(capture, cam: str, settings: dict) -> np.ndarray:
    import cv2

    from pica_mi.capture.prepare import _disk, _posed_vertices, mesh_silhouette

    faces = capture.mesh_topology()[0]
    camera = capture.camera(cam)
    seen = np.zeros((camera.height, camera.width), bool)
    for s, f in capture.frames():
        sil = mesh_silhouette(camera, _posed_vertices(capture, s, f), faces, 1)
        head = cv2.dilate((sil > 0).astype(np.uint8), _disk(settings["plate_margin_px"]))
        seen |= ~head.astype(bool)
    return seen


def fits(runs: list[str]) -> dict:
    table: dict = {}
    for item in runs:
        label, _, path = item.partition("=")
        if not path:
            raise SystemExit(f"--run needs LABEL=METRICS.json, got {item!r}")
        metrics = json.loads(Path(path).read_text())
        table[label] = {split: {k: v for k, v in m.items() if k in
                                ("psnr", "mse", "ssim", "lpips", "mse_face", "n_images")}
                        for split, m in metrics.items()}
    first = next(iter(table.values()), {})
    for label, splits in table.items():
        for split, m in splits.items():
            ref = first.get(split, {})
            for key in ("psnr", "mse", "mse_face"):
                if key in m and key in ref:
                    m[f"{key}_minus_{next(iter(table))}"] = round(m[key] - ref[key], 4)
    return table


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--estimated", required=True, type=Path)
    p.add_argument("--truth", required=True, type=Path)
    p.add_argument("--every", type=int, default=1, help="score every K-th view")
    p.add_argument("--run", action="append", default=[], metavar="LABEL=METRICS.json")
    p.add_argument("--pva-run", type=Path, default=None,
                   help="a PVA run fitted on --estimated: score its initial background")
    p.add_argument("--out", required=True, type=Path)
    args = p.parse_args(argv)
    report = {"estimated": str(args.estimated), "truth": str(args.truth), "commit": _commit(),
              **measure(args.estimated, args.truth, args.every), "fits": fits(args.run)}
    if args.pva_run is not None:
        report["pva_initial_background_psnr_db"] = pva_initial_background(
            args.estimated, args.truth, args.pva_run)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps({k: report[k] for k in ("masks_iou", "plates_psnr_db")}, indent=1))
    for label, splits in report["fits"].items():
        for split, m in splits.items():
            print(f"{label:>12s} {split}: PSNR {m.get('psnr', float('nan')):.2f} dB "
                  f"(MSE {m.get('mse', float('nan')):.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
