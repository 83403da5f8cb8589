"""A PiCA run folder: creating it (splits, configuration), reopening it, evaluating it.

::

    RUN/pica.json        method configuration and the capture it was fitted to
    RUN/splits.json      held-out cameras and expression segments
    RUN/trainer.json     trainer configuration
    RUN/checkpoints/     step_XXXXXXXX.pt (atomic; the newest good one is used)
    RUN/metrics.jsonl    training log; RUN/tensorboard/ TensorBoard; RUN/loss.png
"""
from __future__ import annotations

import json
from pathlib import Path

import torch

from pica_mi.capture.resample import open_capture
from pica_mi.io import atomic_write_text
from pica_mi.pica.config import PiCAConfig
from pica_mi.pica.method import PiCAMethod
from pica_mi.train import Splits, make_splits
from pica_mi.train.runs import (check_same_data, data_signature, load_newest_weights,
                                read_run_file, recorded_data)

RUN_FILE = "pica.json"


def create_run(capture_dir, run_dir, cfg: PiCAConfig, seed: int = 0,
               heldout_policy: str = "random", camera_split=None,
               image_size: int | None = None) -> PiCAMethod:
    """Choose and record the splits and the configuration, and build the method (seeded).

    ``heldout_policy``: ``random`` holds out a seeded random choice of cameras; ``spread``
    picks them by farthest-point sampling over the rig, which favours its extreme
    (extrapolated) views. ``camera_split``: a Multiface camera split JSON naming the training
    and held-out cameras instead (:func:`pica_mi.capture.multiface.read_camera_split`).
    ``image_size``: read the capture at that longer image side through ideal pinhole cameras
    (:class:`pica_mi.capture.resample.ResampledCapture`: resized and undistorted), recorded
    in ``pica.json`` so that ``eval`` and ``render`` read it the same way."""
    import dataclasses

    from pica_mi.capture.multiface import read_camera_split

    if heldout_policy not in ("random", "spread"):
        raise ValueError(f"unknown held-out policy '{heldout_policy}'; choose random or spread")
    capture = open_capture(capture_dir, image_size)
    lens = [c for c, cam in capture.cameras.items() if cam.has_distortion]
    if lens:
        raise ValueError(f"{capture.root}: camera {lens[0]} has lens distortion (and "
                         f"{len(lens) - 1} more); fit with --size PX to read the images "
                         "undistorted")
    run_dir = Path(run_dir)
    if (run_dir / RUN_FILE).exists():
        raise ValueError(f"{run_dir} already holds a PiCA run; use --resume or another --out")
    segments = list(capture.segments)
    split_cams = None if camera_split is None else read_camera_split(camera_split,
                                                                     capture.camera_ids)
    splits = make_splits(capture.camera_ids, segments,
                         cfg.n_heldout_cameras if split_cams is None else 0,
                         min(cfg.n_heldout_segments, max(len(segments) - 1, 0)), seed,
                         camera_positions=None if heldout_policy == "random" else
                         {c: cam.center for c, cam in capture.cameras.items()})
    if split_cams is not None:
        splits = dataclasses.replace(splits, train_cameras=split_cams[0],
                                     heldout_cameras=split_cams[1],
                                     extra={**splits.extra,
                                            "camera_split": str(camera_split)})
        cfg = dataclasses.replace(cfg, n_heldout_cameras=len(split_cams[1]))
    torch.manual_seed(seed)
    method = PiCAMethod(capture, splits, cfg)  # reads every training frame: fail before writing
    _warn_missing(capture)  # once the capture is known to be readable: errors stay one line
    run_dir.mkdir(parents=True, exist_ok=True)
    splits.save(run_dir / "splits.json")
    atomic_write_text(run_dir / RUN_FILE, json.dumps({
        "method": "pica", "capture": str(Path(capture_dir).resolve()), "seed": seed,
        "image_size": image_size, "data": data_signature(capture), "config": cfg.to_json()},
        indent=1))
    return method


def _warn_missing(capture) -> None:
    """Say on stderr what a capture without masks or plates means for the fit."""
    import sys

    info = capture.summary()
    if info["masks"]["present"] == 0:
        print(f"pica-mi: warning: {capture.root} has no masks: the image loss runs over the "
              "whole image, background and shoulders included (`pica-mi prepare "
              f"{capture.root}` estimates masks from the tracked meshes)", file=sys.stderr)
    if info["backgrounds"]["present"] == 0:
        print(f"pica-mi: warning: {capture.root} has no background plates: the avatar is "
              "composited over black (`pica-mi prepare` estimates plates from the frames)",
              file=sys.stderr)


def read_run_info(run_dir) -> tuple[dict, PiCAConfig]:
    """``RUN/pica.json`` and the :class:`PiCAConfig` in it; ValueError naming the file when
    it is not valid JSON or lacks / garbles the configuration."""
    return read_run_file(run_dir, RUN_FILE, "PiCA", PiCAConfig.from_json)


def _check_splits(splits: Splits, capture, path: Path) -> None:
    for what, names, known in (("camera", splits.train_cameras + splits.heldout_cameras,
                                capture.cameras),
                               ("segment", splits.train_segments + splits.heldout_segments,
                                capture.segments)):
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ValueError(f"{path}: {what}(s) {unknown[:5]} not in capture {capture.root}")


def open_run(run_dir, capture_dir=None, load_weights: bool = True) -> PiCAMethod:
    """Rebuild the method of a run (optionally on a moved capture) with its newest good
    checkpoint loaded."""
    run_dir = Path(run_dir)
    if not (run_dir / RUN_FILE).is_file():
        raise FileNotFoundError(f"{run_dir}: not a PiCA run (no {RUN_FILE})")
    info, cfg = read_run_info(run_dir)
    if not capture_dir and not isinstance(info.get("capture"), str):
        raise ValueError(f"{run_dir / RUN_FILE}: no 'capture' path (give --capture)")
    size = info.get("image_size")
    if size is not None and (isinstance(size, bool) or not isinstance(size, int)):
        raise ValueError(f"{run_dir / RUN_FILE}: image_size must be a whole number, got "
                         f"{size!r}")
    capture = open_capture(capture_dir or info["capture"], size)
    recorded = recorded_data(info, "capture", capture.root,
                             lambda path: data_signature(open_capture(path, size)))
    check_same_data(recorded, data_signature(capture), capture.root, run_dir / RUN_FILE)
    splits = Splits.load(run_dir / "splits.json")
    _check_splits(splits, capture, run_dir / "splits.json")
    torch.manual_seed(info.get("seed", 0))
    method = PiCAMethod(capture, splits, cfg)
    if load_weights:
        load_newest_weights(method, run_dir)
    return method


def evaluate(method: PiCAMethod, split: str, max_images: int | None = None,
             grid_path=None, progress: bool = True, lpips: str | None = "alex"
             ) -> tuple[dict, list]:
    """Metrics of ``split`` (MSE on 0-255 images over the foreground, PSNR, SSIM, and LPIPS
    with the ``lpips`` network when its weights are installed) and the per-image list; writes
    an image grid of a few views when ``grid_path`` is given
    (:func:`pica_mi.methods.evaluate`)."""
    from pica_mi import methods

    return methods.evaluate(methods.get("pica"), method, split, None, max_images, grid_path,
                            progress, lpips)
