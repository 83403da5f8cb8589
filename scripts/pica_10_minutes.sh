#!/usr/bin/env bash
# The PiCA time-budget experiment: the default capture (what `scripts/demo.sh` synthesizes into
# out/capture) fitted for MINUTES minutes of wall time (default 10), with the learning-rate decay
# spread over that time, then evaluated on held-out cameras and held-out expressions.
#
# Writes the record docs/results/pica/${MINUTES}_minutes/: metrics.json (both splits),
# metrics_per_image.json, the error grids, loss.png, metrics.jsonl, the run's pica.json /
# splits.json / trainer.json, the final checkpoint, and conditions.json (machine, threads,
# steps, commit, and the command). The run folder under docs/ is a complete run: `pica-mi eval
# docs/results/pica/10_minutes --split heldout-cameras --out m.json` re-evaluates it without
# training, against out/capture.
#
# Settings: `small` configuration, one view per step (on 2 CPU cores a step of one view takes
# about half a two-view step, and 10 minutes of one-view steps reach more held-out PSNR than
# 10 minutes of two-view steps), one thread (as fast as two at this size; see README "Speed").
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
MINUTES=${MINUTES:-10}
THREADS=${THREADS:-1}
OUT=${OUT:-out}
RECORD=docs/results/pica/${MINUTES}_minutes
RUN=$OUT/pica_${MINUTES}_minutes
PM=.venv/bin/pica-mi
if [ ! -f "$OUT/capture/manifest.json" ]; then
  $PM synth --preset pica --out "$OUT/capture" --overwrite
fi
rm -rf "$RUN"
FIT=(fit pica --capture "$OUT/capture" --out "$RUN" --config small --batch 1
     --iters 1000000 --max-minutes "$MINUTES" --lr-schedule time --threads "$THREADS" --quiet)
$PM "${FIT[@]}"
for split in heldout-cameras heldout-expressions; do
  $PM eval "$RUN" --split "$split" --out "$RUN/metrics.json" --quiet
done
rm -rf "$RECORD.tmp" && mkdir -p "$RECORD.tmp/checkpoints"
cp "$RUN"/{pica.json,splits.json,trainer.json,metrics.json,metrics_per_image.json,metrics.jsonl,loss.png} \
   "$RUN"/metrics_*_grid.png "$RECORD.tmp/"
last=$(ls "$RUN"/checkpoints/step_*.pt | sort | tail -n 1)
cp "$last" "$RECORD.tmp/checkpoints/"
.venv/bin/python - "$RECORD.tmp" "$OUT/capture" "$THREADS" "${FIT[*]}" <<'EOF'
import json, os, platform, subprocess, sys
from pathlib import Path

record, capture, threads, command = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4]
run = json.loads((record / "pica.json").read_text())
run["capture"] = capture  # relative to the repository root, where the demo puts it
(record / "pica.json").write_text(json.dumps(run, indent=1))
steps = [json.loads(line) for line in (record / "metrics.jsonl").read_text().splitlines()]
commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                        text=True).stdout.strip()
conditions = {
    "command": "pica-mi " + command, "commit": commit, "cores": os.cpu_count(),
    "threads": threads, "machine": platform.machine(), "steps": steps[-1]["step"],
    "load_average_at_end": os.getloadavg()[0],
}
(record / "conditions.json").write_text(json.dumps(conditions, indent=1))
print(json.dumps(conditions))
EOF
rm -rf "$RECORD" && mv "$RECORD.tmp" "$RECORD"
cat "$RECORD/metrics.json"
