"""HFA-GP's entry in the method registry: ``pica-mi fit monocular --video DIR --prior PRIOR
--out RUN`` (a personalized basis in the prior's W+ space, driven by RGB frames, 3DMM
coefficients or audio; two-stage training), ``eval`` (held-out frames at the video's camera;
the same frames from other viewpoints where the capture has them), ``render`` (a driven frame
on an orbit, or at the capture's cameras)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from pica_mi import methods
from pica_mi.hfagp.config import MonocularConfig
from pica_mi.methods import ConfigOption, MethodSpec

FIT_OPTIONS = (
    ConfigOption("--driver", "drivers", "the encoders trained on the one basis: rgb, 3dmm, "
                 "audio (default rgb)", nargs="+", choices=("rgb", "3dmm", "audio"), type=str),
    ConfigOption("--k", "k", "basis vectors K (default 16)"),
    ConfigOption("--basis-init", "basis_init", "inversion (K frames of the video inverted into "
                 "the prior, default) or random", choices=("inversion", "random")),
    ConfigOption("--init-frames", "init_frames",
                 "frames inverted for the basis (default 8: 7 directions, random ones fill "
                 "the rest of K)"),
    ConfigOption("--init-steps", "init_steps",
                 "inversion steps per frame for the basis, at most (default 100)"),
    ConfigOption("--finetune-from", "finetune_from",
                 "the generator trains after this step (default 2000; 0: from the start, "
                 "-1: never)"),
    ConfigOption("--generator-lr-scale", "generator_lr_scale",
                 "the generator's learning rate in stage two, times --lr (default 0.3)"),
    ConfigOption("--plane-refine", "plane_refine",
                 "1: the prior's planes as they are (default); 2 or 4: upsampled that many "
                 "times and sharpened by a small CNN trained with the generator",
                 choices=(1, 2, 4)),
    ConfigOption("--refine-width", "refine_width",
                 "channels of the --plane-refine CNN (default 32)"),
    ConfigOption("--refine-lr-scale", "refine_lr_scale",
                 "the --plane-refine CNN's learning rate, times the generator's (default 1)"),
    ConfigOption("--train-frames", "train_frames",
                 "train on the N mildest training frames only (smallest expression and "
                 "head turn; default 0: all)"),
    ConfigOption("--loss-space", "loss_space", "the squared error on sRGB, the encoding the "
                 "images are scored in (default), or on linear RGB", choices=("srgb", "linear"),
                 type=str),
    ConfigOption("--ray-grid", "ray_grid",
                 "G: one random ray per cell of a G x G grid over each frame's head box "
                 "(default 12)"),
    ConfigOption("--lambda-lpips", "lambda_lpips",
                 "weight of LPIPS on one patch of a step's first frame (default 0: off)"),
    ConfigOption("--lpips-patch", "lpips_patch", "the patch's side in rays (default 32)"),
    ConfigOption("--lpips-stride", "lpips_stride", "pixels between the patch's rays (default 2)"),
    ConfigOption("--encoder-size", "encoder_size",
                 "the RGB encoder's input side, a power of two (default 64)"),
    ConfigOption("--audio-window", "audio_window",
                 "frames the audio driver's attention weighs (default 8)"),
)


def add_arguments(parser) -> None:
    parser.add_argument("--prior", default=None, metavar="PRIOR",
                        help="a fitted prior (pica-mi fit prior) or a folder with prior.json "
                             "and generator.pt (required for a new fit)")
    parser.add_argument("--no-prior", action="store_true",
                        help="the baseline without a prior: the prior's generator class and "
                             "size, freshly initialised, tuned from step 1, random basis")
    methods.config_options(parser, MonocularConfig, FIT_OPTIONS)


def new_config(args) -> MonocularConfig:
    cfg = MonocularConfig(seed=args.seed)
    common = {"batch_size": args.batch, "lr": args.lr, "iters": args.iters}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in common.items() if v is not None})
    cfg = methods.apply_options(cfg, args, FIT_OPTIONS)
    if args.no_prior:
        cfg = dataclasses.replace(cfg, no_prior=True, basis_init="random",
                                  finetune_from=0 if args.finetune_from is None
                                  else cfg.finetune_from)
    if args.prior is None:
        raise ValueError("--prior is required for a new monocular fit")
    from pica_mi.prior.generator import PRIOR_FILE

    if not (Path(args.prior) / PRIOR_FILE).is_file():
        raise FileNotFoundError(f"{args.prior}: not a prior (no {PRIOR_FILE})")
    from pica_mi.hfagp.encoders import RGBEncoder

    if "rgb" in cfg.drivers:
        RGBEncoder(1, size=cfg.encoder_size)                       # validates the size
    return cfg


def create_run(args, out, cfg):
    from pica_mi.hfagp.run import create_run as create

    return create(args.data, args.prior, out, cfg, progress=not args.quiet)


def open_run(run_dir, data_dir=None, load_weights: bool = True, progress: bool = True,
             args=None):
    from pica_mi.hfagp.run import open_run as open_

    video = data_dir or (getattr(args, "capture", None) if args is not None else None)
    return open_(run_dir, video_dir=video, load_weights=load_weights)


def trainer_options(cfg: MonocularConfig) -> dict:
    return {"iters": cfg.iters, "lr": cfg.lr, "lr_final": cfg.lr_final,
            "param_groups": cfg.param_groups()}


def eval_items(method, split: str, args=None) -> list:
    """(frame, camera): ``train`` and ``heldout-frames`` at the video's camera, ``off-view``
    the held-out frames at every other camera that has them."""
    d = method.data
    if split == "off-view":
        return d.offview_items()
    frames = d.train_frames if split == "train" else d.heldout_frames
    return [(fr, d.camera_id) for fr in frames]


def predict(method, item) -> dict:
    from pica_mi.hfagp.report import alpha_iou

    fr, cam = item
    out = method.predict(fr, cam)
    mask = out["mask"]
    extra = {} if mask is None else {"alpha_iou": alpha_iou(out["alpha"], mask)}
    return {"name": f"{fr.segment}/{fr.frame}/{cam}", "rgb": out["rgb"], "gt": out["gt"],
            "metric_mask": None if mask is None else mask > 0.5, "extra": extra,
            "grid_label": f"{fr.segment} {fr.frame} cam {cam}",
            "fields": {"segment": fr.segment, "frame": fr.frame, "camera": cam,
                       "driver": method.cfg.drivers[0]}}


def check_eval(args, run_dir) -> None:
    if getattr(args, "views", None) is not None or getattr(args, "samples", None) is not None:
        raise ValueError("--views and --samples are not options of monocular runs")


def summary(cfg: MonocularConfig, final: dict) -> str:
    return (f"HFA-GP ({'+'.join(cfg.drivers)}, K={cfg.k}), step {final.get('step')}, loss "
            f"{final.get('loss', float('nan')):.5f}, train PSNR ({cfg.loss_space}, sampled "
            f"rays) {final.get('psnr_' + cfg.loss_space, float('nan')):.2f} dB")


def render(args, run_dir) -> int:
    from pica_mi.hfagp.render import render_run

    return render_run(args, run_dir)


def tiny_prior(folder, seed: int = 0) -> Path:
    """A tiny, untrained tri-plane generator saved as a prior (``prior.json`` +
    ``generator.pt``): what the examples and tests fit on. Its style maps (zero in a fresh
    generator, so that the latent has no effect until a prior fit trains them) are drawn at
    random, so that the latent drives it as a fitted prior's does."""
    import torch

    from pica_mi.prior.generator import (TriplaneGenerator, TriplaneGeneratorConfig,
                                         save_generator)
    from pica_mi.prior.networks import ModulatedConv2d

    torch.manual_seed(seed)
    gen = TriplaneGenerator(TriplaneGeneratorConfig(latent_dim=8, plane_resolution=8,
                                                    plane_channels=4, synthesis_width=8,
                                                    decoder_hidden=(8,), n_samples=8))
    with torch.no_grad():
        for layer in gen.modules():
            if isinstance(layer, ModulatedConv2d):
                layer.affine.weight.normal_(0.0, 0.5)
    return save_generator(gen, folder)


