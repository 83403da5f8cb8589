#!/usr/bin/env bash
# PVA where pixel-aligned features matter (README "People who differ, and an honest
# protocol"): two 28-person corpora with the same rig and protocol, one of ICT-FaceKit people
# (identities at natural scale, head sizes, hair volumes, beards with volume, glasses) and one
# of procedural people (one head shape, styles only). PVA (camera-summarized) and cNeRF are
# fitted on each with 10 unseen people held out: on the ICT corpus PVA with seeds 0 and 1 and
# cNeRF with its two encoders (pool, fc; the 64-d code) on seed 0, on the procedural corpus
# PVA and the pooled-encoder cNeRF on seed 0, the same settings on both corpora
# Then `report pva` over each corpus's runs. scripts/pva_identities_seeds.sh adds the
# third seeds and the cNeRF learning-rate trials on the same corpus.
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
. scripts/lib/pva_runs.sh
SYNTH="--size 128 --identities 28 --cameras 32 --spp 25 --jobs 2 --quiet"
[ -f "$OUT/ict_corpus/corpus.json" ] || $PM synth --preset pva --head ict --out "$OUT/ict_corpus" $SYNTH
[ -f "$OUT/proc_corpus/corpus.json" ] || $PM synth --preset pva --out "$OUT/proc_corpus" $SYNTH

two() { "$@" & }  # one of two fits side by side

fit ict pva_s0 --seed 0 & fit proc pva_s0 --seed 0; wait  # the splits first
two fit ict cn_pool64_s0 --model cnerf --seed 0; fit ict cn_fc64_s0 --model cnerf --encoder fc --seed 0; wait
two fit ict pva_s1 --seed 1; fit proc cn_pool64_s0 --model cnerf --seed 0; wait
report ict ict "1 2 4" pva_s0 cn_pool64_s0 cn_fc64_s0
best=$($PY -c "import json; t = json.load(open('$RECORD/ict.tmp/report.json'))['table']; \
print('fc' if t['cn_fc64_s0']['mse'] < t['cn_pool64_s0']['mse'] else 'pool')")
report ict ict "1 2 4" pva_s0 pva_s1 cn_pool64_s0 cn_fc64_s0
report proc procedural 2 pva_s0 cn_pool64_s0

cp "$RUNS/heldout_colour.json" "$RECORD/" 2>/dev/null || \
  $PY benchmarks/pva_heldout_colour.py pva_s0="$RUNS/ict/pva_s0" cn_pool64_s0="$RUNS/ict/cn_pool64_s0" \
    --threads 1 --out "$RECORD/heldout_colour.json"
for record in ict procedural; do
  corpus=$([ $record = ict ] && echo ict || echo proc)
  cp "$OUT/${corpus}_corpus/corpus.json" "$RECORD/$record.tmp/"
  for run in pva_s0 $([ $record = ict ] && echo "cn_${best}64_s0" || echo cn_pool64_s0); do
    keep_weights "$corpus" "$record" "$run"  # headline runs, weights only
  done
  publish "$record"
done
cat "$RECORD/ict/report.md"
