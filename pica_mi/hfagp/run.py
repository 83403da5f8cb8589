"""An HFA-GP run folder (``pica-mi fit monocular --video DIR --prior PRIOR --out RUN``)::

    RUN/monocular.json   the fit's configuration, the video and prior it came from, the
                         generator's class and configuration, the video's camera, splits and
                         coefficient names, and how the basis was initialised
    RUN/init.pt          the model as stage one starts: the prior's generator and the
                         initialised basis (a run resumes from it before its first checkpoint,
                         and needs the prior folder no more)
    RUN/basis_init.json  the frames the basis was initialised from and their inversion losses
    RUN/trainer.json, RUN/checkpoints/, RUN/metrics.jsonl, RUN/tensorboard/, RUN/loss.png
                         as for every fit (:class:`pica_mi.train.Trainer`)
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch

from pica_mi.hfagp.config import MonocularConfig
from pica_mi.hfagp.datamanager import MonocularData
from pica_mi.hfagp.method import MonocularMethod
from pica_mi.io import atomic_path, atomic_write_text
from pica_mi.train.runs import check_same_data, data_signature, load_newest_weights, \
    read_run_file

RUN_FILE = "monocular.json"
INIT_FILE = "init.pt"


def farthest_frames(data: MonocularData, k: int, candidates: int = 200) -> list:
    """``k`` training frames far apart in the RGB driver's input space: greedy farthest-point
    sampling from the first frame over at most ``candidates`` evenly spaced frames."""
    frames = data.train_frames
    pick = np.unique(np.linspace(0, len(frames) - 1, min(candidates, len(frames))).astype(int))
    pool = [frames[i] for i in pick]
    x = torch.stack([data.rgb_input(fr).reshape(-1) for fr in pool])
    chosen = [0]
    dist = (x - x[0]).pow(2).sum(1)
    while len(chosen) < min(k, len(pool)):
        nxt = int(torch.argmax(dist))
        chosen.append(nxt)
        dist = torch.minimum(dist, (x - x[nxt]).pow(2).sum(1))
    return [pool[i] for i in chosen]


def initial_basis(method: MonocularMethod, cfg: MonocularConfig, progress: bool = True
                  ) -> dict:
    """Set the basis of ``method`` as ``cfg.basis_init`` says; returns what was done."""
    from tqdm.auto import tqdm

    from pica_mi.hfagp.basis import basis_from_inversions, random_basis
    from pica_mi.prior.invert import InversionConfig, invert

    gen, d = method.model.generator, method.data
    if cfg.basis_init == "random" or cfg.no_prior:
        # from scratch, the offset starts as the prior fit's latents do (latent_init_std)
        raw, delta = random_basis(gen.mean_ws(), cfg.k, seed=cfg.seed,
                                  offset_std=0.1 if cfg.no_prior else 0.0)
        method.model.basis.set(raw, delta)
        return {"basis_init": "random"}
    frames = farthest_frames(d, cfg.init_frames)
    # on linear RGB, as for every recorded run: a basis start, which 4,000 steps wash out
    inv = InversionConfig(steps=cfg.init_steps, loss_space="linear", seed=cfg.seed)
    ws, record = [], []
    for fr in tqdm(frames, desc="basis from inversions", unit="frame", disable=not progress):
        w, history = invert(gen, [d.image(fr).numpy()], [d.camera], d.head_pose(fr), inv,
                            backgrounds=[d.background().numpy()])
        ws.append(w)
        record.append({"segment": fr.segment, "frame": fr.frame,
                       "loss": history[-1] if history else None, "checks": len(history)})
    raw, delta = basis_from_inversions(torch.stack(ws).cpu(), cfg.k, seed=cfg.seed)
    method.model.basis.set(raw, delta)
    return {"basis_init": "inversion", "frames": record}


def create_run(video_dir, prior_dir, run_dir, cfg: MonocularConfig, progress: bool = True
               ) -> MonocularMethod:
    """Read the video and the prior, initialise the basis and write the run folder."""
    from pica_mi.prior.generator import generator_record, load_generator

    run_dir = Path(run_dir)
    if (run_dir / RUN_FILE).exists():
        raise ValueError(f"{run_dir} already holds a monocular run; use --resume or another --out")
    if prior_dir is None:
        raise ValueError("--prior is required for a new monocular fit")
    data = MonocularData(video_dir, cfg.encoder_size, cfg.audio_window)
    generator = load_generator(prior_dir)
    torch.manual_seed(cfg.seed)
    if cfg.no_prior:
        generator = type(generator).from_config(generator.config_dict())
    method = MonocularMethod(data, generator, cfg)     # checks the drivers' inputs: fail first
    init = initial_basis(method, cfg, progress)
    run_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(run_dir / INIT_FILE) as tmp:
        torch.save(method.model.state_dict(), tmp)
    atomic_write_text(run_dir / "basis_init.json", json.dumps(init, indent=1))
    atomic_write_text(run_dir / RUN_FILE, json.dumps({
        "format": "pica-mi monocular", "version": 1, "method": "monocular",
        "video": os.fspath(Path(video_dir).resolve()),
        "prior": os.fspath(Path(prior_dir).resolve()),
        **generator_record(method.model.generator),
        "data": data_signature(data.capture), "video_data": data.describe(),
        "basis_init": init["basis_init"], "seed": cfg.seed, "config": cfg.to_json()},
        indent=1))
    return method


def open_run(run_dir, video_dir=None, load_weights: bool = True) -> MonocularMethod:
    """A monocular run, on ``video_dir`` (default the video it was fitted to), from its newest
    checkpoint (``load_weights``) or as stage one started."""
    from pica_mi.prior.generator import generator_class

    run_dir = Path(run_dir)
    info, cfg = read_run_file(run_dir, RUN_FILE, "monocular", MonocularConfig.from_json)
    video = str(video_dir) if video_dir else info.get("video")
    if not isinstance(video, str):
        raise ValueError(f"{run_dir / RUN_FILE}: no 'video' path (give --capture)")
    described = info.get("video_data") or {}
    data = MonocularData(video, cfg.encoder_size, cfg.audio_window,
                         coefficient_names=described.get("coefficient_names"),
                         camera=described.get("camera"))
    if video_dir:
        check_same_data(info.get("data"), data_signature(data.capture), video, run_dir / RUN_FILE)
    try:
        generator = generator_class(info["generator"]).from_config(info["generator_config"])
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{run_dir / RUN_FILE}: no usable generator record ({exc})") from None
    method = MonocularMethod(data, generator, cfg)
    init = run_dir / INIT_FILE
    if init.is_file():
        method.model.load_state_dict(torch.load(init, map_location="cpu", weights_only=True))
    elif not (load_weights and any((run_dir / "checkpoints").glob("step_*.pt"))):
        # a committed run may keep only its final (weights-only) checkpoint, which holds the
        # whole model; without one, the starting state is needed
        raise FileNotFoundError(f"{run_dir}: no {INIT_FILE} (the run's starting state)")
    method.checkpoint_step = 0
    method.run_dir = run_dir
    if load_weights:
        load_newest_weights(method, run_dir)
    return method
