"""HFA-GP's runs of one video set side by side: ``pica-mi report monocular LABEL=RUN ...
--out DIR``.

Every run (HFA-GP, its ablations, the no-prior baseline: ``fit monocular`` runs of the same
video) renders the same held-out frames: every ``every``-th frame of the held-out clips at
the video's camera (``train-view``), and those of them the capture also has from other
viewpoints at each off-view camera (``offview_yaw+20`` ...). A further baseline needs no
run: the **nearest training frame**, the training frame whose RGB-driver input is closest to
the held-out frame's (at the training view only; a frame has no other view).

Scores: 8-bit sRGB over the true head mask, as every ``eval`` (MSE, PSNR, SSIM, LPIPS
where its weights are installed), and the IoU of the rendered alpha and the mask. Frames of
one clip are not independent, so every interval is a bootstrap over **blocks** of
``block`` consecutive frames of a clip (about 1.6 s at 25 fps with the defaults), the unit
that varies; each run is set against the first, image by image, by the PSNR difference with
a block-clustered interval (:func:`pica_mi.metrics.stats.clustered_mean`).

The training view is also summarised over the **most extreme** ``large_share`` of the scored
frames (:meth:`~pica_mi.hfagp.datamanager.MonocularData.extremity`: expression and head
turn), where a fit on a few mild frames should fall behind. A run is scored through its first
driver, or through another of its drivers given as ``method.report_driver`` (``LABEL=RUN@
DRIVER`` on the command line: one shared basis scored through each driver).

Written: ``DIR/report.json`` (settings, runs, every image's record, the summaries and the
paired differences), ``DIR/report.md`` and ``DIR/frames.png`` (truth and every run at the
training view and 20 degrees off, for a few frames).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

__all__ = ["alpha_iou", "monocular_report", "VIEW_TRAIN", "NEAREST"]

VIEW_TRAIN = "train-view"
NEAREST = "nearest training frame"


def alpha_iou(alpha: np.ndarray, mask: np.ndarray, threshold: float = 0.5) -> float:
    """Intersection over union of the rendered ``alpha`` (H, W) and the true head ``mask``
    (H, W), both thresholded at ``threshold``; 1 where both are empty."""
    a, m = np.asarray(alpha) > threshold, np.asarray(mask) > threshold
    union = np.logical_or(a, m).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, m).sum() / union)


def _nearest_training_frame(data, fr):
    x = data.rgb_input(fr).reshape(-1)
    if not hasattr(data, "_train_inputs"):
        data._train_inputs = torch.stack([data.rgb_input(f).reshape(-1)
                                          for f in data.train_frames])
    return data.train_frames[int(torch.argmin((data._train_inputs - x).pow(2).sum(1)))]


def _driver(method) -> str | None:
    """The driver a report scores ``method`` through (``LABEL=RUN@DRIVER``; default its first)."""
    return getattr(method, "report_driver", None)


def _block(data, fr, block: int) -> str:
    index = data.capture.segments[fr.segment].index(fr.frame)
    return f"{fr.segment}/{index // block}"


def monocular_report(runs: dict, out, every: int = 4, block: int = 40,
                     max_frames: int | None = None, lpips: str | None = "alex",
                     large_share: float = 0.25, progress: bool = True) -> dict:
    """Score ``runs`` ({label: opened MonocularMethod}, the first the reference) as the module
    docstring says; returns the report's data."""
    from tqdm.auto import tqdm

    from pica_mi.io import atomic_write_text
    from pica_mi.metrics.image_metrics import image_metrics
    from pica_mi.metrics.stats import clustered_mean

    out = Path(out)
    labels = list(runs)
    if not labels:
        raise ValueError("report monocular needs at least one run")
    first = runs[labels[0]].data
    for label in labels[1:]:
        d = runs[label].data
        if [(f.segment, f.frame) for f in d.heldout_frames] != \
                [(f.segment, f.frame) for f in first.heldout_frames] or d.camera_id != first.camera_id:
            raise ValueError(f"run {label!r} was not fitted to the video of {labels[0]!r} "
                             f"({d.root} against {first.root})")
    frames = first.heldout_frames[::every]
    if max_frames is not None:
        frames = frames[:max_frames]
    if not frames:
        raise ValueError(f"{first.root}: no held-out frames to score")
    if not 0 < large_share <= 1:
        raise ValueError(f"large_share must be in (0, 1], got {large_share}")
    extremity = dict(zip([(f.segment, f.frame) for f in frames], first.extremity(frames)))
    large_cut = float(np.quantile(list(extremity.values()), 1 - large_share))
    view_large = f"{VIEW_TRAIN}, most extreme {100 * large_share:.0f} %"
    views = [(fr, first.camera_id) for fr in frames]
    views += [(fr, cam) for fr in frames for cam in first.offview_cameras
              if first.capture.expects_view(fr.segment, fr.frame, cam)
              and first.capture.has_image(fr.segment, fr.frame, cam)]
    try:
        metric_lpips = lpips
        if lpips is not None:
            from pica_mi.metrics.lpips import LPIPS

            metric_lpips = LPIPS(lpips)
    except FileNotFoundError:
        metric_lpips = None
    records, t0 = [], time.time()
    seconds = {}
    for label in [*labels, NEAREST]:
        t = time.time()
        for fr, cam in tqdm(views if label != NEAREST else views[:len(frames)],
                            desc=f"report {label}", unit="view", disable=not progress):
            gt = first.image(fr, cam).numpy()
            mask = first.mask(fr, cam)
            if label == NEAREST:
                near = _nearest_training_frame(first, fr)
                rgb, alpha = first.image(near).numpy(), first.mask(near)
            else:
                with torch.no_grad():
                    p = runs[label].predict(fr, cam, driver=_driver(runs[label]))
                rgb, alpha = p["rgb"], p["alpha"]
            m = image_metrics(np.clip(rgb, 0, 1), gt, None if mask is None else mask > 0.5,
                              lpips=metric_lpips)
            rec = {"run": label, "segment": fr.segment, "frame": fr.frame, "camera": cam,
                   "view": VIEW_TRAIN if cam == first.camera_id else cam,
                   "block": _block(first, fr, block),
                   "extremity": float(extremity[(fr.segment, fr.frame)]), **m}
            if mask is not None and alpha is not None:
                rec["alpha_iou"] = alpha_iou(alpha, mask)
            records.append(rec)
        seconds[label] = time.time() - t
    metrics = ["psnr", "ssim", "mse", "alpha_iou"] + (["lpips"] if metric_lpips else [])
    groups = {view: (lambda r, v=view: r["view"] == v)
              for view in dict.fromkeys(r["view"] for r in records)}
    groups[view_large] = lambda r: r["view"] == VIEW_TRAIN and r["extremity"] >= large_cut
    summary: dict = {}
    for label in [*labels, NEAREST]:
        for view, member in groups.items():
            rs = [r for r in records if r["run"] == label and member(r)]
            if not rs:
                continue
            entry = {}
            for name in metrics:
                vals = [r[name] for r in rs if name in r]
                if len(vals) == len(rs):
                    entry[name] = clustered_mean(vals, [r["block"] for r in rs]) \
                        if len({r["block"] for r in rs}) > 1 else \
                        {"mean": float(np.mean(vals)), "ci95": None, "n": len(vals)}
            summary.setdefault(label, {})[view] = entry
    paired: dict = {}
    ref = {(r["segment"], r["frame"], r["camera"]): r for r in records if r["run"] == labels[0]}
    for label in [*labels[1:], NEAREST]:
        for view, member in groups.items():
            rs = [r for r in records if r["run"] == label and member(r)]
            if len({r["block"] for r in rs}) < 2:
                continue
            diff = [ref[(r["segment"], r["frame"], r["camera"])]["psnr"] - r["psnr"] for r in rs]
            won = float(np.mean([d > 0 for d in diff]))
            paired.setdefault(label, {})[view] = {
                "psnr_gain_of_" + labels[0]: clustered_mean(diff, [r["block"] for r in rs]),
                "share_won_by_" + labels[0]: won}
    data = {"runs": {label: str(runs[label].run_dir) if hasattr(runs[label], "run_dir") else None
                     for label in labels},
            "drivers": {label: _driver(runs[label]) or runs[label].cfg.drivers[0]
                        for label in labels},
            "video": str(first.root), "every": every, "block": block,
            "frames": len(frames), "views": sorted({r["view"] for r in records}),
            "groups": list(groups), "large_share": large_share, "large_cut": large_cut,
            "metrics": metrics, "seconds": seconds, "total_seconds": time.time() - t0,
            "summary": summary, "paired": paired, "records": records}
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "report.json", json.dumps(data, indent=1))
    atomic_write_text(out / "report.md", _markdown(data, labels))
    _figure(runs, labels, first, frames, out / "frames.png")
    return data


