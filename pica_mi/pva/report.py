"""PVA's comparison (Table 1 of the paper) and the views ablation, from fitted runs.

:func:`pva_report` evaluates each run on the ``unseen-identities`` split, with the same
conditioning cameras for every run, and writes ``report.md`` / ``report.json``, an image
grid per run and ``views.png`` (MSE against the number of conditioning views). With
``reuse`` an evaluation already made of the same checkpoint (same views, image count and
LPIPS network) is read back from ``RUN/evaluations/`` instead of being made again: adding a
run to a report costs only that run's evaluation.

Differences between methods come with their uncertainty: every pair of runs is compared image
by image on the same images (:func:`~pica_mi.metrics.report.paired_comparison`), with
bootstrap 95% intervals of the mean MSE difference and of the MSE ratio over the unseen people
(all of a person's images drawn together: the person is the unit that varies), and the share
of images on which each run wins (the statistics are :mod:`pica_mi.metrics.stats`'). Those
intervals leave out how much a method moves from one training seed to the next; runs of one
setting (their whole configuration, :func:`setting_key`) with several ``--seed`` values are
grouped, and two groups trained with the same seeds are compared seed by seed
(:func:`seed_comparisons`), with a t interval over the seeds, and person by person on the
seed-averaged images (:func:`person_level`). :func:`against_best_cnerf` sets each PVA setting
against the best cNeRF setting of the report, with the tuning table; :func:`person_spread`
says how far apart the unseen people are. ``report.json`` keeps each run's per-image MSEs
(``per_image``), so that later analyses can pair runs across reports.
"""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np

from pica_mi.io import atomic_write_text
from pica_mi.metrics.report import paired_comparison, paired_table, seed_table
from pica_mi.metrics.stats import match_by_name, ratio_of_means, t_interval

COLUMNS = ("mse", "psnr", "ssim", "lpips")
EMPTY_OPACITY = 0.2   # below this mean alpha over the head mask a run has modelled no head


def training_summary(run_dir) -> dict:
    """Steps and wall time of a run's training (from its ``metrics.jsonl``). The time sums
    the intervals between consecutive log records in which the step advanced, leaving out
    pauses between a stop and its ``--resume`` (an interval over 10 times the median)."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.exists():
        return {}
    recs = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not recs:
        return {}
    timed = [(r["step"], r["time"]) for r in recs if r.get("time") is not None]
    steps = [(s1 - s0, t1 - t0) for (s0, t0), (s1, t1) in zip(timed, timed[1:]) if s1 > s0]
    minutes = None
    if steps:
        per_step = sorted(dt / ds for ds, dt in steps)
        limit = 10.0 * per_step[len(per_step) // 2]
        minutes = round(sum(dt for ds, dt in steps if dt / ds <= limit) / 60.0, 1)
    return {"steps": int(recs[-1]["step"]), "minutes": minutes}


def describe(method) -> str:
    cfg = method.cfg
    if cfg.model == "cnerf":
        return "cNeRF (global identity code)"
    agg = {"camera_summarized": "camera-summarized", "mean": "mean pooling",
           "concat": "concatenation"}[cfg.field.aggregation]
    if cfg.field.aggregation == "camera_summarized":
        extras = [e for e, on in (("residual N_cf", cfg.field.cf_residual),
                                  ("N_cf sees depth", cfg.field.cf_depth))
                  if on]
        if extras:
            agg += f" ({', '.join(extras)})"
    return f"PVA, {agg}"


def network(method) -> str:
    """The radiance network's layer widths, e.g. ``32-32-32-4`` (inputs first)."""
    cfg = method.cfg
    spec = cfg.cnerf.radiance_spec() if cfg.model == "cnerf" else cfg.field.radiance_spec()
    return "-".join(str(v) for v in (spec.n_in, *spec.hidden, spec.n_out))


