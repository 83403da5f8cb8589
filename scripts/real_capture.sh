#!/usr/bin/env bash
# A real capture as it comes: the default synthetic capture (what `scripts/demo.sh` synthesizes
# into out/capture) turned into the exact layout of a Multiface download (no masks, no
# background plates, no manifest; .bin meshes, a frame list, the statistics files, a camera
# split JSON), completed by `pica-mi prepare`, and PiCA fitted three ways side by side on the
# same cameras (the split JSON's) and steps:
#   true      the synthetic capture with its exact masks and plates;
#   prepared  the real layout after `pica-mi prepare` (masks from the tracked meshes, plates
#             from the frames);
#   raw       the real layout as it comes (the loss over the whole image, black background).
# Every run is scored on held-out cameras and expressions against the TRUE masks
# (`eval --masks-from`). Writes docs/results/real_capture/pica/: report.json
# (benchmarks/prepared_capture.py: masks' IoU, plates' PSNR, the three fits), metrics_*.json,
# prepare.json, conditions.json and runs/ (each fit's run files and float16 final weights, so
# `pica-mi eval docs/results/real_capture/pica/runs/prepared ...` re-evaluates it). Fits already in $OUT/fit_* are reused (REFIT=1 refits).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-out}
ITERS=${ITERS:-4000}
RECORD=docs/results/real_capture/pica
PM=.venv/bin/pica-mi
PY=.venv/bin/python
if [ ! -f "$OUT/capture/manifest.json" ]; then
  $PM synth --preset pica --out "$OUT/capture" --overwrite
fi
rm -rf "$OUT/real" "$OUT/real_prep"
$PY -m pica_mi.synth.real_layout "$OUT/capture" "$OUT/real"
$PY -m pica_mi.synth.real_layout "$OUT/capture" "$OUT/real_prep"
$PM info "$OUT/real"
$PM prepare "$OUT/real_prep"
declare -A CAP=([true]="$OUT/capture" [prepared]="$OUT/real_prep" [raw]="$OUT/real")
for k in true prepared raw; do
  if [ -f "$OUT/fit_$k/pica.json" ] && [ "${REFIT:-0}" != 1 ]; then
    echo "[real_capture] $OUT/fit_$k holds a fit already (REFIT=1 fits again)"; continue
  fi
  rm -rf "$OUT/fit_$k"
  $PM fit pica --capture "${CAP[$k]}" --out "$OUT/fit_$k" --config small --batch 1 \
    --iters "$ITERS" --threads 1 --seed 0 --heldout-cameras-from "$OUT/real/camera-split-config.json" \
    --quiet &
done
wait
rm -rf "$RECORD.tmp" && mkdir -p "$RECORD.tmp"
runs=()
for k in true prepared raw; do
  for split in heldout-cameras heldout-expressions; do
    $PM eval "$OUT/fit_$k" --split "$split" --masks-from "$OUT/capture" \
      --out "$RECORD.tmp/metrics_$k.json" --quiet
  done
  runs+=(--run "$k=$RECORD.tmp/metrics_$k.json")
done
cp "$OUT/real_prep/prepare.json" "$RECORD.tmp/"
for k in true prepared raw; do  # the runs, with float16 final weights: re-evaluable
  mkdir -p "$RECORD.tmp/runs/$k/checkpoints"
  cp "$OUT/fit_$k"/{pica.json,splits.json,trainer.json} "$RECORD.tmp/runs/$k/"
  last=$(ls "$OUT/fit_$k"/checkpoints/step_*.pt | sort | tail -n 1)
  $PY -m pica_mi.train.export "$last" "$RECORD.tmp/runs/$k/checkpoints/$(basename "$last")"
done
$PY benchmarks/prepared_capture.py --estimated "$OUT/real_prep" --truth "$OUT/capture" \
  "${runs[@]}" --out "$RECORD.tmp/report.json"
$PY - "$RECORD.tmp" "$OUT" "$ITERS" <<'PYEOF'
import json, os, subprocess, sys
from pathlib import Path

record, out, iters = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
fits = {}
for k in ("true", "prepared", "raw"):
    summary = json.loads((Path(out) / f"fit_{k}" / "metrics.jsonl").read_text().splitlines()[-1])
    fits[k] = {"steps": summary["step"]}
commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                        text=True).stdout.strip()
(record / "conditions.json").write_text(json.dumps({
    "commit": commit, "cores": os.cpu_count(), "iters": iters, "threads_per_fit": 1,
    "fits_side_by_side": 3, "fits": fits}, indent=1) + "\n")
PYEOF
for f in "$RECORD.tmp"/*.json "$RECORD.tmp"/runs/*/*.json; do  # repository paths, not this machine's
  sed -i "s#$(pwd)/##g" "$f"
done
rm -rf "$RECORD" && mv "$RECORD.tmp" "$RECORD"
cat "$RECORD/report.json"
