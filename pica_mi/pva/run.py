"""A PVA run folder: creating it (splits, configuration), reopening it, evaluating it.

::

    RUN/pva.json         method configuration and the corpus it was trained on
    RUN/splits.json      held-out identities, cameras and expression segments, the
                         conditioning pool
    RUN/trainer.json, RUN/checkpoints/, RUN/metrics.jsonl, RUN/tensorboard/, RUN/loss.png
                         as for every fit (:class:`pica_mi.train.Trainer`)
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import torch

from pica_mi.io import atomic_write_text
from pica_mi.pva.config import PVARunConfig
from pica_mi.pva.datamanager import (PVA_SPLITS, PVASplits, corpus_path, frontal_order,
                                     make_pva_splits, read_corpus, run_corpus)
from pica_mi.pva.method import PVAMethod
from pica_mi.train.runs import data_signature, load_newest_weights, read_run_file

RUN_FILE = "pva.json"


def create_run(corpus_dir, run_dir, cfg: PVARunConfig, seed: int = 0,
               progress: bool = True, splits: PVASplits | None = None,
               image_size: int | None = None) -> PVAMethod:
    """Choose (or take ``splits``, e.g. another run's, so that runs of different seeds or
    models share their test set) and record the splits and the configuration, and build the
    method (seeded). ``image_size``: read the corpus at that longer image side, resized and
    undistorted (:class:`pica_mi.capture.resample.ResampledCapture`), recorded in
    ``pva.json``."""
    from pica_mi.capture.resample import open_capture

    root, names = read_corpus(corpus_dir)
    run_dir = Path(run_dir)
    if (run_dir / RUN_FILE).exists():
        raise ValueError(f"{run_dir} already holds a PVA run; use --resume or another --out")
    first = open_capture(root / names[0], image_size)
    lens = [c for c, cam in first.cameras.items() if cam.has_distortion]
    if lens:
        raise ValueError(f"{first.root}: camera {lens[0]} has lens distortion (and "
                         f"{len(lens) - 1} more); fit with --size PX to read the images "
                         "undistorted")
    if splits is None:
        splits = make_pva_splits(names, first, cfg.n_heldout_identities, cfg.n_heldout_cameras,
                                 cfg.n_heldout_segments, cfg.conditioning_pool, seed,
                                 cfg.heldout_cameras)
    else:
        if not splits.conditioning_cameras:
            # a prior's splits (pica-mi fit prior) have no conditioning pool: the most
            # frontal of their training cameras become it, the held-out sets stay
            train = [c for c in splits.train_cameras if c in first.cameras]
            splits = replace(splits, conditioning_cameras=frontal_order(first.cameras, train)[
                :cfg.conditioning_pool], extra={**splits.extra, "pool": "most frontal training "
                                                                        "cameras"})
        splits.check_against(names, first)
        if max(cfg.train_views) > len(splits.conditioning_cameras):
            raise ValueError(f"train_views {cfg.train_views} exceed the splits' conditioning "
                             f"pool ({len(splits.conditioning_cameras)} cameras)")
        cfg = replace(cfg, n_heldout_identities=len(splits.heldout_identities),
                      n_heldout_cameras=len(splits.heldout_cameras),
                      n_heldout_segments=len(splits.heldout_segments),
                      conditioning_pool=len(splits.conditioning_cameras))
    torch.manual_seed(seed)
    method = PVAMethod(root, splits, cfg, progress=progress,  # reads the corpus: fail first
                       image_size=image_size)
    if first.summary()["masks"]["present"] == 0:
        import sys

        print(f"pica-mi: warning: {root} has no masks: the background model starts from "
              "plates or the per-pixel median of the frames, and the head-mask metrics are "
              f"left out (`pica-mi prepare {root}` estimates masks from the tracked meshes)",
              file=sys.stderr)
    run_dir.mkdir(parents=True, exist_ok=True)
    splits.save(run_dir / "splits.json")
    atomic_write_text(run_dir / RUN_FILE, json.dumps({
        "method": "pva", "corpus": corpus_path(root), "seed": seed, "image_size": image_size,
        "data": data_signature(first, names), "config": cfg.to_json()}, indent=1))
    return method


def read_run_info(run_dir) -> tuple[dict, PVARunConfig]:
    """``RUN/pva.json`` and the :class:`PVARunConfig` in it (see :func:`read_run_file`)."""
    return read_run_file(run_dir, RUN_FILE, "PVA", PVARunConfig.from_json)


def open_run(run_dir, corpus_dir=None, load_weights: bool = True,
             progress: bool = True, n_samples: int | None = None) -> PVAMethod:
    """The run's method with its newest good weights; ``n_samples`` renders with that many
    samples per ray instead of the n_s it was trained with (the march's quadrature is
    refined, the field is the same)."""
    run_dir = Path(run_dir)
    info, cfg = read_run_info(run_dir)
    if n_samples is not None:
        if n_samples < 1:
            raise ValueError(f"samples per ray must be >= 1, got {n_samples}")
        cfg = replace(cfg, volume=replace(cfg.volume, n_samples=int(n_samples)))
    size = info.get("image_size")
    if size is not None and (isinstance(size, bool) or not isinstance(size, int)):
        raise ValueError(f"{run_dir / RUN_FILE}: image_size must be a whole number, got "
                         f"{size!r}")
    corpus = run_corpus(info, corpus_dir, run_dir / RUN_FILE)
    splits = PVASplits.load(run_dir / "splits.json")
    torch.manual_seed(info.get("seed", 0))
    method = PVAMethod(corpus, splits, cfg, progress=progress,
                       estimate_backgrounds=not load_weights, image_size=size)
    if load_weights:
        load_newest_weights(method, run_dir)
        method.calibrate_heldout_colour()
    return method


def check_views(method: PVAMethod, n_views: int) -> None:
    """ValueError when a run that concatenates a fixed number of views is asked for another."""
    if method.cfg.model == "pva" and method.cfg.field.aggregation == "concat" and \
            n_views != method.cfg.field.n_views:
        raise ValueError(f"this run concatenates exactly {method.cfg.field.n_views} views; "
                         f"--views {n_views} is not possible")


def evaluate(method: PVAMethod, split: str, n_views: int = 2, max_images: int | None = None,
             grid_path=None, progress: bool = True, lpips: str | None = "alex"
             ) -> tuple[dict, list]:
    """Metrics of ``split`` with ``n_views`` conditioning views (MSE on 0-255 images over
    the whole image, PSNR, SSIM, LPIPS; where the corpus has masks also ``mse_face``, the
    MSE over the head mask, and ``mse_silhouette`` / ``mse_head`` / ``mse_background``, the
    shares of the whole-image MSE within 2 pixels of the head's outline, inside it and
    outside it: :func:`pica_mi.metrics.mse_regions`) and the per-image list; an image grid
    of a few samples when ``grid_path`` is given (:func:`pica_mi.methods.evaluate`)."""
    from types import SimpleNamespace

    from pica_mi import methods

    spec = methods.get("pva")
    args = SimpleNamespace(views=n_views)
    summary, per_image = methods.evaluate(spec, method, split, args, max_images, grid_path,
                                          progress, lpips)
    return {**summary, "views": n_views}, per_image