def cnerf_references(meta: dict) -> dict:
    """label -> the label of the cNeRF run its ``MSE / cNeRF`` is taken against: the cNeRF
    trained on the same people of the same corpus (``meta[label]["corpus"]`` and
    ``["trained_on"]``, a list of identities) with the same training seed and checkpoint step
    and the same radiance-network settings (``["frequencies"]``, ``["hidden"]``,
    ``["samples_per_ray"]``); failing that the first of the same people, seed and step,
    then of the same people; runs are left out when the report has no cNeRF trained on
    their people."""
    cnerfs = [lab for lab, m in meta.items() if m["model"] == "cnerf"]

    def people(lab):
        return meta[lab].get("corpus"), tuple(sorted(meta[lab].get("trained_on") or ()))

    def seed_step(lab):
        return people(lab), meta[lab].get("seed"), meta[lab].get("checkpoint_step")

    def settings(lab):
        m = meta[lab]
        return seed_step(lab), m.get("frequencies"), tuple(m.get("hidden") or ()), \
            m.get("samples_per_ray")

    out = {}
    for lab in meta:
        for match in (settings, seed_step, people):
            ref = next((c for c in cnerfs if match(c) == match(lab)), None)
            if ref is not None:
                out[lab] = ref
                break
    return out


def setting_key(m: dict) -> str:
    """What a run's setting is, for grouping runs that differ only in their training seed:
    its whole configuration (``m["setting"]``: every network, loss, split and schedule
    choice), corpus, people trained on, checkpoint step and samples per ray."""
    return json.dumps([m.get(k) for k in ("setting", "method", "corpus", "trained_on",
                                          "checkpoint_step", "samples_per_ray")],
                      sort_keys=True, default=str)


def seed_groups(meta: dict, min_seeds: int = 2) -> list[list[str]]:
    """Labels of runs with the same setting (:func:`setting_key`) and different recorded
    ``seed``, in report order; only groups of ``min_seeds`` or more seeds."""
    groups: dict = {}
    for label, m in meta.items():
        if m.get("seed") is None:
            continue
        group = groups.setdefault(setting_key(m), [])
        if all(meta[other]["seed"] != m["seed"] for other in group):
            group.append(label)
    return [g for g in groups.values() if len(g) >= min_seeds]


def person_of(name: str) -> str:
    """The person an image record (``identity/segment/frame/camera``) shows."""
    return name.split("/")[0]


def _seed_mean(runs: list[str], images: dict, n: int, key: str) -> list[dict]:
    """Per-image records whose ``key`` is the mean over ``runs`` (one per seed) of the images
    all of them rendered."""
    common = None
    values: dict = {}
    for lab in runs:
        recs = {r["name"]: r.get(key) for r in images[lab][n] if r.get(key) is not None}
        common = set(recs) if common is None else common & set(recs)
        for name, v in recs.items():
            values.setdefault(name, []).append(v)
    return [{"name": name, key: float(np.mean(values[name]))}
            for name in sorted(common or ())]


def person_level(a_runs: list[str], b_runs: list[str], images: dict, n: int,
                 key: str = "mse") -> dict | None:
    """A's runs against B's (each a set of seeds) on the images all of them rendered at
    ``n`` views: each image's ``key`` averaged over each side's seeds, then A against B with
    intervals from a bootstrap over the people (:func:`~pica_mi.metrics.stats.
    clustered_bootstrap`) and a paired t-test over the people's mean differences
    (``p_people``); None with fewer than 2 people."""
    from scipy import stats

    a, b = _seed_mean(a_runs, images, n, key), _seed_mean(b_runs, images, n, key)
    c = paired_comparison(a, b, key, cluster_of=person_of)
    if c is None or c.get("n_clusters", 0) < 2:
        return None
    vb = {r["name"]: r[key] for r in b}
    per_person: dict = {}
    for r in a:
        if r["name"] in vb:
            per_person.setdefault(person_of(r["name"]), []).append(r[key] - vb[r["name"]])
    diffs = [float(np.mean(v)) for v in per_person.values()]
    p = float(stats.ttest_1samp(diffs, 0.0).pvalue) if len(diffs) >= 2 and np.std(diffs) > 0 \
        else None
    return {**c, "a_runs": list(a_runs), "b_runs": list(b_runs), "views": n,
            "people": len(diffs), "a_better_people": int(sum(d < 0 for d in diffs)),
            "p_people": p}


