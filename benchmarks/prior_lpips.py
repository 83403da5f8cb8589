"""What the prior's LPIPS patch term (``fit prior --lambda-lpips``) costs a training step:
the default prior's step (4 images x 16 x 16 stratified rays, forward, backward, Adam) with
and without one 32 x 32 LPIPS patch, in one process, in alternating blocks so that both
see the same machine load; medians over the blocks' steps and their ratio.

Usage: python benchmarks/prior_lpips.py --corpus DIR [--steps 60] [--block 10]
                                        [--threads N] [--json PATH]
(``DIR`` a ``pica-mi synth --preset prior`` corpus)
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from _result import sync, write_result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", required=True)
    ap.add_argument("--steps", type=int, default=60, help="timed steps of each setting")
    ap.add_argument("--block", type=int, default=10, help="steps of one setting in a row")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import drjit as dr
    import torch

    import pica_mi
    from pica_mi.prior.method import PriorConfig, PriorMethod

    variant = pica_mi.set_variant()
    pica_mi.set_threads(args.threads)
    methods, opts, rngs, times = {}, {}, {}, {}
    for label, weight in (("l2", 0.0), ("l2+lpips", 1.0)):
        torch.manual_seed(0)
        m = PriorMethod(args.corpus, PriorConfig(lambda_lpips=weight))
        methods[label] = m
        opts[label] = torch.optim.Adam(m.model.parameters(), lr=1e-3)
        rngs[label] = np.random.default_rng(1)
        times[label] = []
    step = {k: 0 for k in methods}

    def run(label: str, n: int, record: bool) -> None:
        m, opt = methods[label], opts[label]
        for _ in range(n):
            sync()
            t0 = time.perf_counter()
            out = m.training_step(step[label], rngs[label])
            opt.zero_grad(set_to_none=True)
            out["loss"].backward()
            opt.step()
            sync()
            if record:
                times[label].append(1e3 * (time.perf_counter() - t0))
            step[label] += 1

    t_compile = {}
    for label in methods:
        t0 = time.perf_counter()
        run(label, args.warmup, False)
        t_compile[label] = round(time.perf_counter() - t0, 2)
    while min(len(v) for v in times.values()) < args.steps:
        for label in methods:
            run(label, args.block, True)
    med = {k: float(np.median(v)) for k, v in times.items()}
    ratio = med["l2+lpips"] / med["l2"]
    for k in methods:
        print(f"{k:9s} {med[k]:7.1f} ms per step (median of {len(times[k])})")
    print(f"LPIPS patch: {ratio:.2f}x the step time")
    write_result(args.json, "prior_lpips_step",
                 "default prior training step with one 32 x 32 LPIPS patch against without "
                 "(ours = with, reference = without; ratio = with / without)",
                 med["l2+lpips"], med["l2"], ratio=ratio,
                 threads=args.threads or dr.thread_count(), variant=variant,
                 steps_each=len(times["l2"]), warmup_seconds=t_compile,
                 medians_ms=med)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
