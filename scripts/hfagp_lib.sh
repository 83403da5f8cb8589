# What the HFA-GP study scripts share (sourced, not run): settings from the environment, one
# fit at one thread with its run summary, and a run's record (run files, metrics, the final
# checkpoint weights-only in float16, paths made relative).
#
#   PM, PY, VIDEO, PRIOR, RUNS, RECORD, ITERS   (defaults below; RUNS and RECORD set by the
#                                                script)
#   hfagp_fit NAME FLAG...   fits RUNS/NAME (resumes an unfinished one; skips a finished one)
#   hfagp_keep NAME          copies RUNS/NAME into RECORD/runs/NAME
PM=${PM:-.venv/bin/pica-mi}
PY=${PY:-.venv/bin/python}
VIDEO=${VIDEO:-out/th_seed1}
PRIOR=${PRIOR:-docs/results/prior/full}
ITERS=${ITERS:-8000}

hfagp_fit() {
  local name=$1; shift
  if [ -f "$RUNS/$name/summary.json" ]; then return; fi
  local resume=()
  [ -f "$RUNS/$name/monocular.json" ] && resume=(--resume)
  "$PM" fit monocular --video "$VIDEO" --prior "$PRIOR" --out "$RUNS/$name" --threads 1 \
    --log-every 20 --checkpoint-every 250 --image-every 1000 --quiet \
    --iters "$ITERS" "${resume[@]}" "$@" > "$RUNS/$name.log" 2>&1
  "$PY" benchmarks/run_summary.py "$RUNS/$name" --json "$RUNS/$name/summary.json"
}

hfagp_keep() {
  local name=$1 step
  step=$(printf %08d "$ITERS")
  mkdir -p "$RECORD/runs/$name/checkpoints"
  cp "$RUNS/$name"/{monocular.json,trainer.json,metrics.jsonl,summary.json,basis_init.json,loss.png} \
    "$RECORD/runs/$name/"
  "$PY" -m pica_mi.train.export "$RUNS/$name/checkpoints/step_$step.pt" \
    "$RECORD/runs/$name/checkpoints/step_$step.pt"
  sed -i "s|$PWD/||g" "$RECORD/runs/$name/monocular.json"
}
