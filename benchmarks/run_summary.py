"""A fitted run's training figures from its ``metrics.jsonl`` (what the trainer logged): the
steps, the median seconds per step (from the clock between logged steps, stretches that a
``--resume`` separates left out) overall and per training stage where the run logs one
(HFA-GP's ``stage``), the start-up cost of the first logged stretch over that
median (the kernels' compilation, mostly), and the first and last logged values of every
scalar.

Usage: python benchmarks/run_summary.py RUN [--json F]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from _result import write_result


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    run = Path(args.run)
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()
               if line.strip()]
    if len(records) < 3:
        raise SystemExit(f"{run}: fewer than 3 logged steps")
    steps = np.array([r["step"] for r in records], float)
    times = np.array([r["time"] for r in records], float)
    per_step = np.diff(times) / np.maximum(np.diff(steps), 1)
    typical = float(np.median(per_step))
    pauses = int((per_step > 20 * typical).sum())          # resumes: a gap between fits
    kept = per_step <= 20 * typical
    per_stage = None
    if all("stage" in r for r in records):
        # an interval belongs to the stage its closing record logged (the stage switches at a
        # logged step when the switch step is a multiple of --log-every)
        stages = np.array([r["stage"] for r in records[1:]])
        per_stage = {str(int(k)): {"ms_per_step": 1000 * float(np.median(per_step[kept & (stages == k)])),
                                   "steps": int(np.diff(steps)[kept & (stages == k)].sum())}
                     for k in sorted(set(stages.tolist())) if (kept & (stages == k)).any()}
    per_step = per_step[kept]
    first = records[0]
    sps0 = first.get("samples_per_s")
    sps = float(np.median([r["samples_per_s"] for r in records[1:]]))
    startup = None
    if sps0:
        samples_per_step = sps * typical
        startup = first["step"] * samples_per_step / sps0 - first["step"] * typical
    fit_minutes = None
    newest = sorted((run / "checkpoints").glob("step_*.pt"))
    if newest:
        import torch

        state = torch.load(newest[-1], map_location="cpu", weights_only=False)
        seconds = (state.get("extra") or {}).get("trainer", {}).get("fit_seconds")
        fit_minutes = None if seconds is None else round(seconds / 60.0, 2)
    keys = [k for k in records[-1] if k not in ("step", "time")]
    summary = {k: {"first": records[0].get(k), "last": records[-1].get(k)} for k in keys}
    print(f"{run}: {int(steps[-1])} steps, {1000 * float(np.median(per_step)):.0f} ms per step "
          f"(median), start-up {startup:.1f} s, {pauses} resume(s), fitted for "
          f"{fit_minutes} min")
    write_result(args.json, "run_summary", f"training of {run.name}",
                 1000 * float(np.median(per_step)), unit="ms per step",
                 steps=int(steps[-1]), startup_s=startup, resumes=pauses, fit_minutes=fit_minutes,
                 per_stage=per_stage, scalars=summary)


if __name__ == "__main__":
    main()