def tiny_video(folder, size: int = 32, test_clips: int = 1) -> Path:
    """A talking-head capture of ``size`` x ``size`` pixels speaking three short sentences
    (0.5 s clips, the ICT head, or the procedural one where its assets are missing)."""
    from pica_mi.head import ict_default_path
    from pica_mi.synth.presets import preset
    from pica_mi.synth.synthesize import synthesize

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    head = "ict" if (ict_default_path() / "ict_facekit.npz").is_file() else "procedural"
    sentences = folder / "sentences.txt"
    sentences.write_text("Hi Bob.\nMove it.\nOh, yes.\n")
    cfg = preset("talking-head", head=head, width=size, height=size, spp=2, albedo_size=64,
                 unwrap_size=64, coarse_vertices=500, sentences=str(sentences),
                 train_seconds=0.5, test_clips=test_clips, test_seconds=0.5)
    return synthesize(cfg, folder / "video", progress=False)


def add_report_arguments(parser) -> None:
    parser.add_argument("runs", nargs="+", metavar="LABEL=RUN",
                        help="monocular runs of one video; the first is set against the others; "
                             "RUN@DRIVER scores a run through another of its drivers (default "
                             "its first)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--every", type=int, default=4,
                        help="every Nth held-out frame (default 4: the frames with off-views)")
    parser.add_argument("--block", type=int, default=40,
                        help="consecutive frames a bootstrap block holds (default 40)")
    parser.add_argument("--max-frames", type=int, default=None)
    parser.add_argument("--capture", default=None, help="the video, if it moved")
    parser.add_argument("--lpips", default="alex", choices=("alex", "vgg", "none"))
    parser.add_argument("--large-share", type=float, default=0.25,
                        help="the share of scored frames, the most extreme in expression and "
                             "head turn, summarised apart at the training view (default 0.25)")
    parser.add_argument("--threads", type=int, default=None,
                        help="CPU threads for PyTorch and Dr.Jit (default: all cores)")
    parser.add_argument("--quiet", action="store_true")


