#!/usr/bin/env bash
# HFA-GP with refined planes: the RGB and audio drivers of the 8,000-step study
# (scripts/hfagp_steps.sh: fine-tuning from the start, the squared error on sRGB) with the
# prior's 32 x 32 planes upsampled to 64 x 64 and sharpened by a small CNN trained with the
# generator (--plane-refine 2); then `report monocular` against the 8,000-step RGB run (its
# committed checkpoint) and the lip-sync measure of the audio run.
# Writes docs/results/monocular/studies/refine/.
#
#   bash scripts/hfagp_refine.sh     # 40-45 min a fit, the two side by side on 2 cores
#
# Needs out/th_seed1:  pica-mi synth --preset talking-head --size 128 --seed 1 --styles on
#                      --hair-volume on --out out/th_seed1
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-out/hfagp_refine}
RECORD=${RECORD:-docs/results/monocular/studies/refine}
REFERENCE=${REFERENCE:-docs/results/monocular/studies/steps/runs/rgb_8k}
source scripts/hfagp_lib.sh
mkdir -p "$RUNS" "$RECORD"

hfagp_fit rgb_refine2 --finetune-from 0 --loss-space srgb --plane-refine 2 &
hfagp_fit audio_refine2 --finetune-from 0 --loss-space srgb --plane-refine 2 --driver audio &
wait

"$PM" report monocular ftstart-sRGB-8k="$REFERENCE" refine2-8k="$RUNS/rgb_refine2" \
  audio-refine2-8k="$RUNS/audio_refine2" --capture "$VIDEO" --out "$RECORD" --threads 2 --quiet
"$PY" benchmarks/lip_sync.py --video "$VIDEO" --rgb "$RUNS/rgb_refine2" \
  --audio "$RUNS/audio_refine2" --out "$RUNS/lips" --json "$RECORD/lip_sync.json" \
  --figure "$RECORD/lip_sync.png" --threads 2
hfagp_keep rgb_refine2
hfagp_keep audio_refine2
