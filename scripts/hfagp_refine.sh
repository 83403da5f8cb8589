#!/usr/bin/env bash
# HFA-GP with refined planes: the RGB and audio drivers of the 8,000-step study
# (scripts/hfagp_steps.sh: fine-tuning from the start, the squared error on sRGB) with the
# prior's 32 x 32 planes upsampled to 64 x 64 and sharpened by a small CNN trained with the
# generator (--plane-refine 2); then `report monocular` against the 8,000-step RGB run (its
# committed checkpoint) and the lip-sync measure of the audio run.
# Writes docs/results/monocular/studies/refine/.
#
#   bash scripts/hfagp_refine.sh     # about an hour a fit, the two side by side on 2 cores
#
# Needs out/th_seed1:  pica-mi synth --preset talking-head --size 128 --seed 1 --styles on
#                      --hair-volume on --out out/th_seed1
set -euo pipefail
cd "$(dirname "$0")/.."
PM=${PM:-.venv/bin/pica-mi}
PY=${PY:-.venv/bin/python}
VIDEO=${VIDEO:-out/th_seed1}
PRIOR=${PRIOR:-docs/results/prior/full}
RUNS=${RUNS:-out/hfagp_refine}
RECORD=${RECORD:-docs/results/monocular/studies/refine}
REFERENCE=${REFERENCE:-docs/results/monocular/studies/steps/runs/rgb_8k}
ITERS=${ITERS:-8000}
mkdir -p "$RUNS" "$RECORD"

fit() {  # NAME SETTING...
  local name=$1; shift
  if [ -f "$RUNS/$name/summary.json" ]; then return; fi
  local resume=()
  [ -f "$RUNS/$name/monocular.json" ] && resume=(--resume)
  "$PM" fit monocular --video "$VIDEO" --prior "$PRIOR" --out "$RUNS/$name" --threads 1 \
    --log-every 20 --checkpoint-every 250 --image-every 1000 --quiet \
    --finetune-from 0 --loss-space srgb --plane-refine 2 --iters "$ITERS" "${resume[@]}" "$@" \
    > "$RUNS/$name.log" 2>&1
  "$PY" benchmarks/run_summary.py "$RUNS/$name" --json "$RUNS/$name/summary.json"
}

fit rgb_refine2 &
fit audio_refine2 --driver audio &
wait

"$PM" report monocular ftstart-sRGB-8k="$REFERENCE" refine2-8k="$RUNS/rgb_refine2" \
  audio-refine2-8k="$RUNS/audio_refine2" --capture "$VIDEO" --out "$RECORD" --threads 2 --quiet
"$PY" benchmarks/lip_sync.py --video "$VIDEO" --rgb "$RUNS/rgb_refine2" \
  --audio "$RUNS/audio_refine2" --out "$RUNS/lips" --json "$RECORD/lip_sync.json" \
  --figure "$RECORD/lip_sync.png" --threads 2
for name in rgb_refine2 audio_refine2; do   # the record: run files, metrics, final weights in float16
  mkdir -p "$RECORD/runs/$name/checkpoints"
  cp "$RUNS/$name"/{monocular.json,trainer.json,metrics.jsonl,summary.json,basis_init.json,loss.png} \
    "$RECORD/runs/$name/"
  "$PY" -m pica_mi.train.export "$RUNS/$name/checkpoints/step_$(printf %08d "$ITERS").pt" \
    "$RECORD/runs/$name/checkpoints/step_$(printf %08d "$ITERS").pt"
  sed -i "s|$PWD/||g" "$RECORD/runs/$name/monocular.json"
done
