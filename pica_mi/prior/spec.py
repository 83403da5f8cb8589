"""The generative prior's entry in the method registry: ``pica-mi fit prior --corpus DIR
--out PRIOR`` (an auto-decoder on a ``synth --preset prior`` corpus), ``eval`` (the trained
people at held-out cameras), ``render`` (a person, or ``--random N`` new heads on an orbit)."""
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
            "report": None}


SPEC = methods.register(MethodSpec(
    title="prior",
    name="prior", help="the generative head prior (tri-plane generator, auto-decoder) on a "
                       "'synth --preset prior' corpus", run_file="prior.json",
    data_option="corpus", data_help="corpus folder with corpus.json (synth --preset prior)",
    splits=("heldout-cameras", "train"),
    add_arguments=add_arguments, new_config=new_config, create_run=create_run,
    open_run=open_run, trainer_options=trainer_options, eval_items=eval_items,
    predict=predict, render=render, summary=summary, example=example))
