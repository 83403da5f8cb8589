#!/usr/bin/env bash
# PVA on people who differ, more seeds and a tuned cNeRF (README "People who differ, and an
# honest protocol"): on the ICT corpus of scripts/pva_identities.sh, with its 10 unseen
# people, PVA (camera-summarized) with seeds 0, 1 and 2, the pooled-encoder cNeRF with seeds
# 0 and 1, and the flattened-encoder cNeRF at a quarter of the learning rate (5e-4; at 2e-3 it
# collapsed to an empty volume). ALL=1 adds the pooled cNeRF's seed 2 and the pooled cNeRF at
# 5e-4 (two more fits, about 35 minutes on two cores). The seed-0 runs of the first
# experiment are taken from its record (docs/results/pva/identities/ict/runs/) when this machine has no fit of them.
# Writes docs/results/pva/identities/ict_seeds/: report.md, report.json, grids, and runs/
# (run files, metrics and float16 final weights of every run).
# Runs already in $OUT/pvaid/ict/ are kept (delete a run folder to fit it again).
#
# Every fit runs with --threads 1, two at a time on two cores. ITERS steps (default 4000).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. scripts/lib/pva_runs.sh

[ -f "$OUT/ict_corpus/corpus.json" ] || $PM synth --preset pva --head ict --out "$OUT/ict_corpus" \
  --size 128 --identities 28 --cameras 32 --spp 25 --jobs 2 --quiet
adopt ict ict pva_s0
adopt ict ict cn_pool64_s0
fit ict pva_s0 --seed 0   # (only where the record is missing too)

fit ict pva_s1 --seed 1 & fit ict pva_s2 --seed 2; wait
fit ict cn_pool64_s1 --model cnerf --seed 1 &
fit ict cn_fc64_lr5e-4_s0 --model cnerf --encoder fc --lr 5e-4 --seed 0; wait
if [ "${ALL:-0}" = 1 ]; then
  fit ict cn_pool64_s2 --model cnerf --seed 2 & fit ict cn_pool64_lr5e-4_s0 --model cnerf --lr 5e-4 --seed 0; wait
fi

report ict ict_seeds 2 pva_s0 pva_s1 pva_s2 cn_pool64_s0 cn_pool64_s1 cn_pool64_s2 \
  cn_fc64_lr5e-4_s0 cn_pool64_lr5e-4_s0
for run in pva_s0 pva_s1 pva_s2 cn_pool64_s0 cn_pool64_s1 cn_pool64_s2 cn_fc64_lr5e-4_s0 \
    cn_pool64_lr5e-4_s0; do
  keep_weights ict ict_seeds "$run"
done
cp "$OUT/ict_corpus/corpus.json" "$RECORD/ict_seeds.tmp/"
publish ict_seeds
cat "$RECORD/ict_seeds/report.md"