def against_best_cnerf(meta: dict, table: dict, images: dict, n: int) -> dict | None:
    """Each PVA setting (its seeds together) against the best cNeRF setting of the report:
    the cNeRF setting (:func:`setting_key`) with the lowest MSE averaged over its seeds at
    ``n`` views, trained on the same people. Returns ``best`` (its runs, mean MSE, SSIM,
    LPIPS), ``cnerf_settings`` (every cNeRF setting: runs and means: the tuning table) and
    ``rows``: per PVA setting its runs, seeds, mean MSE / SSIM / LPIPS, the ratio of its
    seed-mean MSE to the best cNeRF's with the person-level interval (:func:`person_level`)."""
    def groups(model):
        out: dict = {}
        for lab, m in meta.items():
            if m["model"] == model and lab in table:
                out.setdefault(setting_key(m), []).append(lab)
        return list(out.values())

    def means(runs):
        row = {"runs": runs, "seeds": [meta[r].get("seed") for r in runs]}
        for k in ("mse", "psnr", "ssim", "lpips"):
            vals = [table[r].get(k) for r in runs if table[r].get(k) is not None]
            row[k] = float(np.mean(vals)) if vals else None
        return row

    cnerfs = [means(g) for g in groups("cnerf")]
    if not cnerfs:
        return None
    rows = []
    for g in groups("pva"):
        people = tuple(sorted(meta[g[0]].get("trained_on") or ()))
        same = [c for c in cnerfs
                if tuple(sorted(meta[c["runs"][0]].get("trained_on") or ())) == people]
        if not same:
            continue
        best = min(same, key=lambda c: c["mse"])
        row = {**means(g), "cnerf": best["runs"],
               "mse_vs_best_cnerf": means(g)["mse"] / best["mse"]}
        pl = person_level(g, best["runs"], images, n)
        if pl is not None:
            row["person_level"] = pl
        rows.append(row)
    best = min(cnerfs, key=lambda c: c["mse"])
    return {"views": n, "best": best, "cnerf_settings": cnerfs, "rows": rows}


def seed_comparisons(meta: dict, images: dict, key: str = "mse") -> list[dict]:
    """Every two seed groups (:func:`seed_groups`) compared on the seeds both were trained
    with (at least 2), at each view count both evaluated.

    ``images``: label -> views -> per-image records. Per common seed s: ``d_s``, the mean
    over the shared images of A's ``key`` minus B's, and ``r_s``, the ratio of their means.
    Returns ``seeds``, ``per_seed_diff``, ``per_seed_ratio``, ``mean_diff`` with
    ``diff_ci95`` (a t interval over the seeds: the seed-to-seed spread is the noise),
    ``ratio`` with ``ratio_ci95`` likewise, and ``a_better_seeds`` (seeds with d_s < 0)."""
    groups = seed_groups(meta)
    out = []
    for i, ga in enumerate(groups):
        for gb in groups[i + 1:]:
            by_seed_b = {meta[lab]["seed"]: lab for lab in gb}
            pairs = [(la, by_seed_b[meta[la]["seed"]]) for la in ga
                     if meta[la]["seed"] in by_seed_b]
            if len(pairs) < 2:
                continue
            views = set.intersection(*(set(images[la]) & set(images[lb]) for la, lb in pairs))
            for n in sorted(views):
                diffs, ratios = [], []
                for la, lb in pairs:
                    x = match_by_name(images[la][n], images[lb][n], key, strict=False)
                    if len(x) == 0:
                        break
                    diffs.append(float((x[:, 0] - x[:, 1]).mean()))
                    ratios.append(ratio_of_means(x[:, 0], x[:, 1]))
                if len(diffs) < len(pairs):
                    continue
                person = person_level([la for la, _ in pairs], [lb for _, lb in pairs],
                                      images, n, key)
                out.append({
                    "person_level": person,
                    "a": ga[0], "b": gb[0], "a_runs": [la for la, _ in pairs],
                    "b_runs": [lb for _, lb in pairs], "views": n, "key": key,
                    "seeds": [meta[la]["seed"] for la, _ in pairs],
                    "per_seed_diff": diffs, "per_seed_ratio": ratios,
                    "mean_diff": float(np.mean(diffs)), "diff_ci95": t_interval(diffs),
                    "ratio": float(np.mean(ratios)), "ratio_ci95": t_interval(ratios),
                    "a_better_seeds": int((np.array(diffs) < 0).sum())})
    return out


