"""People the prior never saw, through inversion and pivotal tuning: ``pica-mi report prior
PRIOR --out DIR``.

For each held-out person of the prior's splits (``PRIOR/splits.json``): ``n_views`` input
images of one frame (the neutral expression by default) at the most frontal training
cameras (:func:`input_cameras`) are inverted into W+ with the generator frozen, then the
generator is tuned around that pivot (PTI, :mod:`pica_mi.prior.invert`). Both are scored
at cameras the person was never seen from, on 8-bit sRGB over the head mask, as every
``eval``: the prior's held-out cameras (``heldout_cameras``, the headline) and every other
camera but the inputs (``other_cameras``; with references, their input cameras are left
out too, so that every method is scored on views none of them saw). Optional reference runs (PVA, cNeRF: ``pica-mi fit
pva --corpus`` on the same corpus, with the same people held out) render the same frames at
the same cameras from ``reference_views`` input views.

Intervals: each figure's mean has a 95% bootstrap interval over the people (the unit that
varies; an image's error depends on the person far more than on the camera), and PTI is
compared with inversion on the same images by a bootstrap clustered by person
(:mod:`pica_mi.metrics.stats`).

Written: ``DIR/report.json`` (settings, people, cameras, timings, per stage and camera set
the summary with intervals and the per-person means, every image's record),
``DIR/report.md`` (the tables), ``DIR/heldout_people.png`` (per person: an input, the
truth at a held-out camera, inversion, PTI and each reference there) and
``DIR/latents/<person>.pt`` (the inverted W+ latents, (num_ws, latent_dim)).
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from pica_mi.prior.invert import InversionConfig

__all__ = ["HeldoutConfig", "input_cameras", "heldout_report"]

#: the camera sets a report scores, in the order of its tables
CAMERA_SETS = ("heldout_cameras", "other_cameras")


@dataclass(frozen=True)
class HeldoutConfig:
    """``n_views``: input images per person (1: the issue's one frontal image);
    ``segment``: the expression inverted (None: the neutral one, else the first);
    ``frontal_pool``: how many of the most frontal training cameras the inputs are drawn
    from (the first, then farthest-point picks); ``max_people``: the first N held-out
    people only (None: all); ``reference_views``: input views of the reference runs."""

    n_views: int = 1
    segment: str | None = None
    frontal_pool: int = 6
    max_people: int | None = None
    reference_views: int = 2
    inversion: InversionConfig = field(default_factory=InversionConfig)

    def __post_init__(self):
        for name, option in (("n_views", "--views"), ("frontal_pool", "frontal_pool"),
                             ("reference_views", "--reference-views")):
            if getattr(self, name) < 1:
                raise ValueError(f"{option} must be >= 1, got {getattr(self, name)}")
        if self.max_people is not None and self.max_people < 1:
            raise ValueError(f"--max-people must be >= 1, got {self.max_people}")


def input_cameras(data, n: int, pool: int) -> list[str]:
    """``n`` input cameras: the most frontal training camera, then farthest-point picks among
    the ``pool`` most frontal (:func:`pica_mi.pva.datamanager.spread_subset`)."""
    from pica_mi.pva.datamanager import frontal_order, spread_subset

    order = frontal_order(data.cameras, list(data.splits.train_cameras))
    candidates = order[:max(pool, n)]
    if n > len(candidates):
        raise ValueError(f"{n} input views asked for, the prior has {len(candidates)} "
                         "training cameras")
    return spread_subset(data.cameras, candidates, n)


def _segment(method, name: str | None) -> str:
    segs = list(method.data.captures[method.data.splits.heldout_identities[0]].segments)
    if name is not None:
        if name not in segs:
            raise ValueError(f"no segment {name!r} in the corpus ({', '.join(segs)})")
        return name
    return next((s for s in segs if "neutral" in s.lower()), segs[0])


def _plate(data, person: str, cam: str) -> np.ndarray:
    bg = data.captures[person].background(cam)
    W, H = data.size
    return np.zeros((H, W, 3), np.float32) if bg is None else \
        np.asarray(bg, np.float32)[..., :3]


def _open_references(references: dict, people: list[str], corpus_dir) -> dict:
    """label -> an opened PVA / cNeRF run that never trained on ``people``."""
    from pica_mi.pva.run import open_run as open_pva

    opened = {}
    for label, run in references.items():
        ref = open_pva(run, corpus_dir=corpus_dir, progress=False)
        seen = sorted(set(people) - set(ref.data.splits.heldout_identities))
        if seen:
            raise ValueError(f"reference {label} ({run}) was trained on {seen[:3]}, people "
                             "the prior holds out: fit it with the same --heldout-identities "
                             "and --seed on the same corpus")
        opened[label] = ref
    return opened


def _view(record: dict) -> str:
    """A record's image without its stage: ``person/segment/frame/camera``."""
    return record["name"].split("/", 1)[1]


def _summaries(records: list[dict], stages: list[str], metrics: list[str]) -> dict:
    """stage -> camera set -> metric -> clustered mean (+ PTI against inversion)."""
    from pica_mi.metrics.stats import clustered_bootstrap, clustered_mean

    out = {}
    for stage in stages:
        out[stage] = {}
        for cset in CAMERA_SETS:
            rows = [r for r in records if r["stage"] == stage and cset in r["camera_sets"]]
            if not rows:
                continue
            people = [r["identity"] for r in rows]
            entry = {"n_images": len(rows), "n_people": len(set(people))}
            for m in metrics:
                vals = [r[m] for r in rows]
                entry[m] = clustered_mean(vals, people) if len(set(people)) > 1 else \
                    {"mean": float(np.mean(vals)), "ci95": None, "n": len(vals),
                     "n_clusters": 1, "cluster_means": {people[0]: float(np.mean(vals))}}
            out[stage][cset] = entry
    if "inversion" in out and "pti" in out:
        for cset in CAMERA_SETS:
            inv = {_view(r): r for r in records if r["stage"] == "inversion"
                   and cset in r["camera_sets"]}
            pti = [r for r in records if r["stage"] == "pti" and cset in r["camera_sets"]]
            if len({r["identity"] for r in pti}) > 1:
                out["pti"][cset]["against_inversion_mse"] = clustered_bootstrap(
                    [r["mse"] for r in pti], [inv[_view(r)]["mse"] for r in pti],
                    [r["identity"] for r in pti])
    return out


def heldout_report(method, cfg: HeldoutConfig, out, prior_dir=None, references=None,
                   corpus_dir=None, lpips: str | None = "alex", progress: bool = True) -> dict:
    """Invert and tune every held-out person of the prior ``method``
    (:class:`~pica_mi.prior.method.PriorMethod`), score them and write the report files
    (module docstring); returns what ``report.json`` holds."""
    from tqdm.auto import tqdm

    from pica_mi.io import atomic_path, atomic_write_text
    from pica_mi.metrics import MetricsAccumulator, image_table
    from pica_mi.prior.invert import invert, pivotal_tuning
    from pica_mi.pva.datamanager import Sample

    d = method.data
    people = list(d.splits.heldout_identities)[:cfg.max_people]
    if not people:
        raise ValueError("the prior holds out no people (fit it with --heldout-identities N)")
    seg = _segment(method, cfg.segment)
    inputs = input_cameras(d, cfg.n_views, cfg.frontal_pool)
    ref_inputs = input_cameras(d, cfg.reference_views, cfg.frontal_pool)
    refs = _open_references(references or {}, people, corpus_dir)
    inputs_of_any = set(inputs) | (set(ref_inputs) if refs else set())
    targets = [c for c in d.camera_ids if c not in inputs_of_any]
    if not targets:
        raise ValueError("every camera is an input: nothing left to score")
    out = Path(out)
    (out / "latents").mkdir(parents=True, exist_ok=True)
    gen = method.model.generator
    stages = ["inversion", "pti", *refs]
    acc = MetricsAccumulator(lpips=lpips)
    rows, labels, captions, timings = [], [], [], {}
    show_cam = d.splits.heldout_cameras[0] if d.splits.heldout_cameras else targets[0]
    for person in tqdm(people, desc="held-out people", unit="person", disable=not progress):
        frame = d.frames(person, [seg])[0][1]
        pose = d.head_pose(person, seg, frame)
        cams = [d.cameras[c] for c in inputs]
        images = [d.image(person, seg, frame, c).numpy() for c in inputs]
        plates = [_plate(d, person, c) for c in inputs]
        t0 = time.time()
        ws, inv_history = invert(gen, images, cams, pose, cfg.inversion, backgrounds=plates)
        t1 = time.time()
        tuned, pti_history = pivotal_tuning(gen, ws, images, cams, pose, cfg.inversion,
                                            backgrounds=plates)
        t2 = time.time()
        with atomic_path(out / "latents" / f"{person}.pt") as tmp:
            torch.save(ws.cpu(), tmp)
        timings[person] = {"inversion_s": round(t1 - t0, 2), "pti_s": round(t2 - t1, 2),
                           "inversion_steps": len(inv_history) * cfg.inversion.check_every,
                           "pti_steps": len(pti_history) * cfg.inversion.check_every}
        renderers = {"inversion": gen, "pti": tuned}
        shown = {}
        for cam in targets:
            gt = d.image(person, seg, frame, cam).numpy()
            mask = d.mask(person, seg, frame, cam)
            plate = _plate(d, person, cam)
            sets = [s for s, ok in (("heldout_cameras", cam in d.splits.heldout_cameras),
                                    ("other_cameras", True)) if ok]
            for stage in stages:
                if stage in renderers:
                    with torch.no_grad():
                        o = renderers[stage].synthesize(ws, d.cameras[cam], pose)
                    rgb = o["rgb"].cpu().numpy()
                    rgb = rgb + (1.0 - o["alpha"].cpu().numpy())[..., None] * plate
                else:
                    rgb = refs[stage].predict(Sample(person, seg, frame, ref_inputs, cam))["rgb"]
                rec = acc.add(f"{stage}/{person}/{seg}/{frame}/{cam}", rgb, gt, mask,
                              stage=stage, identity=person, segment=seg, frame=frame,
                              camera=cam, camera_sets=sets)
                if cam == show_cam:
                    shown[stage] = (rgb, f"{rec['psnr']:.2f} dB")
            if cam == show_cam:
                shown["gt"] = gt
        rows.append([images[0], shown["gt"], *[shown[s][0] for s in stages]])
        captions.append(["", "", *[shown[s][1] for s in stages]])
        labels.append(person)
    records = acc.per_image()
    metrics = ["mse", "psnr", "ssim"] + (["lpips"] if records and "lpips" in records[0] else [])
    summary = _summaries(records, stages, metrics)
    inv_cfg = dataclasses.asdict(cfg.inversion)
    data = {
        "prior": str(prior_dir) if prior_dir is not None else None,
        "checkpoint_step": getattr(method, "checkpoint_step", None),
        "generator": type(gen).__name__,
        "people": people, "segment": seg, "input_cameras": inputs,
        "heldout_cameras": list(d.splits.heldout_cameras), "other_cameras": targets,
        "references": {k: str(v) for k, v in (references or {}).items()},
        "reference_input_cameras": ref_inputs if refs else [],
        "settings": {**{k: v for k, v in dataclasses.asdict(cfg).items()
                        if k != "inversion"}, "inversion": inv_cfg, "lpips": lpips},
        "metric_space": "8-bit sRGB over the head mask (pred composited over the truth "
                        "outside it), as pica-mi eval",
        "intervals": "95% bootstrap over the people (clustered by person)",
        "summary": summary, "timings": timings,
        "seconds": {"inversion_mean": float(np.mean([t["inversion_s"] for t in timings.values()])),
                    "pti_mean": float(np.mean([t["pti_s"] for t in timings.values()]))},
        "per_image": records}
    atomic_write_text(out / "report.json", json.dumps(data, indent=1, default=float))
    atomic_write_text(out / "report.md", _markdown(data, metrics))
    image_table(rows, out / "heldout_people.png",
                [f"input ({inputs[0]})", f"truth ({show_cam})", *stages], labels=labels,
                captions=captions, title=f"held-out people, {seg}: {cfg.n_views} input "
                                         f"view(s) -> camera {show_cam} (PSNR over the head)")
    return data


def _fmt(entry: dict | None, digits: int) -> str:
    if not entry:
        return "-"
    ci = entry.get("ci95")
    text = f"{entry['mean']:.{digits}f}"
    return text if not ci else f"{text} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def _markdown(data: dict, metrics: list[str]) -> str:
    digits = {"mse": 1, "psnr": 2, "ssim": 3, "lpips": 3}
    lines = [f"# Held-out people through the prior ({data['generator']}, step "
             f"{data['checkpoint_step']})", "",
             f"{len(data['people'])} people never trained on, segment {data['segment']}; "
             f"inputs: cameras {', '.join(data['input_cameras'])}"
             + (f" (references: {', '.join(data['reference_input_cameras'])})"
                if data["references"] else "") + f". {data['metric_space']}; "
             f"{data['intervals']}.", ""]
    for cset in CAMERA_SETS:
        cams = data[cset] if cset == "heldout_cameras" else data["other_cameras"]
        lines += [f"## {cset.replace('_', ' ')} ({', '.join(cams)})", "",
                  "| method | images | " + " | ".join(m.upper() for m in metrics) + " |",
                  "|---|---|" + "---|" * len(metrics)]
        for stage, sets in data["summary"].items():
            e = sets.get(cset)
            if e:
                lines.append(f"| {stage} | {e['n_images']} | "
                             + " | ".join(_fmt(e.get(m), digits[m]) for m in metrics) + " |")
        cmp_ = data["summary"].get("pti", {}).get(cset, {}).get("against_inversion_mse")
        if cmp_:
            lines += ["", f"PTI / inversion MSE: {cmp_['ratio']:.3f} "
                          f"[{cmp_['ratio_ci95'][0]:.3f}, {cmp_['ratio_ci95'][1]:.3f}], PTI "
                          f"better on {100 * cmp_['a_better']:.0f} % of the images."]
        lines.append("")
    s = data["seconds"]
    lines.append(f"Time per person: inversion {s['inversion_mean']:.1f} s, PTI "
                 f"{s['pti_mean']:.1f} s.")
    return "\n".join(lines) + "\n"
