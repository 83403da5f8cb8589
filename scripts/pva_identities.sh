#!/usr/bin/env bash
# PVA where pixel-aligned features matter (README "People who differ, and an honest
# protocol"): two 28-person corpora with the same rig and protocol, one of ICT-FaceKit people
# (identities at natural scale, head sizes, hair volumes, beards with volume, glasses) and one
# of procedural people (one head shape, styles only). PVA (camera-summarized) and cNeRF are
# fitted on each with 10 unseen people held out: on the ICT corpus PVA with seeds 0 and 1 and
# cNeRF with its two encoders (pool, fc; the 64-d code) on seed 0, on the procedural corpus
# PVA and the pooled-encoder cNeRF on seed 0, the same settings on both corpora
# (EXTRA_SEEDS="2 3 ..." adds seeds of PVA and of the better cNeRF on the ICT corpus). Then
# `report pva` over each corpus's runs.
# Writes docs/results/pva/identities/{ict,procedural}/: report.md, report.json, views.png,
# grids, corpus.json, and runs/ (run files and float16 final weights of the seed-0 runs, so
# `pica-mi report pva pva=docs/results/pva/identities/ict/runs/pva_s0 ... --corpus CORPUS`
# evaluates them again).
#
# Every fit runs with --threads 1, two at a time on two cores. ITERS steps (default 4000).
# Runs already in $OUT/pvaid/ are kept (delete a run folder to fit it again).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${OUT:-out}
ITERS=${ITERS:-4000}
PM=.venv/bin/pica-mi
PY=.venv/bin/python
RUNS=$OUT/pvaid
RECORD=docs/results/pva/identities
SYNTH="--size 128 --identities 28 --cameras 32 --spp 25 --jobs 2 --quiet"
[ -f "$OUT/ict_corpus/corpus.json" ] || $PM synth --preset pva --head ict --out "$OUT/ict_corpus" $SYNTH
[ -f "$OUT/proc_corpus/corpus.json" ] || $PM synth --preset pva --out "$OUT/proc_corpus" $SYNTH

fit() {  # corpus (ict|proc), run name, options...
  local corpus=$1 name=$2; shift 2
  local dir=$RUNS/$corpus/$name
  if [ -f "$dir/metrics.jsonl" ] && grep -q "\"step\": $ITERS," "$dir/metrics.jsonl"; then
    return 0
  fi
  rm -rf "$dir"
  local splits=(--heldout-identities 10)
  [ "$name" != pva_s0 ] && splits=(--splits-from "$RUNS/$corpus/pva_s0")
  $PM fit pva --corpus "$OUT/${corpus}_corpus" --out "$dir" --hidden 32 32 --iters "$ITERS" \
    --threads 1 --quiet "${splits[@]}" "$@"
}
two() { "$@" & }  # one of two fits side by side

fit ict pva_s0 --seed 0 & fit proc pva_s0 --seed 0; wait  # the splits first
two fit ict cn_pool64_s0 --model cnerf --seed 0; fit ict cn_fc64_s0 --model cnerf --encoder fc --seed 0; wait
two fit ict pva_s1 --seed 1; fit proc cn_pool64_s0 --model cnerf --seed 0; wait
report() {  # corpus, record name, view counts ("1 2 4"), labels...
  local corpus=$1 record=$2 views=$3; shift 3
  local args=()
  for label in "$@"; do
    [ -f "$RUNS/$corpus/$label/metrics.jsonl" ] && args+=("$label=$RUNS/$corpus/$label")
  done
  rm -rf "$RECORD/$record.tmp"
  $PM report pva "${args[@]}" --out "$RECORD/$record.tmp" --views $views --table-views 2 \
    --reuse --quiet
}
report ict ict "1 2 4" pva_s0 cn_pool64_s0 cn_fc64_s0
best=$($PY -c "import json; t = json.load(open('$RECORD/ict.tmp/report.json'))['table']; \
print('fc' if t['cn_fc64_s0']['mse'] < t['cn_pool64_s0']['mse'] else 'pool')")
for s in ${EXTRA_SEEDS:-}; do
  two fit ict "pva_s$s" --seed "$s"; fit ict "cn_${best}64_s$s" --model cnerf --encoder "$best" --seed "$s"; wait
done
seeds="0 1 ${EXTRA_SEEDS:-}"
report ict ict "1 2 4" $(for s in $seeds; do echo "pva_s$s"; done) cn_pool64_s0 cn_fc64_s0 \
  $(for s in ${EXTRA_SEEDS:-}; do echo "cn_${best}64_s$s"; done)
report proc procedural 2 pva_s0 cn_pool64_s0

cp "$RUNS/heldout_colour.json" "$RECORD/" 2>/dev/null || \
  $PY benchmarks/pva_heldout_colour.py pva_s0="$RUNS/ict/pva_s0" cn_pool64_s0="$RUNS/ict/cn_pool64_s0" \
    --threads 1 --out "$RECORD/heldout_colour.json"
for record in ict procedural; do
  corpus=$([ $record = ict ] && echo ict || echo proc)
  cp "$OUT/${corpus}_corpus/corpus.json" "$RECORD/$record.tmp/"
  for run in pva_s0 $([ $record = ict ] && echo "cn_${best}64_s0" || echo cn_pool64_s0); do  # headline runs, weights only
    dst=$RECORD/$record.tmp/runs/$run
    mkdir -p "$dst/checkpoints"
    cp "$RUNS/$corpus/$run"/{pva.json,splits.json,trainer.json} "$dst/"
    last=$(ls "$RUNS/$corpus/$run"/checkpoints/step_*.pt | sort | tail -n 1)
    $PY -m pica_mi.train.export "$last" "$dst/checkpoints/$(basename "$last")"
  done
  for f in "$RECORD/$record.tmp"/*.json "$RECORD/$record.tmp"/runs/*/*.json; do
    sed -i "s#$(pwd)/##g" "$f"  # repository paths, not this machine's
  done
  rm -rf "${RECORD:?}/$record" && mv "$RECORD/$record.tmp" "$RECORD/$record"
done
cat "$RECORD/ict/report.md"