def person_spread(method) -> dict | None:
    """How far apart the test set's people are in image space: over every two unseen people,
    the MSE (0-255 sRGB) between their images of the same frame index, segment and held-out
    camera (``mse``; ``mse_face``: over the union of their head masks, where the corpus has
    masks), averaged over the pairs (``pairs``; ``images`` image pairs). A global code can
    only place a person among the people it was trained on; the larger this spread against
    the methods' errors, the more a method must take from the input images."""
    from pica_mi.metrics.image_metrics import mse_255

    d, sp = method.data, method.data.splits
    people = sp.heldout_identities
    if len(people) < 2 or not sp.heldout_cameras:
        return None
    segs = sp.train_segments + sp.heldout_segments
    whole, face, pairs = [], [], 0
    for i, a in enumerate(people):
        for b in people[i + 1:]:
            pairs += 1
            fa, fb = d.frames(a, segs), d.frames(b, segs)
            for (sa, ra), (sb, rb) in zip(fa, fb):
                if sa != sb:
                    continue
                for cam in sp.heldout_cameras:
                    ia = d.image(a, sa, ra, cam).numpy()
                    ib = d.image(b, sb, rb, cam).numpy()
                    whole.append(mse_255(ia, ib))
                    ma, mb = d.mask(a, sa, ra, cam), d.mask(b, sb, rb, cam)
                    if ma is not None and mb is not None:
                        union = np.maximum(np.asarray(ma, np.float32), np.asarray(mb, np.float32))
                        if (union > 0.5).any():
                            face.append(mse_255(ia, ib, union))
    if not whole:
        return None
    return {"mse": float(np.mean(whole)), "mse_face": float(np.mean(face)) if face else None,
            "pairs": pairs, "images": len(whole)}


def _evaluation(method, run_dir, n_views: int, max_images, lpips, grid, progress: bool,
                reuse: bool, samples_suffix: str = "") -> dict:
    """The unseen-identities summary of ``method`` at ``n_views`` (its grid written to
    ``grid``) with its per-image records under ``per_image``, kept in ``RUN/evaluations/``
    per checkpoint step for later reports."""
    from pica_mi.pva.run import evaluate

    step = getattr(method, "checkpoint_step", None)
    folder = Path(run_dir) / "evaluations"
    key = (f"unseen-identities_{n_views}views_{max_images or 'all'}images_"
           f"{lpips or 'nolpips'}{samples_suffix}_step{step}")
    cached, cached_grid = folder / f"{key}.json", folder / f"{key}_grid.png"
    if reuse and step is not None and cached.exists() and (grid is None or cached_grid.exists()):
        try:
            summary = json.loads(cached.read_text())
        except (OSError, ValueError):
            summary = None  # unreadable: evaluated again below, and the file rewritten
        if isinstance(summary, dict) and "mse" in summary and "per_image" in summary:
            if grid is not None:
                shutil.copyfile(cached_grid, grid)
            summary["reused"] = True
            return summary
    t0 = time.time()
    summary, per_image = evaluate(method, "unseen-identities", n_views, max_images,
                                  grid_path=grid, progress=progress, lpips=lpips)
    summary["seconds"] = round(time.time() - t0, 1)
    summary["per_image"] = per_image
    if step is not None:
        try:
            folder.mkdir(exist_ok=True)
            atomic_write_text(cached, json.dumps(summary, indent=1, default=float))
            if grid is not None:
                shutil.copyfile(grid, cached_grid)
        except OSError:
            pass  # a read-only run folder: the report itself is complete without the cache
    return summary


