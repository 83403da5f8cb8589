"""``python -m pica_mi.train.export SRC DST [--float32]``: a run's checkpoint without its
optimiser state, its weights in float16 (:func:`pica_mi.train.checkpoint.
weights_only_checkpoint`): the small final state committed beside a headline result, so that
it can be evaluated, rendered and reported without retraining."""
from __future__ import annotations

from pathlib import Path

import torch

from pica_mi.train.checkpoint import weights_only_checkpoint


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m pica_mi.train.export", description=__doc__)
    ap.add_argument("src", help="a checkpoint (RUN/checkpoints/step_*.pt)")
    ap.add_argument("dst", help="the weights-only file to write (keep the step_*.pt name so "
                                "that a run folder finds it)")
    ap.add_argument("--float32", action="store_true", help="keep the weights in float32")
    args = ap.parse_args(argv)
    if Path(args.src).resolve() == Path(args.dst).resolve():
        raise SystemExit("SRC and DST are the same file")
    dst = weights_only_checkpoint(args.src, args.dst, None if args.float32 else torch.float16)
    print(f"{dst}: {dst.stat().st_size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
