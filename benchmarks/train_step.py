"""One training step of PiCA or PVA, timed part by part, so that the next optimisation is
chosen from a profile: data, encoder, decoders, mesh, render (forward through ``dr.wrap``),
losses, backward (PyTorch and Dr.Jit's replay together), Adam.

The method is built through the registry exactly as ``pica-mi fit`` builds it (the ``small``
configuration; PVA with ``--hidden 32 32``, the width of every PVA result), on a capture of
the size a fit uses: PiCA a 128 x 128 capture (8 cameras: the step's cost does not depend on
how many cameras the rig has), PVA a 128 x 128 corpus of 4 people (one held out). They are synthesized
into ``--data`` the first time (a minute or two) and reused afterwards.

Usage: python benchmarks/train_step.py --method pica|pva [--data DIR] [--steps 20]
                                       [--threads N] [--json PATH]
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from _result import result_record, sync

FIT_ARGS = {"pica": [], "pva": ["--hidden", "32", "32", "--heldout-identities", "1",
                                 "--conditioning-pool", "6", "--heldout-cameras", "2"]}


class Timers:
    """Wall time per label of wrapped callables in the current step (nested calls count
    once, in the outer; queued Dr.Jit and CUDA work is waited for at both ends)."""

    def __init__(self):
        self.total = defaultdict(float)
        self._depth = 0

    def wrap(self, owner, name: str, label: str) -> None:
        inner = getattr(owner, name)

        def timed(*a, **k):
            if self._depth:
                return inner(*a, **k)
            self._depth += 1
            sync()
            t0 = time.perf_counter()
            try:
                return inner(*a, **k)
            finally:
                sync()
                self.total[label] += time.perf_counter() - t0
                self._depth -= 1

        setattr(owner, name, timed)


def _data(method: str, folder: Path, size: int) -> Path:
    from pica_mi.synth.synthesize import synthesize
    from pica_mi.synth.presets import preset

    target = folder / f"{method}_{size}"
    marker = target / ("corpus.json" if method == "pva" else "KRT")
    if marker.exists():
        return target
    small = {} if size >= 64 else {"spp": 2, "albedo_size": 64, "unwrap_size": 64,
                                   "coarse_vertices": 500}
    cfg = preset("pica", n_cameras=8, width=size, height=size, **small) if method == "pica" \
        else preset("pva", n_identities=4, n_cameras=12, width=size, height=size, **small)
    print(f"synthesizing {target} (once)", flush=True)
    return synthesize(cfg, target, progress=False)


def _instrument(name: str, method, timers: Timers) -> None:
    model = method.model
    if name == "pica":
        timers.wrap(method.data, "sample", "data")
        timers.wrap(model, "encode", "encoder")
        timers.wrap(model, "decode", "decoders")
        timers.wrap(method.data.mapper, "sample", "mesh S(G)")
        timers.wrap(method.renderer, "render", "render (raster + pixel decoder)")
        timers.wrap(model.smoothness, "gradient_term", "smoothness")
        timers.wrap(model.smoothness, "laplacian_term", "smoothness")
    else:
        timers.wrap(method.data, "sample", "data")
        timers.wrap(method.data, "image", "data")
        timers.wrap(method.data, "conditioning_images", "data")
        net = "features" if method.cfg.model == "pva" else "encoder"
        timers.wrap(getattr(model, net), "forward", "feature extractor")
        timers.wrap(method.renderer, "render", "render (volume integrator)")
        timers.wrap(model.background, "forward", "background, colour")
        timers.wrap(model.colour, "forward", "background, colour")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", choices=sorted(FIT_ARGS), required=True)
    ap.add_argument("--data", default=str(Path(tempfile.gettempdir()) / "pica-mi-bench"),
                    help="folder for the synthesized capture (reused)")
    ap.add_argument("--size", type=int, default=128, help="image size (default 128)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=10,
                    help="steps before timing: they compile the kernels (PVA compiles one per "
                         "conditioning-view count, drawn at random; default 10)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--fit", nargs=argparse.REMAINDER, default=[],
                    help="further pica-mi fit options, after the method's defaults (e.g. "
                         "--fit --hidden 8 --views 1 for a quick check)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import torch

    import pica_mi

    variant = pica_mi.set_variant()
    import drjit as dr

    pica_mi.set_threads(args.threads)
    from pica_mi import methods
    from pica_mi.cli.main import build_parser

    spec = methods.get(args.method)
    data = _data(args.method, Path(args.data), args.size)
    with tempfile.TemporaryDirectory() as tmp:
        fit = build_parser().parse_args(["fit", spec.name, f"--{spec.data_option}", str(data),
                                         "--out", str(Path(tmp) / "run"), "--quiet",
                                         *FIT_ARGS[args.method], *args.fit])
        cfg = spec.new_config(fit)
        method = spec.create_run(fit, Path(tmp) / "run", cfg)
    options = spec.trainer_options(cfg)
    optimizer = torch.optim.Adam([p for p in method.model.parameters() if p.requires_grad],
                                 lr=options["lr"])
    rng = np.random.default_rng(0)
    timers = Timers()

    def step(k: int) -> dict:
        timers.total.clear()
        sync()
        t0 = time.perf_counter()
        losses = method.training_step(k, rng)
        sync()
        t1 = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        losses["loss"].backward()
        sync()
        t2 = time.perf_counter()
        optimizer.step()
        if hasattr(method, "after_step"):
            with torch.no_grad():
                method.after_step(k)
        sync()
        t3 = time.perf_counter()
        parts = dict(timers.total)
        parts["forward, other"] = max(t1 - t0 - sum(parts.values()), 0.0)
        parts["backward (torch + Dr.Jit replay)"] = t2 - t1
        parts["Adam, after_step"] = t3 - t2
        return {"total": t3 - t0, **parts}

    t0 = time.perf_counter()
    for k in range(1, args.warmup + 1):
        step(k)
    warmup_s = time.perf_counter() - t0
    _instrument(args.method, method, timers)
    steps = [step(args.warmup + k) for k in range(1, args.steps + 1)]
    # medians: a kernel still compiling in a timed step (PVA: a view count not drawn during the
    # warm-up) is one outlier, not a tenth of the mean
    median = 1000 * float(np.median([s["total"] for s in steps]))
    labels = sorted({k for s in steps for k in s if k != "total"})
    per_step = {k: 1000 * float(np.median([s.get(k, 0.0) for s in steps])) for k in labels}
    per_step = dict(sorted(per_step.items(), key=lambda kv: -kv[1]))
    total = sum(per_step.values())
    setting = " ".join([cfg.name, *FIT_ARGS[args.method], *args.fit])
    print(f"{args.method} training step ({setting}, {args.size}x{args.size}), "
          f"{variant}, threads: torch {torch.get_num_threads()}, Dr.Jit {dr.thread_count()}; "
          f"median {median:.1f} ms over {args.steps} steps (the first {args.warmup}: "
          f"{warmup_s:.1f} s, compiling); medians per part:")
    for k, v in per_step.items():
        print(f"  {k:36s} {v:8.1f} ms  {v / total:5.1%}")
    if args.json:
        record = result_record(
            f"{args.method}_step", f"{args.method} training step, part by part "
            f"({setting}, {args.size}x{args.size})",
            median, unit="ms", variant=variant, parts_ms=per_step,
            shares={k: v / total for k, v in per_step.items()},
            warmup_s=warmup_s, steps=args.steps,
            threads={"torch": torch.get_num_threads(), "drjit": dr.thread_count()})
        Path(args.json).write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
