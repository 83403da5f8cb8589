#!/usr/bin/env bash
# The real-capture experiment of scripts/real_capture.sh for PVA: a 16-person corpus
# (`synth --preset pva --size 128 --identities 16`) turned person by person into the layout of
# a Multiface download (no masks, no plates), completed by `pica-mi prepare`, and PVA fitted
# on it and on the original corpus side by side (same seed, so the same people, cameras and
# segment held out; the `small` config; ITERS steps, default 3000). Both runs are scored on the
# unseen people from 2 views against the TRUE masks (`eval --masks-from`): the whole-image MSE
# PVA's results quote, and `mse_face` over the head mask. Writes docs/results/real_capture/pva/:
# report.json (benchmarks/prepared_capture.py), metrics_*.json, conditions.json.
# Fits already in $OUT/pva_fit_* are reused (REFIT=1 refits).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-out}
ITERS=${ITERS:-3000}
RECORD=docs/results/real_capture/pva
PM=.venv/bin/pica-mi
PY=.venv/bin/python
if [ ! -f "$OUT/pva_corpus/corpus.json" ]; then
  $PM synth --preset pva --out "$OUT/pva_corpus" --size 128 --identities 16 --quiet
fi
if [ ! -f "$OUT/pva_real/identity000/prepare.json" ]; then
  rm -rf "$OUT/pva_real"
  $PY -m pica_mi.synth.real_layout "$OUT/pva_corpus" "$OUT/pva_real"
  $PM prepare "$OUT/pva_real" --quiet
fi
declare -A CORPUS=([true]="$OUT/pva_corpus" [prepared]="$OUT/pva_real")
for k in true prepared; do
  if [ -f "$OUT/pva_fit_$k/pva.json" ] && [ "${REFIT:-0}" != 1 ]; then
    echo "[real_capture_pva] $OUT/pva_fit_$k holds a fit already (REFIT=1 fits again)"; continue
  fi
  rm -rf "$OUT/pva_fit_$k"
  $PM fit pva --corpus "${CORPUS[$k]}" --out "$OUT/pva_fit_$k" --iters "$ITERS" --threads 1 \
    --seed 0 --quiet &
done
wait
rm -rf "$RECORD.tmp" && mkdir -p "$RECORD.tmp"
runs=()
for k in true prepared; do
  $PM eval "$OUT/pva_fit_$k" --split unseen-identities --views 2 --masks-from "$OUT/pva_corpus" \
    --out "$RECORD.tmp/metrics_$k.json" --quiet
  runs+=(--run "$k=$RECORD.tmp/metrics_$k.json")
done
$PY benchmarks/prepared_capture.py --estimated "$OUT/pva_real" --truth "$OUT/pva_corpus" \
  --every 4 "${runs[@]}" --pva-run "$OUT/pva_fit_prepared" --out "$RECORD.tmp/report.json"
$PY - "$RECORD.tmp" "$OUT" "$ITERS" <<'PYEOF'
import json, os, subprocess, sys
from pathlib import Path

record, out, iters = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3])
fits = {}
for k in ("true", "prepared"):
    last = json.loads((Path(out) / f"pva_fit_{k}" / "metrics.jsonl").read_text().splitlines()[-1])
    fits[k] = {"steps": last["step"]}
commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                        text=True).stdout.strip()
(record / "conditions.json").write_text(json.dumps({
    "commit": commit, "cores": os.cpu_count(), "iters": iters, "threads_per_fit": 1,
    "fits_side_by_side": 2, "fits": fits}, indent=1) + "\n")
PYEOF
for f in "$RECORD.tmp"/*.json; do
  sed -i "s#$(pwd)/##g" "$f"
done
rm -rf "$RECORD" && mv "$RECORD.tmp" "$RECORD"
cat "$RECORD/report.json"
