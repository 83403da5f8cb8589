"""The generative prior's entry in the method registry: ``pica-mi fit prior --corpus DIR
--out PRIOR`` (an auto-decoder on a ``synth --preset prior`` corpus), ``eval`` (the trained
people at held-out cameras), ``render`` (a person, or ``--random N`` new heads on an orbit),
``report prior PRIOR`` (the held-out people inverted and tuned, scored at cameras they were
never seen from: :mod:`pica_mi.prior.report`)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from pica_mi import methods
from pica_mi.methods import ConfigOption, MethodSpec
from pica_mi.prior.method import PriorConfig

FIT_OPTIONS = (
    ConfigOption("--heldout-identities", "n_heldout_identities",
                 "people never trained on, for inversion (default 8)"),
    ConfigOption("--heldout-cameras", "n_heldout_cameras", "default 2"),
    ConfigOption("--train-identities", "n_train_identities",
                 "train on N of the people left after holding out (default 0: all of them; "
                 "the held-out people stay the same)"),
    ConfigOption("--ray-grid", "ray_grid",
                 "G: one random ray per cell of a G x G grid per image (default 16)"),
    ConfigOption("--samples", "generator.n_samples", "samples per ray (default 48)"),
    ConfigOption("--latent-dim", "generator.latent_dim", "latent width (default 64)"),
    ConfigOption("--plane-resolution", "generator.plane_resolution",
                 "tri-plane resolution, a power of two (default 32)"),
    ConfigOption("--plane-channels", "generator.plane_channels", "default 16"),
    ConfigOption("--synthesis-width", "generator.synthesis_width",
                 "channels of the synthesis network (default 32)"),
    ConfigOption("--lambda-u", "lambda_u", "L2 prior on the people's latents (default 1e-3)"),
    ConfigOption("--lambda-v", "lambda_v",
                 "L2 prior on the expressions' offsets (default 1e-2)"),
    ConfigOption("--lambda-lpips", "lambda_lpips",
                 "weight of LPIPS on one patch of a step's first image (default 0: off)"),
    ConfigOption("--lpips-patch", "lpips_patch", "the patch's side in rays (default 32)"),
    ConfigOption("--lpips-stride", "lpips_stride",
                 "pixels between the patch's rays (default 2: 32 rays span 63 pixels)"),
    ConfigOption("--lpips-every", "lpips_every", "a patch every N steps (default 1)"),
)


def add_arguments(parser) -> None:
    methods.config_options(parser, PriorConfig, FIT_OPTIONS)


def new_config(args) -> PriorConfig:
    from pica_mi.prior.generator import TriplaneGeneratorConfig

    gen = TriplaneGeneratorConfig.paper() if args.config == "paper" else TriplaneGeneratorConfig()
    cfg = PriorConfig(generator=gen, seed=args.seed)
    common = {"batch_size": args.batch, "lr": args.lr, "iters": args.iters}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in common.items() if v is not None})
    cfg = methods.apply_options(cfg, args, FIT_OPTIONS)
    from pica_mi.prior.networks import PlaneSynthesis

    PlaneSynthesis(cfg.generator.latent_dim, cfg.generator.plane_resolution, 1, 1)  # validates
    return cfg


def create_run(args, out, cfg):
    from pica_mi.prior.run import create_run as create

    return create(args.data, out, cfg, seed=args.seed)


def open_run(run_dir, data_dir=None, load_weights: bool = True, progress: bool = True,
             args=None):
    from pica_mi.prior.run import open_run as open_

    return open_(run_dir, corpus_dir=data_dir, load_weights=load_weights)


def trainer_options(cfg: PriorConfig) -> dict:
    return {"iters": cfg.iters, "lr": cfg.lr, "lr_final": cfg.lr_final}


def eval_items(method, split: str, args=None) -> list:
    """(person index, segment index, frame, camera) of the trained people: every segment at
    the held-out cameras (``heldout-cameras``) or at the training cameras (``train``)."""
    sp = method.data.splits
    cams = sp.heldout_cameras if split == "heldout-cameras" else sp.train_cameras
    items = []
    for p, person in enumerate(method.people):
        for e, seg in enumerate(method.segments):
            for _, frame in method.data.frames(person, [seg]):
                items += [(p, e, frame, c) for c in cams]
    return items


def predict(method, item) -> dict:
    p, e, frame, cam = item
    out = method.predict(p, e, frame, cam)
    person, seg = method.people[p], method.segments[e]
    return {"name": f"{person}/{seg}/{frame}/{cam}", "rgb": out["rgb"], "gt": out["gt"],
            "metric_mask": None, "extra": {}, "grid_label": f"{person} {seg} cam {cam}",
            "fields": {"identity": person, "segment": seg, "frame": frame, "camera": cam}}


def summary(cfg: PriorConfig, final: dict) -> str:
    return (f"prior (tri-plane), step {final.get('step')}, loss "
            f"{final.get('loss', float('nan')):.5f}, train PSNR (linear, sampled rays) "
            f"{final.get('psnr_linear', float('nan')):.2f} dB")


def render(args, run_dir) -> int:
    from pica_mi.prior.render import render_run

    return render_run(args, run_dir)


def add_report_arguments(parser) -> None:
    from pica_mi.prior.invert import InversionConfig
    from pica_mi.prior.report import HeldoutConfig

    inv, held = InversionConfig(), HeldoutConfig()
    parser.add_argument("prior", metavar="PRIOR", help="a fitted prior (pica-mi fit prior)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--views", type=int, default=held.n_views,
                        help="input images per person (default 1: the most frontal camera)")
    parser.add_argument("--segment", default=None,
                        help="the expression inverted (default the neutral one)")
    parser.add_argument("--max-people", type=int, default=None,
                        help="the first N held-out people only (default all)")
    parser.add_argument("--steps", type=int, default=inv.steps,
                        help=f"inversion steps at most ({inv.steps})")
    parser.add_argument("--pti-steps", type=int, default=inv.pti_steps,
                        help=f"pivotal-tuning steps at most ({inv.pti_steps})")
    parser.add_argument("--lr", type=float, default=inv.lr, help="inversion learning rate")
    parser.add_argument("--pti-lr", type=float, default=inv.pti_lr,
                        help="pivotal-tuning learning rate")
    parser.add_argument("--ray-grid", type=int, default=inv.ray_grid,
                        help="G x G rays per image and step")
    parser.add_argument("--loss-space", default=inv.loss_space, choices=("linear", "srgb"),
                        help=f"the squared error of inversion and PTI on linear RGB or on "
                             f"sRGB (default {inv.loss_space})")
    parser.add_argument("--reference", nargs="*", default=[], metavar="LABEL=RUN",
                        help="PVA / cNeRF runs on the same corpus holding out the same "
                             "people, rendered at the same cameras")
    parser.add_argument("--reference-views", type=int, default=held.reference_views,
                        help=f"input views of the references (default {held.reference_views})")
    parser.add_argument("--corpus", default=None, help="the corpus, if it moved")
    parser.add_argument("--lpips", default="alex", choices=("alex", "vgg", "none"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None,
                        help="CPU threads for PyTorch and Dr.Jit (default: all cores)")
    parser.add_argument("--quiet", action="store_true")


def report(args) -> int:
    import pica_mi
    from pica_mi.io import check_output_folder
    from pica_mi.prior.invert import InversionConfig
    from pica_mi.prior.report import HeldoutConfig, heldout_report
    from pica_mi.prior.run import RUN_FILE, open_run as open_prior
    from pica_mi.pva.run import RUN_FILE as PVA_FILE

    inv = InversionConfig(steps=args.steps, pti_steps=args.pti_steps, lr=args.lr,
                          pti_lr=args.pti_lr, ray_grid=args.ray_grid,
                          loss_space=args.loss_space, seed=args.seed)
    cfg = HeldoutConfig(n_views=args.views, segment=args.segment, max_people=args.max_people,
                        reference_views=args.reference_views, inversion=inv)
    methods.check_positive("threads", args.threads)
    out = check_output_folder(args.out)
    if not (Path(args.prior) / RUN_FILE).is_file():
        raise FileNotFoundError(f"{args.prior}: not a fitted prior (no {RUN_FILE})")
    refs = {}
    for item in args.reference:
        label, _, path = item.partition("=") if "=" in item else (Path(item).name, "", item)
        if not (Path(path) / PVA_FILE).is_file():
            raise FileNotFoundError(f"{path}: not a PVA / cNeRF run (no {PVA_FILE})")
        if label in refs or label in ("inversion", "pti"):
            raise ValueError(f"reference label {label!r} is taken")
        refs[label] = path
    pica_mi.set_variant(args.variant)
    pica_mi.set_threads(args.threads)
    method = open_prior(args.prior, corpus_dir=args.corpus)
    heldout_report(method, cfg, out, prior_dir=args.prior, references=refs,
                   corpus_dir=args.corpus, lpips=None if args.lpips == "none" else args.lpips,
                   progress=not args.quiet)
    print((out / "report.md").read_text())
    return 0


def example(folder) -> dict:
    """A 3-person, 5-camera, 24 x 24 prior corpus (two expressions; the procedural head
    where the ICT-FaceKit assets are missing) and a 2-step fit."""
    from pica_mi.head import ict_default_path
    from pica_mi.synth.presets import preset
    from pica_mi.synth.synthesize import synthesize

    head = "ict" if (ict_default_path() / "ict_facekit.npz").is_file() else "procedural"
    cfg = preset("prior", head=head, n_identities=3, n_cameras=5, width=24, height=24, spp=2,
                 albedo_size=64, unwrap_size=32, coarse_vertices=400, hair_volume=False,
                 segments={"E001_neutral": {}, "E002_jaw_open": {"jawOpen": 0.8}})
    data = synthesize(cfg, Path(folder) / "corpus", progress=False)
    return {"data": data,
            "fit": ["--iters", "2", "--samples", "8", "--ray-grid", "4", "--batch", "1",
                    "--heldout-identities", "1", "--heldout-cameras", "1", "--latent-dim",
                    "8", "--plane-resolution", "8", "--plane-channels", "4",
                    "--synthesis-width", "8", "--checkpoint-every", "2", "--image-every", "0"],
            "eval": ["--split", "heldout-cameras", "--lpips", "none"],
            "render": ["--random", "2", "--orbit", "3", "--formats", "png"],
            "report": ["--steps", "2", "--pti-steps", "2", "--ray-grid", "4", "--lpips",
                       "none"]}


SPEC = methods.register(MethodSpec(
    title="prior",
    name="prior", help="the generative head prior (tri-plane generator, auto-decoder) on a "
                       "'synth --preset prior' corpus", run_file="prior.json",
    data_option="corpus", data_help="corpus folder with corpus.json (synth --preset prior)",
    splits=("heldout-cameras", "train"),
    add_arguments=add_arguments, new_config=new_config, create_run=create_run,
    open_run=open_run, trainer_options=trainer_options, eval_items=eval_items,
    predict=predict, render=render, report=report,
    add_report_arguments=add_report_arguments, summary=summary, example=example))