def pva_report(runs: dict, out, views=(1, 2, 3, 4), table_views: int = 2,
               max_images: int | None = None, lpips: str | None = "alex",
               corpus_dir=None, progress: bool = True, reuse: bool = False,
               n_samples: int | dict | None = None) -> dict:
    """``runs``: label -> run folder; ``n_samples`` (one count, or label -> count) renders
    runs with that many samples per ray instead of their training n_s. Returns (and writes)
    the report's data."""
    from pica_mi.pva.datamanager import camera_yaw
    from pica_mi.pva.run import open_run, read_run_info

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table, ablation, meta, images = {}, {}, {}, {}
    spread = None
    for label, run_dir in runs.items():
        info, trained_cfg = read_run_info(run_dir)
        trained_samples = trained_cfg.volume.n_samples
        ns = n_samples.get(label) if isinstance(n_samples, dict) else n_samples
        method = open_run(run_dir, corpus_dir=corpus_dir, progress=False, n_samples=ns)
        cfg = method.cfg
        # evaluations at the training n_s keep their old cache names
        suffix = "" if cfg.volume.n_samples == trained_samples else \
            f"_{cfg.volume.n_samples}samples"
        fixed = cfg.model == "pva" and cfg.field.aggregation == "concat"
        counts = [cfg.field.n_views] if fixed else list(views)
        if table_views not in counts and not fixed:
            counts = sorted(set(counts) | {table_views})
        W, H = method.data.size
        net_cfg = cfg.cnerf if cfg.model == "cnerf" else cfg.field
        meta[label] = {"run": str(run_dir), "method": describe(method), "model": cfg.model,
                       # resolved: a run file may name it relative to where it was made
                       "corpus": str(Path(method.data.root).resolve()),
                       "trained_on": list(method.data.splits.train_identities),
                       "aggregation": cfg.field.aggregation if cfg.model == "pva" else None,
                       "config": cfg.name, "network": network(method),
                       "frequencies": net_cfg.n_frequencies, "hidden": list(net_cfg.hidden),
                       "resolution": f"{W}x{H}",
                       "samples_per_ray": cfg.volume.n_samples,
                       "trained_samples_per_ray": trained_samples,
                       "checkpoint_step": getattr(method, "checkpoint_step", None),
                       "seed": info.get("seed"),
                       "setting": json.dumps(trained_cfg.to_json(), sort_keys=True,
                                             default=str),
                       "conditioning_cameras": method.data.eval_conditioning(table_views),
                       "test_cameras": list(method.data.splits.heldout_cameras),
                       "camera_yaw_deg": {c: round(y, 1) for c, y in camera_yaw(
                           method.data.cameras, method.data.camera_ids).items()},
                       "heldout_colour": method.heldout_colour,
                       "loss": cfg.loss, "encoder": cfg.encoder if cfg.model == "cnerf"
                       else None, "code_size": cfg.cnerf.code_size if cfg.model == "cnerf"
                       else None, "lr": cfg.lr, **training_summary(run_dir)}
        if spread is None:
            spread = person_spread(method)
        ablation[label], images[label] = {}, {}
        for n in counts:
            grid = out / f"{label}_{n}views_grid.png" if n == table_views else None
            summary = _evaluation(method, run_dir, n, max_images, lpips, grid, progress, reuse,
                                  suffix)
            images[label][n] = summary.pop("per_image")
            ablation[label][n] = summary
            if n == table_views or fixed:
                table[label] = summary
    for label, ref in cnerf_references(meta).items():
        row = table.get(label)
        if row is None or ref not in table:
            continue
        row["cnerf_reference"] = ref
        row["mse_vs_cnerf"] = row["mse"] / table[ref]["mse"]
        if "mse_face" in row and "mse_face" in table[ref]:
            row["mse_face_vs_cnerf"] = row["mse_face"] / table[ref]["mse_face"]
    labels = list(runs)
    paired = []
    for i, la in enumerate(labels):
        for lb in labels[i + 1:]:
            for n in sorted(set(images[la]) & set(images[lb])):
                for key in ("mse", "mse_face"):
                    c = paired_comparison(images[la][n], images[lb][n], key,
                                          cluster_of=person_of)
                    if c is not None:
                        paired.append({"a": la, "b": lb, "views": n, **c})
    data = {"split": "unseen-identities", "table_views": table_views, "runs": meta,
            "person_spread": spread,
            "table": table, "views": {lab: {str(k): v for k, v in a.items()}
                                      for lab, a in ablation.items()},
            "paired": paired, "seeds": seed_comparisons(meta, images),
            "against_best_cnerf": against_best_cnerf(meta, table, images, table_views),
            "per_image": {lab: {str(n): [{k: r.get(k) for k in ("name", "mse", "mse_face")}
                                         for r in recs] for n, recs in per.items()}
                          for lab, per in images.items()}}
    atomic_write_text(out / "report.json", json.dumps(data, indent=1, default=float))
    atomic_write_text(out / "report.md", _markdown(data))
    _plot_views(ablation, meta, out / "views.png")
    return data


def _fmt(v, digits=2) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}"


def _method_label(m: dict, name_samples: bool) -> str:
    """The run's method, with its samples per ray where they differ between runs or from
    the n_s it was trained with."""
    n = m.get("samples_per_ray")
    trained = m.get("trained_samples_per_ray", n)
    if not name_samples and n == trained:
        return m["method"]
    return m["method"] + f", {n} samples per ray" + \
        (f" (trained with {trained})" if n != trained else "")


