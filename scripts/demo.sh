#!/usr/bin/env bash
# The main job on the built-in default data: synthesize the default capture (procedural head,
# 40 cameras at 128x128, 8 expression segments), fit a short PiCA avatar to it, evaluate it on
# held-out cameras and expressions, and render a turntable of the avatar.
# Outputs go to ./out/ (override with OUT=...; FIT_MINUTES=... sets the fit's length, default 5).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-out}
MINUTES=${FIT_MINUTES:-5}
ITERS=$((MINUTES * 1200))  # a cap the fit does not reach: the lr decay runs over the minutes
PM=.venv/bin/pica-mi
if [ ! -f "$OUT/capture/manifest.json" ]; then
  $PM synth --preset pica --out "$OUT/capture" --overwrite
fi
$PM info "$OUT/capture"
if [ -f "$OUT/pica/pica.json" ]; then
  echo "[demo] $OUT/pica holds a fitted avatar already (delete it to fit again)"
else
  $PM fit pica --capture "$OUT/capture" --out "$OUT/pica" --config small --batch 1 --iters "$ITERS" \
    --max-minutes "$MINUTES" --lr-schedule time
fi
for split in heldout-cameras heldout-expressions; do
  $PM eval "$OUT/pica" --split "$split" --out "$OUT/pica/metrics.json" --quiet
done
$PM render "$OUT/pica" --orbit 24 --out "$OUT/pica/turntable" --formats png,gif --quiet
echo "[demo] capture: $OUT/capture  avatar: $OUT/pica  metrics: $OUT/pica/metrics.json"
echo "[demo] turntable: $OUT/pica/turntable/orbit.gif  losses: $OUT/pica/loss.png"
