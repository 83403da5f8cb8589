#!/usr/bin/env bash
# The main job on the built-in default data: synthesize the default capture (procedural head,
# 40 cameras at 128x128, 8 expression segments), describe it, and render a turntable preview.
# Outputs go to ./out/ (override with OUT=...).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-out}
PM=.venv/bin/pica-mi
if [ ! -f "$OUT/capture/manifest.json" ]; then
  $PM synth --preset pica --out "$OUT/capture" --overwrite
fi
$PM info "$OUT/capture"
$PM render "$OUT/capture" --orbit 24 --out "$OUT/preview" --formats png,gif
echo "[demo] capture in $OUT/capture, preview in $OUT/preview/orbit.gif"
