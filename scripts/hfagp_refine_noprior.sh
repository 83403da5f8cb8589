#!/usr/bin/env bash
# The no-prior baseline at the settings of scripts/hfagp_refine.sh (fine-tuning from the
# start, the squared error on sRGB, 8,000 steps), as well as it trains: with
# --plane-refine 2 at the method's learning rates a freshly initialised generator stops
# learning within 40 steps (every ray's gradient vanishes; the record's dead/ folder), so the
# baseline runs without the refinement, and with it at a tenth of the generator's learning
# rate (--refine-lr-scale 0.1). Then `report monocular` of the refined RGB run against both:
# off view is where the prior has to earn its place.
# Writes docs/results/monocular/studies/refine_noprior/.
#
#   bash scripts/hfagp_refine_noprior.sh    # after scripts/hfagp_refine.sh (its RGB run)
set -euo pipefail
cd "$(dirname "$0")/.."
PM=${PM:-.venv/bin/pica-mi}
PY=${PY:-.venv/bin/python}
VIDEO=${VIDEO:-out/th_seed1}
PRIOR=${PRIOR:-docs/results/prior/full}
RUNS=${RUNS:-out/hfagp_refine}
RECORD=${RECORD:-docs/results/monocular/studies/refine_noprior}
METHOD=${METHOD:-$RUNS/rgb_refine2}
ITERS=${ITERS:-8000}
mkdir -p "$RUNS" "$RECORD"

fit() {  # NAME SETTING...
  local name=$1; shift
  if [ -f "$RUNS/$name/summary.json" ]; then return; fi
  local resume=()
  [ -f "$RUNS/$name/monocular.json" ] && resume=(--resume)
  "$PM" fit monocular --video "$VIDEO" --prior "$PRIOR" --out "$RUNS/$name" --threads 1 \
    --log-every 20 --checkpoint-every 250 --image-every 1000 --quiet --no-prior \
    --finetune-from 0 --loss-space srgb --iters "$ITERS" "${resume[@]}" "$@" \
    > "$RUNS/$name.log" 2>&1
  "$PY" benchmarks/run_summary.py "$RUNS/$name" --json "$RUNS/$name/summary.json"
}

fit noprior_8k &
fit noprior_refine2_lr01 --plane-refine 2 --refine-lr-scale 0.1 &
wait

"$PM" report monocular refine2-8k="$METHOD" no-prior-8k="$RUNS/noprior_8k" \
  no-prior-refine2-lr0.1-8k="$RUNS/noprior_refine2_lr01" --capture "$VIDEO" --out "$RECORD" \
  --threads 2 --quiet
for name in noprior_8k noprior_refine2_lr01; do   # run files, metrics, final weights
  mkdir -p "$RECORD/runs/$name/checkpoints"
  cp "$RUNS/$name"/{monocular.json,trainer.json,metrics.jsonl,summary.json,basis_init.json,loss.png} \
    "$RECORD/runs/$name/"
  "$PY" -m pica_mi.train.export "$RUNS/$name/checkpoints/step_$(printf %08d "$ITERS").pt" \
    "$RECORD/runs/$name/checkpoints/step_$(printf %08d "$ITERS").pt"
  sed -i "s|$PWD/||g" "$RECORD/runs/$name/monocular.json"
done
