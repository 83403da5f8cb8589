#!/usr/bin/env bash
# HFA-GP with twice the steps: the RGB and audio drivers of the "both changes" runs
# (fine-tuning from the start, the squared error on sRGB) fitted for 8,000 steps instead of
# 4,000, on the seed-1 talking-head video and the default prior; then `report monocular`
# against the first RGB run (the studies' reference, which has its checkpoint) and the
# lip-sync measure of the audio run. Writes docs/results/monocular/studies/steps/.
#
#   bash scripts/hfagp_steps.sh     # 50-54 min a fit, the two side by side on 2 cores
#
# Needs out/th_seed1:  pica-mi synth --preset talking-head --size 128 --seed 1 --styles on
#                      --hair-volume on --out out/th_seed1
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-out/hfagp_steps}
RECORD=${RECORD:-docs/results/monocular/studies/steps}
source scripts/hfagp_lib.sh
mkdir -p "$RUNS" "$RECORD"

hfagp_fit rgb_8k --finetune-from 0 --loss-space srgb &
hfagp_fit audio_8k --finetune-from 0 --loss-space srgb --driver audio &
wait

"$PM" report monocular two-stage-linear-4k=docs/results/monocular/rgb \
  ftstart-sRGB-8k="$RUNS/rgb_8k" audio-ftstart-sRGB-8k="$RUNS/audio_8k" \
  --capture "$VIDEO" --out "$RECORD" --threads 2 --quiet
"$PY" benchmarks/lip_sync.py --video "$VIDEO" --rgb "$RUNS/rgb_8k" --audio "$RUNS/audio_8k" \
  --out "$RUNS/lips" --json "$RECORD/lip_sync.json" --figure "$RECORD/lip_sync.png" --threads 2
hfagp_keep rgb_8k
hfagp_keep audio_8k
