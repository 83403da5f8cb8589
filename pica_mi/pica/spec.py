"""PiCA's entry in the method registry (:mod:`pica_mi.methods`)."""
from __future__ import annotations

import dataclasses

from pica_mi import methods
from pica_mi.methods import ConfigOption, MethodSpec
from pica_mi.pica.config import PiCAConfig

FIT_OPTIONS = (
    ConfigOption("--heldout-cameras", "n_heldout_cameras",
                 "cameras held out for evaluation (default 4)"),
    ConfigOption("--heldout-segments", "n_heldout_segments",
                 "expression segments held out for evaluation (default 1)"),
    ConfigOption("--render-subpixels", "render_subpixels",
                 "k: trace k x k rays per pixel, box-filtered (small config: 2)"),
    ConfigOption("--background", "background",
                 "what the avatar is composited over: the capture's background plates (auto: "
                 "when it has them, the default) or black",
                 choices=("auto", "capture", "black")),
)


def add_arguments(parser) -> None:
    methods.config_options(parser, PiCAConfig, FIT_OPTIONS)
    parser.add_argument("--heldout-policy", default="random", choices=["random", "spread"],
                        help="random (default) or spread: farthest-point cameras over the rig, "
                             "its extreme views")
    parser.add_argument("--heldout-cameras-from", default=None, metavar="FILE",
                        help="a Multiface camera-split-config JSON: train on its 'train' "
                             "cameras, hold out its other 'test' cameras (or, where 'test' "
                             "repeats 'train', the capture's other cameras); overrides "
                             "--heldout-cameras and --heldout-policy")
    parser.add_argument("--size", type=int, default=None, metavar="PX",
                        help="read the capture's images at this longer side through ideal "
                             "pinhole cameras: resized, undistorted (lens distortion "
                             "removed), cached once (default: as stored; a camera with lens "
                             "distortion needs it)")


def new_config(args) -> PiCAConfig:
    from pica_mi.pica.config import get_config

    cfg = get_config(args.config)
    common = {"batch_size": args.batch, "lr": args.lr, "iters": args.iters}
    cfg = dataclasses.replace(cfg, **{k: v for k, v in common.items() if v is not None})
    return methods.apply_options(cfg, args, FIT_OPTIONS)


def create_run(args, out, cfg):
    from pica_mi.pica.run import create_run as create

    return create(args.data, out, cfg, seed=args.seed, heldout_policy=args.heldout_policy,
                  camera_split=args.heldout_cameras_from, image_size=args.size)


def open_run(run_dir, data_dir=None, load_weights: bool = True, progress: bool = True,
             args=None):
    from pica_mi.pica.run import open_run as open_

    return open_(run_dir, capture_dir=data_dir, load_weights=load_weights)


def trainer_options(cfg: PiCAConfig) -> dict:
    return {"iters": cfg.iters, "lr": cfg.lr, "lr_final": cfg.lr_final,
            "param_groups": {"pixel_decoder.uv": cfg.map_lr_multiplier}}


def eval_items(method, split: str, args=None) -> list:
    return method.data.views_of(split)


def predict(method, item) -> dict:
    segment, frame, camera = item
    p = method.predict(segment, frame, camera)
    return {"name": f"{segment}/{frame}/{camera}", "rgb": p["rgb"], "gt": p["gt"],
            "metric_mask": p["mask"], "grid_label": f"{segment}/{frame} cam {camera}",
            "fields": {"segment": segment, "frame": frame, "camera": camera}}


def summary(cfg: PiCAConfig, final: dict) -> str:
    return (f"step {final.get('step')}, loss {final.get('loss', float('nan')):.5f}, train PSNR "
            f"(linear, foreground) {final.get('psnr_linear', float('nan')):.2f} dB")


def render(args, run_dir) -> int:
    from pica_mi.pica.render import render_run

    return render_run(args, run_dir)


def example(folder) -> dict:
    """A 6-camera, 40 x 40 capture and the arguments of a 3-step fit (the chain test)."""
    from pathlib import Path

    from pica_mi.synth.synthesize import synthesize
    from pica_mi.synth.presets import preset

    cfg = preset("pica", n_cameras=6, width=40, height=40, spp=2, frames_per_segment=1,
                 albedo_size=64, unwrap_size=64, coarse_vertices=500,
                 segments={"E001_neutral": {}, "E002_jaw_open": {"jawOpen": 1.0}})
    data = synthesize(cfg, Path(folder) / "capture", progress=False)
    return {"data": data, "fit": ["--iters", "3", "--batch", "1", "--heldout-cameras", "1",
                                  "--checkpoint-every", "3", "--image-every", "0"],
            "eval": ["--split", "heldout-cameras", "--lpips", "none"],
            "render": ["--orbit", "2", "--formats", "png"], "report": None}


def use_masks_from(method, path) -> None:
    """Score against the masks of the capture ``path`` (read at the run's image size)."""
    from pica_mi.capture.overlay import MasksFrom
    from pica_mi.capture.resample import ResampledCapture, open_capture

    capture = method.data.capture
    size = capture.size if isinstance(capture, ResampledCapture) else None
    method.data.capture = MasksFrom(capture, open_capture(path, size))
    method.data._views.clear()


SPEC = methods.register(MethodSpec(
    title="PiCA",
    name="pica", help="Pixel Codec Avatars on a multi-view capture", run_file="pica.json",
    data_option="capture", data_help="capture folder",
    splits=("train", "heldout-cameras", "heldout-expressions"),
    add_arguments=add_arguments, new_config=new_config, create_run=create_run,
    open_run=open_run, trainer_options=trainer_options, eval_items=eval_items,
    predict=predict, render=render, summary=summary,
    grid_title=lambda method, split, args: f"PiCA, {split}", example=example,
    use_masks_from=use_masks_from))
