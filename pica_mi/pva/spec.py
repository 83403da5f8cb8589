"""PVA's entry in the method registry (:mod:`pica_mi.methods`): PVA and its cNeRF baseline."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from pica_mi import methods
from pica_mi.methods import ConfigOption, MethodSpec
from pica_mi.pva.config import PVARunConfig

FIT_OPTIONS = (
    ConfigOption("--heldout-identities", "n_heldout_identities",
                 "identities never trained on (default 4)"),
    ConfigOption("--heldout-cameras", "n_heldout_cameras", "default 6"),
    ConfigOption("--conditioning-pool", "conditioning_pool",
                 "frontal cameras conditioning views are drawn from (default 12)"),
    ConfigOption("--ray-grid", "ray_grid",
                 "G: one random ray per cell of a G x G grid per image (default 16)"),
    ConfigOption("--views", "train_views",
                 "conditioning view counts drawn per training sample (default 1 2 3 4; concat "
                 "uses the field's fixed count)", nargs="+"),
    ConfigOption("--samples", "volume.n_samples", "samples per ray n_s"),
    ConfigOption("--code-size", "cnerf.code_size",
                 "cNeRF's global code size (default 64, the paper's)"),
    ConfigOption("--encoder", "encoder",
                 "cNeRF's image encoder: pool (global average pooling) or fc (flattened, the "
                 "paper's; default pool)", choices=("pool", "fc")),
    ConfigOption("--loss", "loss",
                 "the photometric L2's scale: srgb (the metrics' 8-bit sRGB; default) or "
                 "linear", choices=("srgb", "linear")),
    ConfigOption("--heldout-camera-choice", "heldout_cameras",
                 "spread (held-out cameras evenly over the rig's yaw range, the pool from the "
                 "rest; default) or off-pool (at random outside the frontal pool)",
                 choices=("spread", "off-pool")),
    ConfigOption("--heldout-colour", "heldout_colour",
                 "gain and bias of cameras never trained on: plates (from their background "
                 "plates; default) or none (1 and 0)", choices=("plates", "none")),
)


def add_arguments(parser) -> None:
    parser.add_argument("--size", type=int, default=None, metavar="PX",
                        help="read the corpus's images at this longer side through ideal "
                             "pinhole cameras: resized, undistorted, cached once (default: "
                             "as stored; a camera with lens distortion needs it)")
    parser.add_argument("--model", default="pva", choices=["pva", "cnerf"],
                        help="pva (default) or the cnerf baseline (NeRF on a global identity "
                             "code)")
    parser.add_argument("--aggregation", default=None,
                        choices=["camera_summarized", "mean", "concat"],
                        help="how the views' features are combined (default camera_summarized)")
    parser.add_argument("--feature-net", default=None, choices=["shallow", "unet", "hourglass"],
                        help="N_feat architecture (default shallow, the paper's finding)")
    parser.add_argument("--image-skip", default=None, choices=["on", "off"],
                        help="N_feat's output layer also reads the image at full resolution "
                             "(default: on for small, off for paper)")
    parser.add_argument("--hidden", type=int, nargs="+", default=None, metavar="WIDTH",
                        help="hidden layer widths of the radiance network N (and of cNeRF's); "
                             "default 16 16 for small")
    parser.add_argument("--frequencies", type=int, default=None, metavar="L",
                        help="l, the frequencies of the positional encoding phi(X) (2^0 .. "
                             "2^(l-1) pi over the volume cube), for PVA's and cNeRF's networks "
                             "alike (default 4 for small, 10 for paper)")
    parser.add_argument("--cf-residual", default=None, choices=["on", "off"],
                        help="N_cf adds its camera-dependent correction to each view's feature "
                             "and starts at zero (default: on for small, off for paper)")
    parser.add_argument("--cf-depth", default=None, choices=["on", "off"],
                        help="an extension: N_cf also reads the point's depth along each "
                             "conditioning camera's axis (default: off; camera_summarized only)")
    methods.config_options(parser, PVARunConfig, FIT_OPTIONS)
    parser.add_argument("--splits-from", default=None, metavar="RUN",
                        help="take the held-out identities, cameras, segments and conditioning "
                             "pool from another run (its splits.json, or that file itself), so "
                             "runs of other seeds or models share one test set; from a prior "
                             "(fit prior), which has no pool, the --conditioning-pool most "
                             "frontal of its training cameras")
    parser.add_argument("--train-on-rest", action="store_true",
                        help="with --splits-from: train on every identity of the corpus that "
                             "those splits do not hold out (more people, the same test set)")


def new_config(args) -> PVARunConfig:
    from pica_mi.pva.config import run_config

    if args.train_on_rest and not args.splits_from:
        raise ValueError("--train-on-rest needs --splits-from (the splits whose held-out "
                         "people stay held out)")
    cfg = run_config(args.config, args.model, args.aggregation, args.feature_net,
                     None if args.image_skip is None else args.image_skip == "on")
    if args.hidden is not None and min(args.hidden) < 1:
        raise ValueError(f"--hidden widths must be >= 1, got {args.hidden}")
    if args.frequencies is not None and args.frequencies < 1:
        raise ValueError(f"--frequencies must be >= 1, got {args.frequencies}")
    field = {k: v == "on" for k, v in (("cf_residual", args.cf_residual),
                                       ("cf_depth", args.cf_depth)) if v is not None}
    cfg = cfg.with_networks(args.hidden, args.frequencies, **field)
    common = {"batch_size": args.batch, "lr": args.lr, "iters": args.iters}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in common.items() if v is not None})
    return methods.apply_options(cfg, args, FIT_OPTIONS)


def create_run(args, out, cfg):
    from pica_mi.pva.datamanager import PVASplits, read_corpus
    from pica_mi.pva.run import create_run as create

    splits = None
    if args.splits_from:
        src = Path(args.splits_from)
        splits = PVASplits.load(src / "splits.json" if src.is_dir() else src)
        if args.train_on_rest:
            splits = splits.training_on_the_rest(read_corpus(args.data)[1])
    return create(args.data, out, cfg, seed=args.seed, progress=not args.quiet, splits=splits,
                  image_size=args.size)


def open_run(run_dir, data_dir=None, load_weights: bool = True, progress: bool = True,
             args=None):
    from pica_mi.pva.run import open_run as open_

    samples = getattr(args, "samples", None) if args is not None else None
    return open_(run_dir, corpus_dir=data_dir, load_weights=load_weights, progress=progress,
                 n_samples=samples)


def trainer_options(cfg: PVARunConfig) -> dict:
    return {"iters": cfg.iters, "lr": cfg.lr, "lr_final": cfg.lr_final}


def check_eval(args, run_dir) -> None:
    from pica_mi.pva.datamanager import PVASplits

    views = 2 if args.views is None else args.views
    if views < 1:
        raise ValueError(f"--views must be >= 1, got {views}")
    if args.samples is not None and args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}")
    pool = len(PVASplits.load(Path(run_dir) / "splits.json").conditioning_cameras)
    if views > pool:
        raise ValueError(f"--views {views}: the run's conditioning pool has {pool} cameras")


def _views(args) -> int:
    return 2 if args is None or getattr(args, "views", None) is None else args.views


def eval_items(method, split: str, args=None) -> list:
    from pica_mi.pva.run import check_views

    check_views(method, _views(args))
    return method.data.samples_of(split, _views(args))


def predict(method, sample) -> dict:
    import numpy as np

    from pica_mi.metrics.image_metrics import mse_255, mse_regions

    p = method.predict(sample)
    extra = {}
    if p["mask"] is not None:
        extra["mse_face"] = mse_255(p["rgb"], p["gt"], p["mask"])
        for region, v in mse_regions(p["rgb"], p["gt"], p["mask"]).items():
            extra[f"mse_{region}"] = v
        inside = np.asarray(p["mask"]) > 0.5
        if inside.any():    # the rendered alpha over the head: ~0 where the volume emptied
            extra["opacity_head"] = float(np.asarray(p["alpha"])[inside].mean())
    s = sample
    return {"name": f"{s.identity}/{s.segment}/{s.frame}/{s.target}", "rgb": p["rgb"],
            "gt": p["gt"], "metric_mask": None, "extra": extra,
            "grid_label": f"{s.identity} {s.segment} cam {s.target}",
            "fields": {"identity": s.identity, "segment": s.segment, "frame": s.frame,
                       "camera": s.target}}


def finish_summary(summary: dict, method, args) -> dict:
    return {**summary, "views": _views(args), "samples_per_ray": method.cfg.volume.n_samples,
            "heldout_colour": method.heldout_colour}


def summary(cfg: PVARunConfig, final: dict) -> str:
    kind = cfg.field.aggregation if cfg.model == "pva" else "global code"
    return (f"{cfg.model} ({kind}), step {final.get('step')}, loss "
            f"{final.get('loss', float('nan')):.5f}, train PSNR ({cfg.loss}, sampled rays) "
            f"{final.get('psnr_' + cfg.loss, float('nan')):.2f} dB")


def render(args, run_dir) -> int:
    from pica_mi.pva.render import render_run

    return render_run(args, run_dir)


def add_report_arguments(parser) -> None:
    parser.add_argument("runs", nargs="+", metavar="LABEL=RUN",
                        help="runs to compare, each as label=run-folder (or a folder: its name "
                             "is the label); label=run-folder@N renders that run with N samples "
                             "per ray")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--views", type=int, nargs="+", default=[1, 2, 3, 4],
                        help="conditioning view counts of the ablation (default 1 2 3 4)")
    parser.add_argument("--table-views", type=int, default=2,
                        help="views of the main table (default 2, as in the paper)")
    parser.add_argument("--max-images", type=int, default=None)
    parser.add_argument("--lpips", default="alex", choices=["alex", "vgg", "none"])
    parser.add_argument("--corpus", default=None, help="corpus folder, if it moved")
    parser.add_argument("--samples", type=int, default=None,
                        help="samples per ray for every run's renders (default: each run's "
                             "training n_s)")
    parser.add_argument("--reuse", action="store_true",
                        help="read back evaluations already made of the same checkpoints "
                             "(kept in RUN/evaluations/) instead of making them again")
    parser.add_argument("--threads", type=int, default=None,
                        help="CPU threads for PyTorch and Dr.Jit (default: all cores)")
    parser.add_argument("--quiet", action="store_true")


def report(args) -> int:
    import pica_mi
    from pica_mi.io import check_output_folder
    from pica_mi.pva.report import pva_report

    runs, samples = {}, {}
    if args.samples is not None and args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}")
    for item in args.runs:
        label, _, path = item.partition("=") if "=" in item else (Path(item).name, "", item)
        n = args.samples
        head, at, tail = path.rpartition("@")
        if at and not SPEC.is_run(path):
            if not tail.isdigit() or int(tail) < 1:
                raise ValueError(f"{item}: samples per ray after '@' must be a count >= 1")
            path, n = head, int(tail)
        if not SPEC.is_run(path):
            raise FileNotFoundError(f"{path}: not a PVA run (no pva.json)")
        if label in runs:
            raise ValueError(f"label {label!r} given twice")
        runs[label], samples[label] = path, n
    if min(args.views) < 1 or args.table_views < 1:
        raise ValueError("view counts must be >= 1")
    methods.check_positive("max-images", args.max_images)
    methods.check_positive("threads", args.threads)
    check_output_folder(args.out)
    pica_mi.set_variant(args.variant)
    pica_mi.set_threads(args.threads)
    data = pva_report(runs, args.out, tuple(args.views), args.table_views, args.max_images,
                      None if args.lpips == "none" else args.lpips, args.corpus,
                      progress=not args.quiet, reuse=args.reuse, n_samples=samples)
    print((Path(args.out) / "report.md").read_text())
    return 0 if data["table"] else 1


def example(folder) -> dict:
    """A 3-person, 8-camera, 24 x 24 corpus and the arguments of a 2-step fit."""
    from pica_mi.synth.synthesize import synthesize
    from pica_mi.synth.presets import preset

    cfg = preset("pva", n_identities=3, n_cameras=8, width=24, height=24, spp=2,
                 albedo_size=64, unwrap_size=64, coarse_vertices=500)
    data = synthesize(cfg, Path(folder) / "corpus", progress=False)
    return {"data": data, "fit": ["--iters", "2", "--samples", "8", "--ray-grid", "4",
                                  "--batch", "1", "--views", "1", "--conditioning-pool", "3",
                                  "--heldout-cameras", "2", "--heldout-identities", "1",
                                  "--hidden", "8", "--checkpoint-every", "2",
                                  "--image-every", "0"],
            "eval": ["--split", "unseen-identities", "--views", "1", "--lpips", "none"],
            "render": ["--views", "1", "--formats", "png"],
            "report": ["--views", "1", "--table-views", "1", "--lpips", "none"]}


def use_masks_from(method, path) -> None:
    """Score against the masks of the corpus ``path`` (the same people, cameras and frames)."""
    from pica_mi.capture.overlay import MasksFrom
    from pica_mi.capture.resample import open_capture
    from pica_mi.pva.datamanager import read_corpus

    root, names = read_corpus(path)
    data = method.data
    missing = [n for n in data.captures if n not in names]
    if missing:
        raise ValueError(f"{root}: --masks-from corpus lacks the people {missing[:5]}")
    data.captures = {n: MasksFrom(cap, open_capture(root / n, data.image_size)) for n, cap in
                     data.captures.items()}


SPEC = methods.register(MethodSpec(
    title="PVA",
    name="pva", help="Pixel-aligned Volumetric Avatars on a multi-identity corpus (or the "
                     "cNeRF baseline)", run_file="pva.json",
    data_option="corpus", data_help="corpus folder with corpus.json",
    splits=("unseen-identities", "heldout-cameras", "heldout-expressions", "train"),
    add_arguments=add_arguments, new_config=new_config, create_run=create_run,
    open_run=open_run, trainer_options=trainer_options, eval_items=eval_items,
    predict=predict, render=render, report=report, add_report_arguments=add_report_arguments,
    eval_options=("views", "samples"), check_eval=check_eval,
    finish_summary=finish_summary, summary=summary, use_masks_from=use_masks_from,
    grid_title=lambda method, split, args: f"{method.cfg.model.upper()}, {split}, "
                                           f"{_views(args)} views",
    example=example))
