"""A prior run folder (``pica-mi fit prior --corpus DIR --out PRIOR``)::

    PRIOR/prior.json     the generator's class and configuration (what load_generator
                         reads), the fit's configuration and the corpus it was trained on
    PRIOR/splits.json    held-out people and cameras
    PRIOR/trainer.json, PRIOR/checkpoints/, PRIOR/metrics.jsonl, PRIOR/tensorboard/,
    PRIOR/loss.png       as for every fit (:class:`pica_mi.train.Trainer`)
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch

from pica_mi.io import atomic_write_text
from pica_mi.prior.generator import PRIOR_FILE, generator_record
from pica_mi.prior.method import PriorConfig, PriorMethod
from pica_mi.train.runs import data_signature, load_newest_weights, read_run_file

RUN_FILE = PRIOR_FILE


def create_run(corpus_dir, run_dir, cfg: PriorConfig, seed: int = 0) -> PriorMethod:
    """Choose and record the splits and the configuration, and build the method (seeded)."""
    from pica_mi.capture import Capture
    from pica_mi.prior.method import prior_splits
    from pica_mi.pva.datamanager import corpus_path, read_corpus

    root, names = read_corpus(corpus_dir)
    run_dir = Path(run_dir)
    if (run_dir / RUN_FILE).exists():
        raise ValueError(f"{run_dir} already holds a prior; use --resume or another --out")
    first = Capture.open(root / names[0])
    splits = prior_splits(names, first, dataclasses.replace(cfg, seed=seed))
    torch.manual_seed(seed)
    method = PriorMethod(root, cfg, splits)           # reads the corpus: fail first
    run_dir.mkdir(parents=True, exist_ok=True)
    splits.save(run_dir / "splits.json")
    atomic_write_text(run_dir / RUN_FILE, json.dumps({
        **generator_record(method.model.generator), "method": "prior",
        "corpus": corpus_path(root), "seed": seed, "data": data_signature(first, names),
        "people": method.people, "segments": method.segments,
        "config": cfg.to_json()}, indent=1))
    return method


def open_run(run_dir, corpus_dir=None, load_weights: bool = True) -> PriorMethod:
    from pica_mi.pva.datamanager import PVASplits, run_corpus

    run_dir = Path(run_dir)
    info, cfg = read_run_file(run_dir, RUN_FILE, "prior", PriorConfig.from_json)
    corpus = run_corpus(info, corpus_dir, run_dir / RUN_FILE)
    torch.manual_seed(info.get("seed", 0))
    method = PriorMethod(corpus, cfg, PVASplits.load(run_dir / "splits.json"))
    if load_weights:
        load_newest_weights(method, run_dir)
    return method
