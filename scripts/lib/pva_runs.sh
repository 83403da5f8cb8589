# Helpers of the PVA-identities experiments, sourced from the repository root: the settings
# (OUT, ITERS default 4000, the pica-mi and python of .venv, RUNS=$OUT/pvaid, RECORD) and:
#   fit CORPUS NAME OPTION...   fits $RUNS/CORPUS/NAME on $OUT/CORPUS_corpus unless it holds
#                               its step-ITERS checkpoint; every run but pva_s0 takes pva_s0's
#                               splits (the same 10 unseen people)
#   report CORPUS RECORD VIEWS LABEL...   `report pva` of the labels that exist, into
#                               $RECORD/RECORD.tmp (evaluations cached in the run folders)
#   adopt CORPUS RECORD NAME    a run whose weights a record holds (RECORD/runs/NAME) copied
#                               into $RUNS when this machine has no fit of it
OUT=${OUT:-out}
ITERS=${ITERS:-4000}
PM=.venv/bin/pica-mi
PY=.venv/bin/python
RUNS=$OUT/pvaid
RECORD=docs/results/pva/identities

fit() {
  local corpus=$1 name=$2; shift 2
  local dir=$RUNS/$corpus/$name
  [ -f "$dir/checkpoints/step_$(printf %08d "$ITERS").pt" ] && return 0
  rm -rf "$dir"
  local splits=(--heldout-identities 10)
  [ "$name" != pva_s0 ] && splits=(--splits-from "$RUNS/$corpus/pva_s0")
  $PM fit pva --corpus "$OUT/${corpus}_corpus" --out "$dir" --hidden 32 32 --iters "$ITERS" \
    --threads 1 --quiet "${splits[@]}" "$@"
}

report() {
  local corpus=$1 record=$2 views=$3; shift 3
  local args=() label
  for label in "$@"; do
    [ -f "$RUNS/$corpus/$label/pva.json" ] && args+=("$label=$RUNS/$corpus/$label")
  done
  rm -rf "$RECORD/$record.tmp"
  $PM report pva "${args[@]}" --out "$RECORD/$record.tmp" --views $views --table-views 2 \
    --reuse --quiet
}

adopt() {
  local corpus=$1 record=$2 name=$3
  local dir=$RUNS/$corpus/$name src=$RECORD/$record/runs/$name
  [ -d "$dir/checkpoints" ] || [ ! -d "$src" ] || {
    mkdir -p "$RUNS/$corpus"; cp -r "$src" "$dir"; touch "$dir/.adopted"; }
}

# keep RECORD/RECORD.tmp/runs/NAME: run files, metrics and float16 final weights of NAME
# (nothing where this machine has no such run; an adopted run's file as it was)
keep_weights() {
  local corpus=$1 record=$2 name=$3
  local dst=$RECORD/$record.tmp/runs/$name src=$RUNS/$corpus/$name last
  [ -d "$src/checkpoints" ] || return 0
  mkdir -p "$dst/checkpoints"
  for f in pva.json splits.json trainer.json metrics.jsonl; do
    [ -f "$src/$f" ] && cp "$src/$f" "$dst/"
  done
  last=$(ls "$src"/checkpoints/step_*.pt | sort | tail -n 1)
  if [ -f "$src/.adopted" ]; then
    cp "$last" "$dst/checkpoints/"
  else
    $PY -m pica_mi.train.export "$last" "$dst/checkpoints/$(basename "$last")"
  fi
}

# RECORD/RECORD.tmp -> RECORD/RECORD, its JSON files' repository paths made relative
publish() {
  local record=$1 f
  for f in "$RECORD/$record.tmp"/*.json "$RECORD/$record.tmp"/runs/*/*.json; do
    [ -f "$f" ] && sed -i "s#$(pwd)/##g" "$f"
  done
  rm -rf "${RECORD:?}/$record" && mv "$RECORD/$record.tmp" "$RECORD/$record"
}