def report(args) -> int:
    import pica_mi
    from pica_mi.hfagp.report import monocular_report
    from pica_mi.hfagp.run import RUN_FILE, open_run as open_
    from pica_mi.io import check_output_folder

    for name in ("every", "block", "max_frames", "threads"):
        methods.check_positive(name.replace("_", "-"), getattr(args, name))
    if not 0 < args.large_share <= 1:
        raise ValueError(f"--large-share must be in (0, 1], got {args.large_share}")
    out = check_output_folder(args.out)
    from pica_mi.hfagp.encoders import DRIVERS

    paths, drivers = {}, {}
    for item in args.runs:
        label, _, path = item.partition("=") if "=" in item else (Path(item).name, "", item)
        path, at, driver = path.rpartition("@") if "@" in path else (path, "", None)
        if at and driver not in DRIVERS:
            raise ValueError(f"{item}: @{driver} is not a driver ({', '.join(DRIVERS)})")
        if not (Path(path) / RUN_FILE).is_file():
            raise FileNotFoundError(f"{path}: not a monocular run (no {RUN_FILE})")
        if label in paths:
            raise ValueError(f"run label {label!r} is given twice")
        paths[label], drivers[label] = path, driver
    pica_mi.set_variant(args.variant)
    pica_mi.set_threads(args.threads)
    runs = {}
    for label, path in paths.items():
        runs[label] = open_(path, video_dir=args.capture)
        if drivers[label] is not None:
            if drivers[label] not in runs[label].cfg.drivers:
                raise ValueError(f"{label}: the run {path} trained only "
                                 f"{', '.join(runs[label].cfg.drivers)}, not {drivers[label]}")
            runs[label].report_driver = drivers[label]
    monocular_report(runs, out, every=args.every, block=args.block, max_frames=args.max_frames,
                     lpips=None if args.lpips == "none" else args.lpips,
                     large_share=args.large_share, progress=not args.quiet)
    print((out / "report.md").read_text())
    return 0


def example(folder) -> dict:
    """A tiny talking-head capture and a tiny untrained prior (:func:`tiny_video`,
    :func:`tiny_prior`); a 2-step fit whose second step tunes the generator."""
    folder = Path(folder)
    prior = tiny_prior(folder / "prior")
    return {"data": tiny_video(folder),
            "fit": ["--prior", str(prior), "--iters", "2", "--batch", "2", "--k", "4",
                    "--init-frames", "2", "--init-steps", "2", "--finetune-from", "1",
                    "--ray-grid", "4", "--encoder-size", "16", "--checkpoint-every", "2",
                    "--image-every", "0"],
            "eval": ["--split", "heldout-frames", "--lpips", "none", "--max-images", "2"],
            "render": ["--orbit", "3", "--formats", "png"],
            "report": ["--max-frames", "2", "--lpips", "none"]}


SPEC = methods.register(MethodSpec(
    title="HFA-GP",
    name="monocular", help="HFA-GP: a personalized avatar from one monocular video on a fitted "
                           "generative prior (--prior)", run_file="monocular.json",
    data_option="video", data_help="a monocular capture in the talking-head layout (synth "
                                   "--preset talking-head, or pica-mi track VIDEO)",
    splits=("heldout-frames", "off-view", "train"),
    add_arguments=add_arguments, new_config=new_config, create_run=create_run,
    open_run=open_run, trainer_options=trainer_options, eval_items=eval_items,
    predict=predict, render=render, report=report, add_report_arguments=add_report_arguments,
    eval_options=("capture",), check_eval=check_eval, summary=summary, example=example))