def _markdown(data: dict) -> str:
    meta, table = data["runs"], data["table"]
    lines = [f"# PVA on unseen identities ({data['table_views']} conditioning views)", ""]
    first = next(iter(meta.values()), {})
    counts = {m.get("samples_per_ray") for m in meta.values()}
    per_ray = f"{first.get('samples_per_ray')} samples per ray" if len(counts) == 1 else \
        "samples per ray as named"
    lines.append(f"Resolution {first.get('resolution')}, {per_ray}; MSE on 0-255 images (whole "
                 "image; 'face': over the head mask), PSNR in dB, SSIM, LPIPS.")
    several = len({row.get("cnerf_reference") for row in table.values()} - {None}) > 1
    if several:
        lines.append("Each run's MSE / cNeRF is against the cNeRF trained on the same people "
                     "(named after the ratio).")
    lines += ["", "| method | MSE | PSNR | SSIM | LPIPS | MSE / cNeRF | MSE face | face / cNeRF "
              "| images | people trained on | network N | training |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, row in table.items():
        m = meta[label]
        train = f"{m.get('steps', '-')} steps, {m.get('minutes', '-')} min"
        ratio = _fmt(row.get("mse_vs_cnerf"), 3)
        if several and row.get("cnerf_reference"):
            ratio += f" (`{row['cnerf_reference']}`)"
        people = len(m["trained_on"]) if m.get("trained_on") is not None else "-"
        lines.append(f"| {_method_label(m, len(counts) > 1)} (`{label}`) | {_fmt(row['mse'])} | {_fmt(row['psnr'])} | "
                     f"{_fmt(row['ssim'], 4)} | {_fmt(row.get('lpips'), 4)} | {ratio} | "
                     f"{_fmt(row.get('mse_face'))} | {_fmt(row.get('mse_face_vs_cnerf'), 3)} | "
                     f"{row['n_images']} | {people} | {m.get('network', '-')} | {train} |")
    best = data.get("against_best_cnerf")
    if best and best.get("rows"):
        lines += ["", "## Against the best cNeRF", "",
                  "Each setting's seeds together against the cNeRF setting with the lowest "
                  "mean MSE (the tuning table below): the ratio of the seed-mean MSEs, and "
                  "its 95% interval from a bootstrap over the unseen people (each image's "
                  "MSE averaged over the seeds first; the people are what varies).", "",
                  "| setting | runs | MSE | SSIM | LPIPS | best cNeRF | MSE / best cNeRF "
                  "| 95% interval (people) | people lower |", "|---|---|---|---|---|---|---|---|---|"]
        for row in best["rows"]:
            pl = row.get("person_level") or {}
            ci = pl.get("ratio_ci95")
            lines.append(
                f"| {meta[row['runs'][0]]['method']} | {', '.join(f'`{r}`' for r in row['runs'])} "
                f"| {_fmt(row['mse'])} | {_fmt(row['ssim'], 4)} | {_fmt(row.get('lpips'), 4)} "
                f"| {', '.join(f'`{r}`' for r in row['cnerf'])} | "
                f"{_fmt(row['mse_vs_best_cnerf'], 3)} | "
                f"{'-' if not ci else f'[{ci[0]:.3f}, {ci[1]:.3f}]'} | "
                f"{pl.get('a_better_people', '-')} of {pl.get('people', '-')} |")
        lines += ["", "cNeRF settings tried (mean over their seeds):", "",
                  "| runs | code | encoder | lr | loss | MSE | SSIM | LPIPS |",
                  "|---|---|---|---|---|---|---|---|"]
        for c in sorted(best["cnerf_settings"], key=lambda c: c["mse"]):
            m = meta[c["runs"][0]]
            lines.append(f"| {', '.join(f'`{r}`' for r in c['runs'])} | {m.get('code_size')} | "
                         f"{m.get('encoder')} | {m.get('lr')} | {m.get('loss')} | "
                         f"{_fmt(c['mse'])} | {_fmt(c['ssim'], 4)} | {_fmt(c.get('lpips'), 4)} |")
    spread = data.get("person_spread")
    if spread:
        lines += ["", f"**How far apart the unseen people are**: MSE {_fmt(spread['mse'])} "
                      f"between two of them at the same camera and frame (face "
                      f"{_fmt(spread.get('mse_face'))}), over {spread['pairs']} pairs."]
    first_meta = next(iter(meta.values()), {})
    if first_meta.get("test_cameras"):
        yaw = first_meta.get("camera_yaw_deg", {})
        lines += ["", "Conditioning views: " + ", ".join(
            f"{c} ({yaw.get(c, float('nan')):+.0f} deg)"
            for c in first_meta.get("conditioning_cameras", [])) + "; test cameras: " +
            ", ".join(f"{c} ({yaw.get(c, float('nan')):+.0f} deg)"
                      for c in first_meta["test_cameras"]) + " (yaw from the rig's front)."]
    regions = {label: row for label, row in table.items() if "mse_silhouette" in row}
    if regions:
        lines += ["", "## Where the error is", "",
                  "The whole-image MSE split into the band within 2 pixels of the head's "
                  "outline, the head inside it and the background outside it (each region's "
                  "squared error over all pixels, so the three add up to the MSE); opacity: "
                  "the rendered alpha averaged over the head mask.", "",
                  "| method | MSE | silhouette | head | background | opacity |",
                  "|---|---|---|---|---|---|"]
        for label, row in regions.items():
            lines.append(f"| {meta[label]['method']} (`{label}`) | {_fmt(row['mse'])} | "
                         f"{_fmt(row['mse_silhouette'])} | {_fmt(row.get('mse_head'))} | "
                         f"{_fmt(row.get('mse_background'))} | "
                         f"{_fmt(row.get('opacity_head'), 3)} |")
        empty = [label for label, row in regions.items()
                 if row.get("opacity_head") is not None and row["opacity_head"] < EMPTY_OPACITY]
        if empty:
            lines += ["", "**Empty volumes**: " + ", ".join(f"`{la}`" for la in empty) +
                      f" render an opacity below {EMPTY_OPACITY} over the head: the fit fell "
                      "back to the background plates and models no head."]
    lines += ["", "## Number of conditioning views", "",
              "| method | views | MSE | PSNR | SSIM | LPIPS |", "|---|---|---|---|---|---|"]
    for label, per in data["views"].items():
        for n, row in per.items():
            lines.append(f"| {meta[label]['method']} (`{label}`) | {n} | {_fmt(row['mse'])} | "
                         f"{_fmt(row['psnr'])} | {_fmt(row['ssim'], 4)} | "
                         f"{_fmt(row.get('lpips'), 4)} |")
    paired = [p for p in data.get("paired", []) if p["key"] == "mse"]
    if paired:
        lines += ["", "## Paired comparison (same images)", "",
                  "A against B on the images both rendered: the mean of A's MSE minus B's and "
                  "the ratio of their mean MSEs, each with a bootstrap 95% interval over the "
                  "people (all of a person's images drawn together), and the share of images "
                  "on which A's MSE is lower.", ""]
        lines += paired_table(paired, "MSE").rstrip("\n").split("\n")
    seeds = [c for c in data.get("seeds", []) if c["key"] == "mse"]
    if seeds:
        lines += ["", "## Across training seeds", "",
                  "Runs of one setting trained with different seeds, A's against B's of the "
                  "same seed: each seed's mean MSE difference on the same images, their mean "
                  "with a t 95% interval over the seeds (the seed-to-seed spread as the "
                  "noise), the mean of the per-seed MSE ratios likewise, and the seeds on "
                  "which A is lower.", ""]
        lines += seed_table(seeds).rstrip("\n").split("\n")
        person = [c for c in seeds if c.get("person_level")]
        if person:
            lines += ["", "The same pairs person by person: each image's MSE averaged over "
                      "the seeds, A / B with a bootstrap 95% interval over the people, and a "
                      "paired t-test over the people's mean differences.", "",
                      "| A | B | views | seeds | A / B | 95% interval (people) | people A lower "
                      "| p (people) |", "|---|---|---|---|---|---|---|---|"]
            for c in person:
                pl = c["person_level"]
                lo, hi = pl["ratio_ci95"]
                p = "-" if pl.get("p_people") is None else f"{pl['p_people']:.3g}"
                lines.append(f"| `{c['a']}` | `{c['b']}` | {c['views']} | {len(c['seeds'])} | "
                             f"{pl['ratio']:.3f} | [{lo:.3f}, {hi:.3f}] | "
                             f"{pl['a_better_people']} of {pl['people']} | {p} |")
    return "\n".join(lines) + "\n"


def _plot_views(ablation: dict, meta: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pica_mi.io import atomic_path

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for label, per in ablation.items():
        ns = sorted(per)
        ax.plot(ns, [per[n]["mse"] for n in ns], "o-", label=meta[label]["method"])
    ax.set_xlabel("conditioning views")
    ax.set_ylabel("MSE (0-255), unseen identities")
    ax.set_xticks(sorted({n for per in ablation.values() for n in per}))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