def _fmt(entry, digits: int) -> str:
    if not entry:
        return "-"
    ci = entry.get("ci95")
    return f"{entry['mean']:.{digits}f}" + (f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"
                                            if ci else "")


def _markdown(data: dict, labels: list[str]) -> str:
    views = [VIEW_TRAIN] + [v for v in data["groups"] if v != VIEW_TRAIN]
    lines = [f"# HFA-GP runs on {Path(data['video']).name}", "",
             f"{data['frames']} held-out frames (every {data['every']}th), 8-bit sRGB over the "
             f"head mask; 95 % intervals over blocks of {data['block']} consecutive frames. "
             f"The most extreme frames: the {100 * data['large_share']:.0f} % of them with the "
             "largest expression and head turn (mean of the two ranks).", ""]
    for name, digits in (("psnr", 2), ("ssim", 3), ("lpips", 3), ("alpha_iou", 3)):
        if name not in data["metrics"]:
            continue
        lines += [f"## {name}", "", "| run | " + " | ".join(views) + " |",
                  "|---" * (len(views) + 1) + "|"]
        for label in [*labels, NEAREST]:
            row = data["summary"].get(label, {})
            lines.append(f"| {label} | " + " | ".join(_fmt(row.get(v, {}).get(name), digits)
                                                     for v in views) + " |")
        lines.append("")
    lines += [f"## PSNR gain of {labels[0]} (dB, image by image)", "",
              "| against | " + " | ".join(views) + " |", "|---" * (len(views) + 1) + "|"]
    for label, per_view in data["paired"].items():
        cells = []
        for v in views:
            e = per_view.get(v)
            cells.append("-" if e is None else
                         _fmt(e[f"psnr_gain_of_{labels[0]}"], 2) +
                         f", wins {100 * e[f'share_won_by_{labels[0]}']:.0f} %")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _figure(runs, labels, data, frames, path) -> None:
    from pica_mi.metrics.figures import image_table

    cams = [data.camera_id] + [c for c in data.offview_cameras if c.endswith("yaw+20")]
    rows, row_labels = [], []
    for fr in frames[:: max(1, len(frames) // 3)][:3]:
        for cam in cams:
            if not (data.capture.expects_view(fr.segment, fr.frame, cam)
                    and data.capture.has_image(fr.segment, fr.frame, cam)):
                continue
            row = [data.image(fr, cam).numpy()]
            with torch.no_grad():
                row += [np.clip(runs[label].predict(fr, cam, driver=_driver(runs[label]))["rgb"],
                                0, 1) for label in labels]
            rows.append(row)
            row_labels.append(f"{fr.segment} {fr.frame}\n{'train view' if cam == data.camera_id else cam}")
    if rows:
        image_table(rows, path, ["truth", *labels], labels=row_labels)
